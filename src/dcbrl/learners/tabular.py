"""The shared tabular core: one agent's Q-table Q[o, a], epsilon-greedy choice, TD updates and
the blend of shared entries, as compiled kernels over one world's agents.

The learners hold the tables of B worlds, Q[b, n, o, a] (`TeamState.q`); the per-world step
(`dcbrl.learners.step`) calls these functions for each world.
"""

from __future__ import annotations

import numpy as np

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import Bool, F, I, Table
from dcbrl.learners.consensus import weighted


@jit_inline
def row_max(q: Table, n: int, o: int) -> float:
    """max_a Q[o, a] of agent n (q [N, O, A]; indexed in place: a row view costs a reference
    count, see `dcbrl._jit`)."""
    best = q[n, o, 0]
    for a in range(1, q.shape[2]):
        best = max(best, q[n, o, a])
    return float(best)


@jit_inline
def allowed_max(q: Table, n: int, o: int, allowed: Bool) -> float:
    """max over the actions allowed[n] leaves (allowed [N, A]) of Q[o, a], agent n: the TD
    target's max at s' under a safety mask (SPEC 6.3). A masked action is never taken, so its
    Q-value is never learned and must not serve as a target; with none allowed (the mask is
    then ignored, as at action choice) it is `row_max`."""
    best, found = -np.inf, False
    for a in range(q.shape[2]):
        if allowed[n, a]:
            best = max(best, float(q[n, o, a]))
            found = True
    return best if found else row_max(q, n, o)


@jit_inline
def choose(q: Table, n: int, o: int, epsilon: float, u_explore: float, u_pick: float) -> int:
    """Agent n's greedy action of Q[o, :] (q [N, O, A]) with probability 1 - epsilon, else a
    uniform one.

    Ties among greedy actions are broken uniformly at random with the same draw `u_pick` [ours]
    (taking the first maximum would favour "up" while Q is still all zeros).
    """
    n_actions = q.shape[2]
    if u_explore < epsilon:
        return int(min(int(u_pick * n_actions), n_actions - 1))
    best, n_max = row_max(q, n, o), 0
    for a in range(n_actions):
        n_max += q[n, o, a] == best
    kth = int(u_pick * n_max)  # which of the tied maxima
    for a in range(n_actions):
        if q[n, o, a] == best:
            if kth == 0:
                return a
            kth -= 1
    return int(n_actions - 1)


@jit_inline
def choose_safe(q: Table, n: int, o: int, epsilon: float, u_explore: float, u_pick: float,
                allowed: Bool, acting: bool, interventions: I) -> int:
    """`choose_allowed`, counting in interventions [1] an acting agent's choice that the mask
    changed (the unmasked `choose` with the same draws would differ) [SPEC 6.3]."""
    action = choose_allowed(q, n, o, epsilon, u_explore, u_pick, allowed)
    if acting and action != choose(q, n, o, epsilon, u_explore, u_pick):
        interventions[0] += 1
    return action


#: Up to this many agents `blend_world` checks for same-entry senders pairwise (no scratch array).
BLEND_PAIRWISE_MAX = 8


@jit_inline
def choose_allowed(q: Table, n: int, o: int, epsilon: float, u_explore: float, u_pick: float,
                   allowed: Bool) -> int:
    """`choose` among the actions allowed[n] leaves (allowed [N, A], SPEC 6.3): a uniform
    allowed action with probability epsilon, else a greedy one among them, ties broken by
    `u_pick`. With every action allowed (or none: nothing to mask) it is `choose`, draw for
    draw. (allowed is indexed in place: a row view would cost a reference count per step.)"""
    n_actions, n_allowed = q.shape[2], 0
    for a in range(n_actions):
        n_allowed += allowed[n, a]
    if n_allowed == 0 or n_allowed == n_actions:
        return choose(q, n, o, epsilon, u_explore, u_pick)
    best = -np.inf
    for a in range(n_actions):
        if allowed[n, a]:
            best = max(best, float(q[n, o, a]))
    if u_explore < epsilon:
        kth = min(int(u_pick * n_allowed), n_allowed - 1)
    else:
        n_max = 0
        for a in range(n_actions):
            n_max += allowed[n, a] and q[n, o, a] == best
        kth = int(u_pick * n_max)
    for a in range(n_actions):
        if allowed[n, a] and (u_explore < epsilon or q[n, o, a] == best):
            if kth == 0:
                return a
            kth -= 1
    return int(n_actions - 1)


@jit_inline
def blend_world(
    q: Table, received: Bool, payload: F, w_self: float, alpha2: float
) -> None:
    """Blend each delivered (o, a, Q) into the receiver's entry [paper: consensus].

    q [N, O, A] and received [N_sender, N_receiver], payload [N, 3] are one world's. When several
    senders' values for one entry arrive in the same step, their mean (summed in sender order) is
    blended once [ours]; with one sender per entry (as with two agents) this is the paper's rule.
    Large teams sort the senders by entry once per step, so each delivery costs O(1).
    """
    n_agents = received.shape[0]
    if n_agents > BLEND_PAIRWISE_MAX:
        _blend_sorted(q, received, payload, w_self, alpha2)
        return
    for r in range(n_agents):
        for s in range(n_agents):
            if not received[s, r]:
                continue
            o, a = int(payload[s, 0]), int(payload[s, 1])
            seen = False  # an earlier sender of the same entry: already blended
            for s2 in range(s):
                seen |= received[s2, r] and int(payload[s2, 0]) == o and int(payload[s2, 1]) == a
            if seen:
                continue
            total, count = 0.0, 0
            for s2 in range(s, n_agents):
                if received[s2, r] and int(payload[s2, 0]) == o and int(payload[s2, 1]) == a:
                    total += payload[s2, 2]
                    count += 1
            q[r, o, a] = weighted(float(q[r, o, a]), total / count, w_self, alpha2)


@jit
def _blend_sorted(q: Table, received: Bool, payload: F, w_self: float, alpha2: float) -> None:
    """`blend_world` in O(N^2) per step: the senders heard by anyone, sorted by entry (o, a) and
    then by index, so each receiver sums each entry's values in the same order as pairwise."""
    n_agents = received.shape[0]
    order = np.empty(n_agents, np.int64)
    m = 0
    for s in range(n_agents):
        heard = False  # by anyone (a loop: received[s].any() makes a view, a reference count)
        for r in range(n_agents):
            heard |= received[s, r]
        if not heard:
            continue
        key = (int(payload[s, 0]), int(payload[s, 1]))
        j = m  # insertion sort, stable: equal entries stay in sender order
        while j > 0 and (int(payload[order[j - 1], 0]), int(payload[order[j - 1], 1])) > key:
            order[j] = order[j - 1]
            j -= 1
        order[j] = s
        m += 1
    for r in range(n_agents):
        i = 0
        while i < m:
            o, a = int(payload[order[i], 0]), int(payload[order[i], 1])
            total, count, j = 0.0, 0, i
            while j < m and int(payload[order[j], 0]) == o and int(payload[order[j], 1]) == a:
                if received[order[j], r]:
                    total += payload[order[j], 2]
                    count += 1
                j += 1
            if count > 0:
                q[r, o, a] = weighted(float(q[r, o, a]), total / count, w_self, alpha2)
            i = j
