"""MA-QL, MA-LQL and MA-HQL: independent Q-learners with Q-value sharing (SPEC section 3).

The three differ only in their update rule (`qlearning`, `hysteretic`, `lenient`), the function
that turns (Q(s,a), TD target) into the new Q(s,a); `learn_world` applies the chosen one. After
each update an agent broadcasts the entry it updated, (o, a, Q(o,a)); receivers blend it in.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline
from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import Q_VALUE
from dcbrl.learners import hysteretic, lenient, qlearning
from dcbrl.learners.base import Bool, F, I, Outgoing
from dcbrl.learners.params import HystereticParams, LenientParams, QParams
from dcbrl.learners.tabular import QTables, Table, choose, row_max
from dcbrl.streams import UniformStream

#: Uniform draws per agent and step: explore?, which action, (DCBRL) CB?, (lenient) ignore?
N_UNIFORMS = 4
#: Update rules, as `learn_world` knows them.
RULE_Q, RULE_HYSTERETIC, RULE_LENIENT = 0, 1, 2
#: The temperature table of learners without one.
NO_TEMPERATURE = np.ones((1, 1, 1))


@jit_inline
def act_world(q: Table, obs: I, u: F, epsilon: float, actions: I) -> None:
    """Each agent's epsilon-greedy a^p for its o^p; q [N, O, A], obs [N], u [N, 4] -> actions."""
    for n in range(obs.shape[0]):
        actions[n] = choose(q[n, obs[n]], epsilon, u[n, 0], u[n, 1])


@jit_inline
def learn_world(
    rule: int,
    q: Table,
    temperature: F,
    obs: I,
    actions: I,
    rewards: F,
    next_obs: I,
    absorbing: Bool,
    update: Bool,
    u: F,
    alpha: float,
    gamma: float,
    beta: float,
    k: float,
    nu: float,
    share: bool,
    send: Bool,
    message: F,
) -> None:
    """One world's TD updates (s, a, r, s', absorbing) of the agents in `update` [N].

    Each updated agent sends (o, a, new Q) when `share` (send [N], message [N, 3] are outputs).
    """
    for n in range(obs.shape[0]):
        send[n] = False
        if not update[n]:
            continue
        s, a = obs[n], actions[n]
        q_sa = float(q[n, s, a])
        target = qlearning.td_target(rewards[n], row_max(q[n, next_obs[n]]), absorbing[n], gamma)
        if rule == RULE_Q:
            new = qlearning.update(q_sa, target, alpha)
        elif rule == RULE_HYSTERETIC:
            new = hysteretic.update(q_sa, target, alpha, beta)
        else:
            t = temperature[n, s, a]
            new = lenient.update(q_sa, target, alpha, t, k, u[n, 3])
            temperature[n, s, a] = lenient.decay(t, nu)
        q[n, s, a] = new
        send[n] = share
        message[n, 0], message[n, 1], message[n, 2] = s, a, new


class IndependentQ:
    """MA-QL: each agent's own epsilon-greedy Q-table, updated by Q-learning, entries shared."""

    message = Q_VALUE
    rule = RULE_Q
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

    def world_temperature(self, b: int) -> F:
        """World b's leniency temperatures (none for MA-QL and MA-HQL)."""
        return NO_TEMPERATURE

    def act(self, obs: I, acting: Bool) -> I:
        self._u = self.uniforms.next()
        actions = np.empty_like(obs)
        for b in range(self.n_worlds):
            act_world(self.tables.q[b], obs[b], self._u[b], self.params.epsilon, actions[b])
        return actions

    def learn(self, obs: I, actions: I, rewards: F, next_obs: I, absorbing: Bool, acting: Bool
              ) -> Outgoing:
        p = self.params
        beta = getattr(p, "beta", 0.0)
        k, nu = getattr(p, "k", 0.0), getattr(p, "nu", 1.0)
        send = np.zeros(obs.shape, dtype=bool)
        message = np.zeros((*obs.shape, len(Q_VALUE.fields)))
        for b in range(self.n_worlds):
            learn_world(self.rule, self.tables.q[b], self.world_temperature(b), obs[b], actions[b],
                        rewards[b], next_obs[b], absorbing[b], acting[b], self._u[b], p.alpha,
                        p.gamma, beta, k, nu, p.share, send[b], message[b])
        return Outgoing(send, message)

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

    rule = RULE_HYSTERETIC
    params: HystereticParams


class LenientQ(IndependentQ):
    """MA-LQL: negative TD errors ignored with probability 1 - exp(-K T(s,a)); T decays."""

    rule = RULE_LENIENT
    params: LenientParams

    def __init__(self, params: LenientParams, *args: Any) -> None:
        super().__init__(params, *args)
        self.temperature = np.full(self.tables.q.shape, params.t0, dtype=np.float64)

    def world_temperature(self, b: int) -> F:
        world: F = self.temperature[b]
        return world

    def state(self) -> dict[str, NDArray[Any]]:
        return {"q": self.tables.q, "temperature": self.temperature}

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        super().load_state(arrays)
        self.temperature[...] = arrays["temperature"]
