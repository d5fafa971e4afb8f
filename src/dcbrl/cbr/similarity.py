"""DCBRL on vector observations (SPEC 6.5): similarity RETRIEVE, theta-gated retain, capacity.

A vector case is c = <o, a, tv, er> [paper] whose o is a vector (a feature vector of
`dcbrl.envs.features`, or a continuous one). One agent's case base is a set of C slots:

    keys [D, C] float32   o of each case, feature-major (one row per feature)
    action [C] int64      a
    tv [C] float64        trust value
    er [C] float64        episode reward (NaN while none)
    uses [C] int64        times the case was reused (REUSE), over its life: the forgetting order
    present [C] bool      which slots hold a case
    code [C] int64        exact index of the key (discrete features), else -1

and, for discrete features, an exact-code index ``slot_of [size] int32`` (the largest array,
hence int32): the slot holding the case whose key has that code, -1 where none (an empty array:
no index, brute force only), with the space's ``lattice [3, D]`` (`lattice_of`: start, nvec,
radix of the mixed-radix code).

Keys are feature-major because brute force then sums all slots' distances one feature at a time
in a loop that vectorises: `benchmarks/retrieval.py` measured 0.03 M queries/s with case-major
keys [C, D] and an early exit per case, 0.2 M/s feature-major (1 000 cases, D = 10, a shared
machine). numba-kdtree (a static tree, rebuilt on every change) was slower at 100 and 1 000
cases and no faster at 10 000 with theta = 0.5, so it is not used.

Rules [SPEC 6.5, details ours where marked]:

- Distance: weighted L1, sum_i w_i |x_i - y_i|, w_i > 0 [ours]. Default weights (`range_weights`)
  are 1 / (high_i - low_i) over each feature's range (1 for a constant feature), so that every
  feature's full range counts 1: for the grid features an obstacle bit counts 1, a step of a
  direction sign 0.5 and one cell of clipped distance 1 / max_distance. For continuous vectors the
  same rule applies to the space's bounds (a `Box`'s low and high); unbounded features get 1 and
  should be normalised by the caller.
- RETRIEVE: the nearest present case if its distance is <= theta, else none; among equally near
  cases the lowest slot [ours]. theta = 0 is the paper's exact match.
- Adoption (RETAIN of the TCB, merge of TCB_others): a candidate within theta of a retained case
  competes with the nearest one (it replaces it where its er is higher, as with cells [ours]);
  only a candidate with no retained case within theta makes a new case [lit: PI-SRL, Garcia and
  Fernandez 2012]. So two present keys are never equal, and at theta = 0 this is the cell rule.
- Capacity ``cb_capacity`` = C: when full, a new case replaces the case with the lowest trust,
  then the least used, then the lowest slot [lit: Romdhane and Lamontagne, forgetting by usage].

Every per-agent function is compiled (nopython, callable from other kernels: the training kernel
calls them on one agent's slices of its [B, N, ...] arrays). RETRIEVE (`nearest`) with the
exact-code index: an exact hit is one lookup; with theta = 0 a miss is final; a miss with theta
> 0 walks the lattice points within theta when there are few (`ball_size`), else brute force.
Without the index (continuous vectors): brute force. `benchmarks/retrieval.py` measures each.
"""

from __future__ import annotations

import numba
import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline
from dcbrl.cbr.retain import TRUST_TOLERANCE  # (slack in trust comparisons, defined once)

KeyArray = NDArray[np.float32]
IntArray = NDArray[np.int64]
SlotArray = NDArray[np.int32]
FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Slack of the theta test, relative to max(theta, 1), so that a case exactly theta away in exact
#: arithmetic (three cells of distance weight 1/3 against theta = 1) is within despite float32
#: rounding. Keys of discrete features differ by at least the smallest weight, far above it.
THETA_SLACK = 1e-5

#: Outcomes of `adopt_at`.
KEPT, INSERTED, REPLACED, EVICTED = 0, 1, 2, 3


def range_weights(low: NDArray[np.floating] | NDArray[np.integer],
                  high: NDArray[np.floating] | NDArray[np.integer]) -> KeyArray:
    """Default weights [D]: 1 / (high - low) per feature; 1 where the range is 0 or unbounded."""
    span = np.asarray(high, dtype=np.float64) - np.asarray(low, dtype=np.float64)
    ok = np.isfinite(span) & (span > 0)
    weights: KeyArray = np.where(ok, 1.0 / np.where(ok, span, 1.0), 1.0).astype(np.float32)
    return weights


