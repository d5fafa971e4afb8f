"""DCBRL's CBR cycle on vector observations, in the compiled step (SPEC 6.5).

With similarity retrieval a case's o is a vector (the grid's feature vector or a continuous
observation), so the stores are not one slot per observation: `VectorStores` holds per agent

- the CB: C = cb_capacity slots of `cbr.similarity` (keys [D, C] feature-major, a, tv, er,
  uses, the exact code of a discrete key and its index slot_of);
- `used`, the CB cases reused this episode (for REVISE), with `marked`, the list of the slots
  the episode's end must visit (used or adopted), so that it costs O(touched), not O(C);
- the TCB: this episode's solver cases <o^p, a^p>, a list of up to T (the latest case per exact
  key: a key seen again, same exact code or same vector, updates its action; once T keys are
  listed, the episode's further new keys are not) [ours];
- TCB_others: the cases received this episode <o, a, er> with their sender and the finder they
  named (SPEC 6.4, "beta-finder"; the sender without it), the higher er kept per exact key
  [ours, as `cbr.share`], up to T;
- each list's index (`tcb_at`, `others_at`, -1: not listed): for discrete keys the entry of
  each exact code [size]; for continuous keys an open-addressing hash table [H] (H the power
  of two >= 2T, linear probing on a hash of the key's values), so that finding a key in a
  list is one lookup, not a scan of up to T entries per step and per received case
  (measured: the scans made the vector path about 3x slower than the slot path on
  mars-crater, and 15x slower than MA-QL on the rover); emptied at the episode's end entry
  by entry;
- the step's scratch: each agent's query (its o^p as a vector) and the slot it reused;
- the retrieval's configuration: the feature weights, the exact-code lattice and its ball size.

Every array has the worlds' axis first in a learner ([B, N, ...], the weights [B, D]) and is
one world's in the kernels (`learners.base.world`). A team without vector observations holds
zero-sized arrays (C = D = T = 0), which no kernel reads.

The step's order: `learners.dcbrl.reuse_vector` (RETRIEVE by `similarity.nearest` within theta,
REUSE or the solver) writes only the scratch, so greedy evaluation changes no store;
`learn_vectors` then marks the reused case used (and counts its use) or records the solver's
case in the TCB; `collect_vectors` takes the delivered cases; `end_vectors` is steps 5-8: REVISE
the used cases, RETAIN the TCB after a success (newest first, so that at theta = 0 the episode's
latest case per key wins, as with cells), merge TCB_others (theta-gated: `similarity.adopt_at`),
remove cases below trust_min.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import F32, Bool, F, I
from dcbrl.cbr import INITIAL_TRUST
from dcbrl.cbr.case_base import CaseBase
from dcbrl.cbr.cycle import TrustRules
from dcbrl.cbr.reputation import (
    OWN,
    SenderTrust,
    TrustGate,
    claimed_finder,
    credit_sender,
    distrusted_cases,
    end_trust,
    merge_trust,
)
from dcbrl.cbr.retain import trusted
from dcbrl.cbr.revise import revise_case
from dcbrl.cbr.similarity import (
    EVICTED,
    INSERTED,
    KEPT,
    adopt_at,
    nearest,
    remove_case,
)

I32 = NDArray[np.int32]
I16 = NDArray[np.int16]
#: The first key value's field in a vector case message (`comms.messages.vector_case`).
KEY_FIELD = 4


class VectorStores(NamedTuple):
    """One team's vector case stores (see the module docstring); shapes per world."""

    keys: F32  #: [N, D, C] o of each CB case, feature-major
    action: I  #: [N, C] a
    tv: F  #: [N, C] trust value
    er: F  #: [N, C] episode reward
    uses: I  #: [N, C] reuses over the case's life (the forgetting order)
    present: Bool  #: [N, C]
    code: I  #: [N, C] the key's exact code, -1 for a continuous key
    slot_of: I32  #: [N, size] the exact-code index (size 0: none)
    used: Bool  #: [N, C] reused this episode
    marked: I32  #: [N, C] the slots the episode's end visits (used or adopted)
    n_marked: I  #: [N]
    is_marked: Bool  #: [N, C]
    tcb_keys: F32  #: [N, T, D] TCB
    tcb_code: I  #: [N, T]
    tcb_action: I  #: [N, T]
    tcb_n: I  #: [N] TCB entries (at most T)
    others_keys: F32  #: [N, T, D] TCB_others
    others_code: I  #: [N, T]
    others_action: I  #: [N, T]
    others_er: F  #: [N, T]
    others_from: I16  #: [N, T] the sender (SPEC 6.4)
    others_finder: I16  #: [N, T] the finder the message named ("beta-finder"; else the sender)
    others_n: I  #: [N]
    tcb_at: I32  #: [N, size or H] the TCB's index (`_find`), -1: empty (0 wide: none kept)
    others_at: I32  #: [N, size or H] TCB_others' index, -1: empty
    query: F32  #: [N, D] this step's o^p of each agent as a vector
    slot: I  #: [N] the CB slot reused this step, -1: the solver acted
    weights: F32  #: [D] the distance's per-feature weights
    lattice: I  #: [3, D] start, nvec, radix of the exact code (discrete keys), else [3, 0]
    ball: I  #: [1] lattice points within theta (`similarity.ball_size`), 0: not known


