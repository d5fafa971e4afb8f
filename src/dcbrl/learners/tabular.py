"""The shared tabular core: one agent's Q-table Q[o, a], epsilon-greedy choice, TD updates and
the blend of shared entries, as compiled kernels over one world's agents.

The learners hold the tables of B worlds, Q[b, n, o, a] (`TeamState.q`); the per-world step
(`dcbrl.learners.step`) calls these functions for each world.
"""

from __future__ import annotations

import numpy as np

from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool, F, I, Table
from dcbrl.learners.consensus import weighted


@jit_inline
def row_max(q_row: Table) -> float:
    """max_a Q[o, a]."""
    best = q_row[0]
    for a in range(1, q_row.shape[0]):
        best = max(best, q_row[a])
    return float(best)


@jit_inline
def choose(q_row: Table, epsilon: float, u_explore: float, u_pick: float) -> int:
    """Greedy action of Q[o, :] with probability 1 - epsilon, else a uniform one.

    Ties among greedy actions are broken uniformly at random with the same draw `u_pick` [ours]
    (taking the first maximum would favour "up" while Q is still all zeros).
    """
    n_actions = q_row.shape[0]
    if u_explore < epsilon:
        return int(min(int(u_pick * n_actions), n_actions - 1))
    best, n_max = row_max(q_row), 0
    for a in range(n_actions):
        n_max += q_row[a] == best
    kth = int(u_pick * n_max)  # which of the tied maxima
    for a in range(n_actions):
        if q_row[a] == best:
            if kth == 0:
                return a
            kth -= 1
    return int(n_actions - 1)


@jit_inline
def choose_allowed(q_row: Table, epsilon: float, u_explore: float, u_pick: float,
                   allowed: Bool) -> int:
    """`choose` among the actions `allowed` [A] leaves (SPEC 6.3): a uniform allowed action with
    probability epsilon, else a greedy one among them, ties broken by `u_pick`. With every
    action allowed (or none: nothing to mask) it is `choose`, draw for draw."""
    n_actions, n_allowed = q_row.shape[0], 0
    for a in range(n_actions):
        n_allowed += allowed[a]
    if n_allowed == 0 or n_allowed == n_actions:
        return choose(q_row, epsilon, u_explore, u_pick)
    best = -np.inf
    for a in range(n_actions):
        if allowed[a]:
            best = max(best, float(q_row[a]))
    if u_explore < epsilon:
        kth = min(int(u_pick * n_allowed), n_allowed - 1)
    else:
        n_max = 0
        for a in range(n_actions):
            n_max += allowed[a] and q_row[a] == best
        kth = int(u_pick * n_max)
    for a in range(n_actions):
        if allowed[a] and (u_explore < epsilon or q_row[a] == best):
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
    senders' values for one entry arrive in the same step, their mean is blended once [ours];
    with one sender per entry (as with two agents) this is the paper's rule.
    """
    n_agents = received.shape[0]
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


def epsilon_greedy(q_rows: F, epsilon: float, u_explore: F, u_pick: F) -> I:
    """`choose` for every row of q_rows [..., A] with the matching draws [...]."""
    out = np.empty(q_rows.shape[:-1], dtype=np.int64)
    for idx in np.ndindex(*out.shape):
        out[idx] = choose(q_rows[idx], epsilon, float(u_explore[idx]), float(u_pick[idx]))
    return out