def check_weights(weights: NDArray[np.floating], n_features: int) -> KeyArray:
    """Weights as float32 [D], each finite and > 0 (zero would let two keys be equally near)."""
    w = np.asarray(weights, dtype=np.float32)
    if w.shape != (n_features,):
        raise ValueError(f"weights must have one value per feature ({n_features}), got {w.shape}")
    if not (np.isfinite(w).all() and (w > 0).all()):
        raise ValueError(f"weights must be finite and > 0, got {w.tolist()}")
    return w


# ---- distance and RETRIEVE -------------------------------------------------------------------
@jit_inline
def theta_bound(theta: float) -> float:
    """The largest distance that counts as within theta: theta + THETA_SLACK * max(theta, 1)."""
    return theta + THETA_SLACK * max(theta, 1.0)


@jit_inline
def weighted_distance(keys: KeyArray, slot: int, query: KeyArray, weights: KeyArray) -> float:
    """sum_i w_i |keys[i, slot] - query_i|, in float32 and in feature order (as brute force)."""
    d = np.float32(0.0)
    for j in range(keys.shape[0]):
        d += weights[j] * abs(keys[j, slot] - query[j])
    return float(d)


@numba.njit(cache=True, fastmath={"nnan", "nsz", "reassoc"})
def _min_value(dist: KeyArray) -> float:
    """The smallest value of dist (a reduction the compiler may vectorise: a minimum is exact in
    any order; no NaN is assumed, inf is allowed)."""
    m = np.float32(np.inf)
    for c in range(dist.shape[0]):
        m = min(m, dist[c])
    return float(m)


#: `nearest_brute` sums only the present slots when fewer than 1/SPARSE of them hold a case [ours].
SPARSE = 8


@jit
def nearest_brute(keys: KeyArray, present: BoolArray, weights: KeyArray, query: KeyArray,
                  theta: float) -> tuple[int, float]:
    """(slot, distance) of the nearest present case within theta, else (-1, inf); brute force.

    Feature-major: the distances of all C slots are summed one feature at a time (a loop over
    slots that the compiler vectorises), the same float32 sums in the same order as
    `weighted_distance`; an empty slot's distance is inf. Then the minimum, and the lowest slot
    holding it. A case base less than 1/`SPARSE` full instead sums only its present slots'
    distances (`weighted_distance`, the same values), so a large, mostly empty capacity costs
    O(C) booleans, not O(C D) sums. Keys and queries must be finite (no NaN).
    """
    n_features, n_slots = keys.shape
    count = 0
    for c in range(n_slots):
        count += present[c]
    if count == 0:
        return -1, np.inf
    if count * SPARSE < n_slots:
        near, near_slot = np.inf, -1
        for c in range(n_slots):
            if present[c]:
                d = weighted_distance(keys, c, query, weights)
                if d < near:
                    near, near_slot = d, c
        if not np.float32(near) <= np.float32(theta_bound(theta)):
            return -1, np.inf
        return near_slot, near
    dist = np.empty(n_slots, dtype=np.float32)
    for c in range(n_slots):
        dist[c] = 0.0 if present[c] else np.inf
    for j in range(n_features):
        qj = query[j]
        wj = weights[j]
        row = keys[j]
        for c in range(n_slots):
            dist[c] += wj * abs(row[c] - qj)
    best = np.float32(_min_value(dist))
    if not (best <= np.float32(theta_bound(theta)) and best < np.inf):
        return -1, np.inf
    for c in range(n_slots):
        if dist[c] == best:
            return c, float(best)
    return -1, np.inf  # not reached


def lattice_of(start: IntArray, nvec: IntArray) -> IntArray:
    """The exact-code lattice [3, D] of a MultiDiscrete space: rows start, nvec and radix (the
    mixed-radix weights of `dcbrl.envs.features.FeatureLayout.index`, feature 0 first)."""
    radix = np.ones(len(nvec), dtype=np.int64)
    radix[1:] = np.cumprod(np.asarray(nvec, dtype=np.int64)[:-1])
    return np.stack([np.asarray(start, dtype=np.int64), np.asarray(nvec, dtype=np.int64), radix])


#: No exact-code index: an empty lattice (with an empty slot_of).
NO_LATTICE = np.zeros((3, 0), dtype=np.int64)
#: A lattice walk that searches visits every point within theta.
NO_LIMIT = 1 << 62


@jit_inline
def _visit(code: int, keys: KeyArray, present: BoolArray, slot_of: SlotArray, query: KeyArray,
           weights: KeyArray, bound: float, best: float, best_slot: int) -> tuple[float, int]:
    """One lattice point of the walk: the nearer of the best so far and the case with that code
    (by the exact float32 distance, ties to the lower slot)."""
    slot = int(slot_of[code])
    if slot >= 0 and present[slot]:
        d = weighted_distance(keys, slot, query, weights)
        if d <= bound and (d < best or (d == best and slot < best_slot)):
            return d, slot
    return best, best_slot