def hash_size(tcb_size: int) -> int:
    """H, the hash table width of a list of up to T continuous keys: the power of two >= 2T
    (at most half full, so a probe ends within a few slots); 0 for T = 0."""
    return 0 if tcb_size <= 0 else 1 << (2 * tcb_size - 1).bit_length()


def empty_vectors(n_worlds: int, n_agents: int, capacity: int, n_features: int,
                  tcb_size: int, weights: F32, lattice: I, index_size: int, ball: int
                  ) -> VectorStores:
    """Empty stores for B worlds: C = capacity, D = n_features, T = tcb_size; the weights [D],
    the lattice [3, D] (or [3, 0]) and the ball are the same in every world."""
    b, n, c, d, t = n_worlds, n_agents, capacity, n_features, tcb_size
    lists = index_size if lattice.shape[1] > 0 else hash_size(t)  # the lists' index width
    return VectorStores(
        keys=np.zeros((b, n, d, c), np.float32), action=np.zeros((b, n, c), np.int64),
        tv=np.full((b, n, c), INITIAL_TRUST), er=np.full((b, n, c), np.nan),
        uses=np.zeros((b, n, c), np.int64), present=np.zeros((b, n, c), np.bool_),
        code=np.full((b, n, c), -1, np.int64),
        slot_of=np.full((b, n, index_size), -1, np.int32),
        used=np.zeros((b, n, c), np.bool_), marked=np.zeros((b, n, c), np.int32),
        n_marked=np.zeros((b, n), np.int64), is_marked=np.zeros((b, n, c), np.bool_),
        tcb_keys=np.zeros((b, n, t, d), np.float32), tcb_code=np.full((b, n, t), -1, np.int64),
        tcb_action=np.zeros((b, n, t), np.int64), tcb_n=np.zeros((b, n), np.int64),
        others_keys=np.zeros((b, n, t, d), np.float32),
        others_code=np.full((b, n, t), -1, np.int64), others_action=np.zeros((b, n, t), np.int64),
        others_er=np.full((b, n, t), np.nan), others_from=np.full((b, n, t), OWN, np.int16),
        others_finder=np.full((b, n, t), OWN, np.int16),
        others_n=np.zeros((b, n), np.int64),
        tcb_at=np.full((b, n, lists), -1, np.int32),
        others_at=np.full((b, n, lists), -1, np.int32),
        query=np.zeros((b, n, d), np.float32), slot=np.full((b, n), -1, np.int64),
        weights=np.broadcast_to(np.asarray(weights, np.float32), (b, d)).copy(),
        lattice=np.broadcast_to(np.asarray(lattice, np.int64), (b, 3, lattice.shape[1])).copy(),
        ball=np.full((b, 1), ball, np.int64),
    )


