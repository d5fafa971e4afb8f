"""The shared tabular core: Q-tables over (world, agent, observation, action) and their use.

Everything is an array expression over all B worlds and N agents at once: the rows Q[b, n, o]
of the current observations, epsilon-greedy choice with each world's own uniforms, the TD
update of the entries that were acted on, and the blend of shared entries that arrived.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl.comms.channel import Delivery
from dcbrl.learners import consensus

F = NDArray[np.float64]
I = NDArray[np.int64]  # noqa: E741
Bool = NDArray[np.bool_]


def epsilon_greedy(q_rows: F, epsilon: float, u_explore: F, u_pick: F) -> I:
    """Greedy action of each row [B, N, A] with probability 1 - epsilon, else a uniform one.

    Ties among greedy actions are broken uniformly at random with the same draw `u_pick` [ours]
    (taking the first maximum would favour "up" while Q is still all zeros).
    """
    n_actions = q_rows.shape[-1]
    is_max = q_rows == q_rows.max(axis=-1, keepdims=True)
    n_max = is_max.sum(axis=-1)
    kth = (u_pick * n_max).astype(np.int64)  # which of the tied maxima
    greedy = np.argmax(np.cumsum(is_max, axis=-1) > kth[..., None], axis=-1)
    random = np.minimum((u_pick * n_actions).astype(np.int64), n_actions - 1)
    chosen: I = np.where(u_explore < epsilon, random, greedy)
    return chosen


class QTables:
    """Q[b, n, o, a] for B worlds, N agents, O observations and A actions; Q starts at 0 [ours]."""

    def __init__(
        self, n_worlds: int, n_agents: int, n_obs: int, n_actions: int, dtype: str
    ) -> None:
        self.q = np.zeros((n_worlds, n_agents, n_obs, n_actions), dtype=dtype)
        self._b = np.arange(n_worlds)[:, None]
        self._n = np.arange(n_agents)[None, :]

    def rows(self, obs: I) -> F:
        """Q[b, n, o^p] for every world and agent: [B, N, A]."""
        return self.q[self._b, self._n, obs].astype(np.float64, copy=False)

    def get(self, obs: I, actions: I) -> F:
        return self.q[self._b, self._n, obs, actions].astype(np.float64, copy=False)

    def set(self, obs: I, actions: I, values: F, where: Bool) -> None:
        """Write values [B, N] into Q[b, n, o, a] where `where` holds (one entry per agent)."""
        old = self.q[self._b, self._n, obs, actions]
        self.q[self._b, self._n, obs, actions] = np.where(where, values, old)

    def blend_shared(
        self, delivery: Delivery, alpha1: float, alpha2: float, mode: consensus.Mode
    ) -> None:
        """Blend each delivered (o, a, Q) into the receiver's entry [paper: consensus].

        When several senders' values for one entry arrive in the same step, their mean is blended
        once [ours]; with one sender per entry (as with two agents) this is the paper's rule.
        """
        b, sender, receiver = np.nonzero(delivery.received)
        if b.size == 0:
            return
        o = delivery.payload[b, sender, 0].astype(np.int64)
        a = delivery.payload[b, sender, 1].astype(np.int64)
        shared = delivery.payload[b, sender, 2]
        _, n_agents, n_obs, n_actions = self.q.shape
        keys = ((b * n_agents + receiver) * n_obs + o) * n_actions + a
        unique, inverse = np.unique(keys, return_inverse=True)
        mean = np.bincount(inverse, weights=shared) / np.bincount(inverse)
        flat = self.q.reshape(-1)
        flat[unique] = consensus.blend(flat[unique].astype(np.float64), mean, alpha1, alpha2, mode)