@jit
def _ball(lattice: IntArray, weights: KeyArray, query: KeyArray, theta: float, limit: int,
          keys: KeyArray, present: BoolArray, slot_of: SlotArray, search: bool
          ) -> tuple[int, int, float]:
    """Walk the lattice points within theta of query (a depth-first walk over the features,
    each feature's values limited by the distance left; where what is left is below every later
    weight, the one point that keeps the query's later values): (points visited, stopping past
    `limit`; and when `search`, the nearest present case's slot and distance, or -1, inf)."""
    start, nvec, radix = lattice[0], lattice[1], lattice[2]
    n_features = start.shape[0]
    budget = theta_bound(theta) + THETA_SLACK  # a superset; the exact test is at the points
    bound = float(np.float32(theta_bound(theta)))
    q = np.empty(n_features, dtype=np.int64)
    suffix = np.zeros(n_features + 1, dtype=np.int64)  # the query's code over features >= i
    min_w = np.full(n_features + 1, np.inf)  # the smallest weight of features >= i
    for k in range(n_features - 1, -1, -1):
        q[k] = int(query[k])
        suffix[k] = suffix[k + 1] + (q[k] - start[k]) * radix[k]
        min_w[k] = min(min_w[k + 1], weights[k])
    best, best_slot = np.inf, -1
    if budget < min_w[0]:  # the ball is the query's own point
        if search:
            best, best_slot = _visit(suffix[0], keys, present, slot_of, query, weights, bound,
                                     best, best_slot)
        return 1, best_slot, best
    value = np.zeros(n_features, dtype=np.int64)
    top = np.zeros(n_features, dtype=np.int64)
    left = np.zeros(n_features, dtype=np.float64)
    part = np.zeros(n_features, dtype=np.int64)
    count = 0
    i = 0
    left[0] = budget
    span = int(np.floor(budget / weights[0])) if np.isfinite(budget) else nvec[0]
    value[0] = max(start[0], q[0] - span) - 1
    top[0] = min(start[0] + nvec[0] - 1, q[0] + span)
    while i >= 0:
        value[i] += 1
        if value[i] > top[i]:
            i -= 1
            continue
        cost = weights[i] * abs(value[i] - q[i])
        if cost > left[i]:
            continue
        code = part[i] + (value[i] - start[i]) * radix[i]
        rest = left[i] - cost
        if i < n_features - 1 and rest >= min_w[i + 1]:
            i += 1
            part[i] = code
            left[i] = rest
            span = int(np.floor(rest / weights[i])) if np.isfinite(rest) else nvec[i]
            value[i] = max(start[i], q[i] - span) - 1
            top[i] = min(start[i] + nvec[i] - 1, q[i] + span)
            continue
        count += 1
        if count > limit:
            break
        if search:  # `_visit`, written out: a call per point measured 3x slower
            slot = int(slot_of[code + suffix[i + 1]])
            if slot >= 0 and present[slot]:
                d = weighted_distance(keys, slot, query, weights)
                if d <= bound and (d < best or (d == best and slot < best_slot)):
                    best, best_slot = d, slot
    if best_slot < 0:
        return count, -1, np.inf
    return count, best_slot, best