# ---- the step ------------------------------------------------------------------------------------
@jit_inline
def set_query(vs: VectorStores, n: int, obs: int, keys: F32) -> int:
    """Agent n's o^p as a vector into vs.query[n]: the world's keys [N, D] when it gives them,
    else decoded from the exact code obs (discrete features); returns the exact code (-1 for a
    continuous key)."""
    query, lattice = vs.query, vs.lattice
    discrete = lattice.shape[1] > 0
    if keys.shape[1] > 0:
        for j in range(query.shape[1]):
            query[n, j] = keys[n, j]
    else:
        code = obs
        for j in range(query.shape[1]):
            query[n, j] = lattice[0, j] + code % lattice[1, j]
            code //= lattice[1, j]
    return obs if discrete else -1


@jit_inline
def retrieve_vector(vs: VectorStores, n: int, code: int, theta: float) -> int:
    """RETRIEVE for agent n: the slot of the nearest case within theta of vs.query[n], or -1."""
    slot, _ = nearest(vs.keys[n], vs.present[n], vs.weights, vs.query[n], theta, code,
                      vs.slot_of[n], vs.lattice, vs.ball[0])
    return slot


@jit_inline
def case_message(vs: VectorStores, n: int, slot: int, message: F) -> None:
    """a^c = <o, a, tv, er> of agent n's case in `slot` into message [4 + D]: o as its exact code
    (-1 for a continuous key) then the key's D values (`comms.messages.vector_case`)."""
    message[0] = vs.code[n, slot]
    message[1] = vs.action[n, slot]
    message[2] = vs.tv[n, slot]
    message[3] = vs.er[n, slot]
    keys = vs.keys
    for j in range(min(keys.shape[1], message.shape[0] - KEY_FIELD)):
        message[KEY_FIELD + j] = keys[n, j, slot]


@jit_inline
def _same_key(keys: F32, codes: I, i: int, key: F32, code: int) -> bool:
    """Whether entry i of an episode list (keys [T, D], codes [T]) holds this exact key."""
    if code >= 0 or codes[i] >= 0:
        return bool(codes[i] == code)
    for j in range(key.shape[0]):  # noqa: SIM110 (a loop: numba has no all() of a generator)
        if keys[i, j] != key[j]:
            return False
    return True


@jit
def _hash(key: F32) -> int:
    """A hash of a continuous key's values (equal keys, equal hashes; -0.0 as 0.0): each value's
    float32 mantissa and exponent (`math.frexp`), mixed FNV-style, then folded."""
    h = np.int64(1469598103934665603)
    for j in range(key.shape[0]):
        v = float(key[j])
        part = np.int64(0)
        if v != 0.0 and math.isfinite(v):
            m, e = math.frexp(v)
            part = np.int64(int(m * 16777216.0)) + np.int64(e) * np.int64(16777259)
        h = (h ^ part) * np.int64(1099511628211)
    return int(h ^ (h >> np.int64(29)))


@jit
def _find(keys: F32, codes: I, count: int, at: I32, key: F32, code: int) -> int:
    """The entry of an episode list (keys [T, D], codes [T], `count` entries) holding this
    exact key, -1 if none: for an exact code one lookup in the list's index `at` [size], for
    a continuous key a probe of its hash table `at` [H] (a scan only if the list keeps no
    index). A list holds each exact key at most once, so each gives the same entry.
    Compiled apart and called, with `_hash`, `_index` and `_unindex`: only similarity retrieval
    reaches them, and inlined they were a tenth of every training kernel's code."""
    if at.shape[0] == 0:
        for i in range(count):
            if _same_key(keys, codes, i, key, code):
                return i
        return -1
    if code >= 0:
        return int(at[code])
    mask = at.shape[0] - 1
    h = _hash(key) & mask
    while at[h] >= 0:
        if _same_key(keys, codes, int(at[h]), key, code):
            return int(at[h])
        h = (h + 1) & mask
    return -1


@jit
def _index(at: I32, key: F32, code: int, entry: int) -> None:
    """List `entry` (holding this key, not yet listed) in the list's index `at`."""
    if at.shape[0] == 0:
        return
    if code >= 0:
        at[code] = entry
        return
    mask = at.shape[0] - 1
    h = _hash(key) & mask
    while at[h] >= 0:
        h = (h + 1) & mask
    at[h] = entry


