"""MA-QL, MA-LQL and MA-HQL: independent Q-learners with Q-value sharing (SPEC section 3).

The three differ only in `_update`, the rule that turns (Q(s,a), TD target) into the new Q(s,a).
After each update an agent broadcasts the entry it updated, (o, a, Q(o,a)); receivers blend it.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import Q_VALUE
from dcbrl.learners import hysteretic, lenient, qlearning
from dcbrl.learners.base import Bool, F, I, Outgoing
from dcbrl.learners.params import HystereticParams, LenientParams, QParams
from dcbrl.learners.tabular import QTables, epsilon_greedy
from dcbrl.streams import UniformStream

#: Uniform draws per agent and step: explore?, which action, (DCBRL) CB?, (lenient) ignore?
N_UNIFORMS = 4


class IndependentQ:
    """MA-QL: each agent's own epsilon-greedy Q-table, updated by Q-learning, entries shared."""

    message = Q_VALUE
    params: QParams

    def __init__(
        self,
        params: QParams,
        n_agents: int,
        n_obs: int,
        n_actions: int,
        generators: list[np.random.Generator],
    ) -> None:
        self.params = params
        self.n_worlds = len(generators)
        self.tables = QTables(self.n_worlds, n_agents, n_obs, n_actions, params.dtype)
        self.uniforms = UniformStream(generators, (n_agents, N_UNIFORMS))
        self._u = np.zeros((self.n_worlds, n_agents, N_UNIFORMS))

    def act(self, obs: I, acting: Bool) -> I:
        self._u = self.uniforms.next()
        u = self._u
        return epsilon_greedy(self.tables.rows(obs), self.params.epsilon, u[..., 0], u[..., 1])

    def learn(self, obs: I, actions: I, rewards: F, next_obs: I, absorbing: Bool, acting: Bool
              ) -> Outgoing:
        q_sa = self.tables.get(obs, actions)
        q_next = self.tables.rows(next_obs).max(axis=-1)
        target = qlearning.td_target(rewards, q_next, absorbing, self.params.gamma)
        new = self._update(q_sa, target, obs, actions, acting)
        self.tables.set(obs, actions, new, acting)
        payload = np.stack([obs, actions, new], axis=-1).astype(np.float64)
        return Outgoing(acting & self.params.share, payload)

    def _update(self, q_sa: F, target: F, obs: I, actions: I, acting: Bool) -> F:
        return qlearning.update(q_sa, target, self.params.alpha)

    def receive(self, delivery: Delivery) -> None:
        p = self.params
        self.tables.blend_shared(delivery, p.alpha1, p.alpha2, p.consensus)

    def end_episodes(self, worlds: I, success: Bool, returns: F) -> None:
        return None

    def case_base_size(self) -> I:
        return np.zeros(self.n_worlds, dtype=np.int64)

    def state(self) -> dict[str, NDArray[Any]]:
        return {"q": self.tables.q}

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        self.tables.q[...] = arrays["q"]


class HystereticQ(IndependentQ):
    """MA-HQL: alpha for non-negative TD errors, beta for negative ones."""

    params: HystereticParams

    def _update(self, q_sa: F, target: F, obs: I, actions: I, acting: Bool) -> F:
        return hysteretic.update(q_sa, target, self.params.alpha, self.params.beta)


class LenientQ(IndependentQ):
    """MA-LQL: negative TD errors ignored with probability 1 - exp(-K T(s,a)); T decays."""

    params: LenientParams

    def __init__(self, params: LenientParams, *args: Any) -> None:
        super().__init__(params, *args)
        self.temperature = np.full(self.tables.q.shape, params.t0, dtype=np.float64)

    def _update(self, q_sa: F, target: F, obs: I, actions: I, acting: Bool) -> F:
        b, n = self.tables._b, self.tables._n
        t = self.temperature[b, n, obs, actions]
        p = self.params
        new = lenient.update(q_sa, target, p.alpha, t, p.k, self._u[..., 3])
        self.temperature[b, n, obs, actions] = np.where(acting, lenient.decay(t, p.nu), t)
        return new

    def state(self) -> dict[str, NDArray[Any]]:
        return {"q": self.tables.q, "temperature": self.temperature}

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        super().load_state(arrays)
        self.temperature[...] = arrays["temperature"]