@jit
def ball_size(lattice: IntArray, weights: KeyArray, theta: float, limit: int) -> int:
    """Lattice points within theta of the space's centre (about the most of any query), counted
    up to limit + 1: the cost of a lattice walk, to weigh against brute force over C slots."""
    centre = (lattice[0] + lattice[1] // 2).astype(np.float32)
    empty_keys = np.zeros((lattice.shape[1], 0), dtype=np.float32)
    return _ball(lattice, weights, centre, theta, limit, empty_keys, np.zeros(0, np.bool_),
                 np.zeros(0, np.int32), False)[0]


#: The lattice walk is used where ball_size * BALL_COST <= C (the capacity): a lattice point
#: (code, lookup, maybe one distance) costs about BALL_COST slots of vectorised brute force,
#: measured with benchmarks/retrieval.py.
BALL_COST = 8


@jit
def nearest(keys: KeyArray, present: BoolArray, weights: KeyArray, query: KeyArray,
            theta: float, code: int, slot_of: SlotArray, lattice: IntArray, ball: int
            ) -> tuple[int, float]:
    """RETRIEVE: (slot, distance) of the nearest case within theta, else (-1, inf).

    With the exact-code index (slot_of non-empty and code >= 0, the query's exact index) an
    exact hit is returned at once (distance 0: the nearest, since keys are distinct and weights
    positive); with theta = 0 a miss is final; a miss with a small ball (`ball_size`, 0 when not
    known) walks the lattice. Otherwise brute force. All paths give the same answer.
    """
    if slot_of.shape[0] > 0 and code >= 0:
        slot = int(slot_of[code])
        if slot >= 0:
            return slot, 0.0
        if theta <= 0.0:
            return -1, np.inf
        if ball > 0 and ball * BALL_COST <= present.shape[0]:
            _, slot, d = _ball(lattice, weights, query, theta, NO_LIMIT, keys, present,
                               slot_of, True)
            return slot, d
    return nearest_brute(keys, present, weights, query, theta)


# ---- storing and forgetting ------------------------------------------------------------------
@jit_inline
def _less_kept(tv: FloatArray, uses: IntArray, a: int, b: int) -> bool:
    """Is case a forgotten before case b? Lower trust, then fewer uses (then lower slot)."""
    if tv[a] < tv[b] - TRUST_TOLERANCE:
        return True
    if tv[a] > tv[b] + TRUST_TOLERANCE:
        return False
    return bool(uses[a] < uses[b])


@jit
def victim(present: BoolArray, tv: FloatArray, uses: IntArray) -> int:
    """The slot to forget when the case base is full: lowest tv, then least used, then lowest
    slot [lit: Romdhane and Lamontagne]; -1 if no slot holds a case."""
    worst = -1
    for c in range(present.shape[0]):
        if present[c] and (worst < 0 or _less_kept(tv, uses, c, worst)):
            worst = c
    return worst


@jit
def free_slot(present: BoolArray) -> int:
    """The lowest empty slot, -1 when full."""
    for c in range(present.shape[0]):
        if not present[c]:
            return c
    return -1


@jit
def remove_case(present: BoolArray, code: IntArray, slot_of: SlotArray, slot: int) -> None:
    """Empty one slot (and its entry of the exact-code index)."""
    if present[slot] and slot_of.shape[0] > 0 and code[slot] >= 0:
        slot_of[code[slot]] = -1
    present[slot] = False


@jit
def write_case(
    keys: KeyArray, action: IntArray, tv: FloatArray, er: FloatArray, uses: IntArray,
    present: BoolArray, code: IntArray, slot_of: SlotArray, slot: int,
    key: KeyArray, key_code: int, a: int, trust: float, reward: float,
) -> None:
    """Put case <key, a, trust, reward> into `slot` (whatever it held), uses = 0."""
    remove_case(present, code, slot_of, slot)
    keys[:, slot] = key
    action[slot] = a
    tv[slot] = trust
    er[slot] = reward
    uses[slot] = 0
    code[slot] = key_code
    present[slot] = True
    if slot_of.shape[0] > 0 and key_code >= 0:
        slot_of[key_code] = slot


@jit
def insert_case(
    keys: KeyArray, action: IntArray, tv: FloatArray, er: FloatArray, uses: IntArray,
    present: BoolArray, code: IntArray, slot_of: SlotArray,
    key: KeyArray, key_code: int, a: int, trust: float, reward: float,
) -> tuple[int, bool]:
    """Store a new case in a free slot, or when full over the `victim`; (slot, evicted)."""
    slot = free_slot(present)
    evicted = slot < 0
    if evicted:
        slot = victim(present, tv, uses)
    write_case(keys, action, tv, er, uses, present, code, slot_of, slot, key, key_code, a,
               trust, reward)
    return slot, evicted


@jit
def adopt_at(
    keys: KeyArray, action: IntArray, tv: FloatArray, er: FloatArray, uses: IntArray,
    present: BoolArray, code: IntArray, slot_of: SlotArray, lattice: IntArray, ball: int,
    weights: KeyArray, theta: float, key: KeyArray, key_code: int, a: int, reward: float,
    tv0: float,
) -> tuple[int, int]:
    """Adopt one candidate case <key, a, er = reward> with trust tv0 (RETAIN, merge).

    Within theta of a retained case it replaces the nearest one where its er is higher (else the
    CB is unchanged); with none within theta it is a new case. Returns (outcome, slot): KEPT,
    REPLACED, INSERTED or EVICTED (inserted over a forgotten case), and the slot the candidate
    went to (-1 when KEPT).
    """
    slot, _ = nearest(keys, present, weights, key, theta, key_code, slot_of, lattice, ball)
    if slot >= 0:
        if not reward > er[slot]:
            return KEPT, -1
        write_case(keys, action, tv, er, uses, present, code, slot_of, slot, key, key_code, a,
                   tv0, reward)
        return REPLACED, slot
    slot, evicted = insert_case(keys, action, tv, er, uses, present, code, slot_of, key,
                                key_code, a, tv0, reward)
    return (EVICTED if evicted else INSERTED), slot