@jit
def _unindex(at: I32, keys: F32, codes: I, count: int) -> None:
    """Empty a list's index of its `count` entries, entry by entry (O(count), not O(width)):
    an entry's slot is found by probing from its hash past any slot, emptied or not."""
    if at.shape[0] == 0:
        return
    mask = at.shape[0] - 1
    for i in range(count):
        if codes[i] >= 0:
            at[codes[i]] = -1
            continue
        h = _hash(keys[i]) & mask
        while at[h] != i:
            h = (h + 1) & mask
        at[h] = -1


@jit_inline
def _mark(vs: VectorStores, n: int, slot: int) -> None:
    """List agent n's CB slot for the episode's end (once)."""
    if not vs.is_marked[n, slot]:
        vs.is_marked[n, slot] = True
        vs.marked[n, vs.n_marked[n]] = slot
        vs.n_marked[n] += 1


@jit_inline
def learn_vectors(vs: VectorStores, acting: Bool, reused: Bool, actions: I, obs: I) -> None:
    """After the step: an acting agent that reused a case marks it used (REVISE) and counts the
    use; one whose solver acted records <o^p, a^p> in the TCB (the latest per exact key)."""
    lattice, query = vs.lattice, vs.query
    tcb_keys, tcb_code, tcb_action, tcb_n = vs.tcb_keys, vs.tcb_code, vs.tcb_action, vs.tcb_n
    for n in range(acting.shape[0]):
        if not acting[n]:
            continue
        if reused[n]:
            slot = vs.slot[n]
            vs.used[n, slot] = True
            vs.uses[n, slot] += 1
            _mark(vs, n, slot)
            continue
        code = obs[n] if lattice.shape[1] > 0 else -1
        at = _find(tcb_keys[n], tcb_code[n], tcb_n[n], vs.tcb_at[n], query[n], code)
        if at < 0:
            if tcb_n[n] >= tcb_code.shape[1]:
                continue  # the TCB is full: the episode's later new keys are not recorded
            at = tcb_n[n]
            tcb_n[n] += 1
            tcb_code[n, at] = code
            for j in range(query.shape[1]):
                tcb_keys[n, at, j] = query[n, j]
            _index(vs.tcb_at[n], query[n], code, at)
        tcb_action[n, at] = actions[n]


@jit_inline
def collect_vectors(vs: VectorStores, received: Bool, payload: F, gate: TrustGate) -> None:
    """One world's delivery (received [N_sender, N_receiver], payload [N, 4 + D], under
    "beta-finder" [N, 5 + D] with the finder last) into the receivers' TCB_others: per exact
    key the higher er, on ties the case held (then the lower sender), as
    `cbr.share.collect_world` per observation."""
    keys, codes, action, er = vs.others_keys, vs.others_code, vs.others_action, vs.others_er
    sender, count = vs.others_from, vs.others_n
    n_features = keys.shape[2]
    key = np.empty(n_features, np.float32)
    for r in range(received.shape[1]):
        for s in range(received.shape[0]):
            if not received[s, r]:
                continue
            code = int(payload[s, 0])
            for j in range(n_features):
                key[j] = payload[s, KEY_FIELD + j]
            at = _find(keys[r], codes[r], count[r], vs.others_at[r], key, code)
            if at >= 0 and not payload[s, 3] > er[r, at]:
                continue
            if at < 0:
                if count[r] >= codes.shape[1]:
                    continue  # TCB_others is full this episode
                at = count[r]
                count[r] += 1
                codes[r, at] = code
                for j in range(n_features):
                    keys[r, at, j] = key[j]
                _index(vs.others_at[r], key, code, at)
            action[r, at] = int(payload[s, 1])
            er[r, at] = payload[s, 3]
            sender[r, at] = s
            vs.others_finder[r, at] = claimed_finder(gate, payload, s)


# ---- the episode's end: SPEC 4 steps 5-8 -----------------------------------------------------
@jit_inline
def _adopt(vs: VectorStores, n: int, key: F32, code: int, a: int, reward: float, tv0: float,
           theta: float) -> tuple[int, int]:
    """`similarity.adopt_at` on agent n's CB: (outcome, slot)."""
    return adopt_at(vs.keys[n], vs.action[n], vs.tv[n], vs.er[n], vs.uses[n], vs.present[n],
                    vs.code[n], vs.slot_of[n], vs.lattice, vs.ball[0], vs.weights, theta, key,
                    code, a, reward, tv0)


@jit
def end_vectors(vs: VectorStores, outcome: Bool, returns: F, rules: TrustRules, theta: float,
                trust: SenderTrust, gate: TrustGate) -> int:
    """Steps 5-8 for one world's agents: REVISE the used cases, RETAIN the TCB on success, merge
    TCB_others (after a success, or always), remove cases below trust_min; the episode's lists
    emptied. trust.origin [N, C] records each case's sender (OWN for the agent's own); the
    sender reputation (SPEC 6.4) is credited with the same outcome. Returns the change in
    stored cases."""
    change = 0
    for n in range(outcome.shape[0]):
        success = bool(outcome[n])
        merge = success or rules.merge_always
        marked = np.sort(vs.marked[n, :vs.n_marked[n]])
        cb = CaseBase(vs.present[n], vs.action[n], vs.tv[n], vs.er[n])
        for slot in marked:  # 5. REVISE
            if vs.used[n, slot] and vs.present[n, slot]:
                revise_case(cb, slot, success, returns[n], rules.trust_up, rules.trust_down)
                credit_sender(trust, gate, n, slot, success)
        if success:  # 6. RETAIN, newest first (the latest case per key wins at theta = 0)
            for i in range(vs.tcb_n[n] - 1, -1, -1):
                result, slot = _adopt(vs, n, vs.tcb_keys[n, i], vs.tcb_code[n, i],
                                      vs.tcb_action[n, i], returns[n], rules.tv0, theta)
                if result != KEPT:
                    change += int(result == INSERTED)
                    trust.origin[n, slot] = trust.finder[n, slot] = OWN
                    _mark(vs, n, slot)
        if merge:  # 7. merge TCB_others, tv0 (with the beta defence: the sender's reputation)
            for i in range(vs.others_n[n]):
                s, f = int(vs.others_from[n, i]), int(vs.others_finder[n, i])
                tv = merge_trust(trust, gate, n, s, rules.tv0, f)
                if tv < 0.0:  # refused by the sender-trust defence
                    continue
                result, slot = _adopt(vs, n, vs.others_keys[n, i], vs.others_code[n, i],
                                      vs.others_action[n, i], vs.others_er[n, i], tv, theta)
                if result != KEPT:
                    change += int(result == INSERTED)
                    trust.origin[n, slot] = s
                    trust.finder[n, slot] = f
                    _mark(vs, n, slot)
        for i in range(vs.n_marked[n]):  # 8. removal, and the episode's marks emptied
            slot = vs.marked[n, i]
            if vs.present[n, slot] and not trusted(vs.tv[n, slot], rules.trust_min):
                remove_case(vs.present[n], vs.code[n], vs.slot_of[n], slot)
                change -= 1
            vs.used[n, slot] = vs.is_marked[n, slot] = False
        if gate.filter:  # SPEC 6.4, beta-filter: the cases of a distrusted sender go
            gone = distrusted_cases(trust, gate, n, vs.present[n])
            for slot in range(gone.shape[0]):
                if gone[slot]:
                    remove_case(vs.present[n], vs.code[n], vs.slot_of[n], slot)
                    change -= 1
        # the lists' indexes emptied, entry by entry
        _unindex(vs.tcb_at[n], vs.tcb_keys[n], vs.tcb_code[n], vs.tcb_n[n])
        _unindex(vs.others_at[n], vs.others_keys[n], vs.others_code[n], vs.others_n[n])
        vs.n_marked[n] = vs.tcb_n[n] = vs.others_n[n] = 0
    end_trust(trust, gate)
    return change


@jit
def stored(vs: VectorStores) -> int:
    """Cases held over one world's team."""
    return int(vs.present.sum())


__all__ = ["EVICTED", "KEY_FIELD", "VectorStores", "empty_vectors", "end_vectors", "stored"]
