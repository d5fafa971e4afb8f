"""DCBRL (SPEC section 4): each agent's own CBR cycle over its case base, a Q-learner as solver.

One step, for every acting agent of every world at once:
  1. with probability p_cb try the CB: RETRIEVE the case for o^p; if found, REUSE its action and
     broadcast the case (the communication action a^c);
  2. otherwise the problem solver (epsilon-greedy Q) picks a^p and a new case <o^p, a^p, 0.5, none>
     goes into the TCB;
  3. the Q-table learns from the transition (always, or only after solver steps).
Cases received from others go into TCB_others. At an episode's end: REVISE, RETAIN (on success),
merge TCB_others, remove cases with tv < trust_min; then the episode's stores are emptied.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcbrl.cbr import retain as retain_
from dcbrl.cbr import share
from dcbrl.cbr.case_base import Cases
from dcbrl.cbr.retrieve import retrieve
from dcbrl.cbr.reuse import reuse
from dcbrl.cbr.revise import revise
from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import CASE
from dcbrl.learners import qlearning
from dcbrl.learners.base import Bool, F, I, Outgoing
from dcbrl.learners.independent import N_UNIFORMS
from dcbrl.learners.params import DCBRLParams
from dcbrl.learners.tabular import QTables, epsilon_greedy
from dcbrl.streams import UniformStream


class DCBRL:
    """A DCBRL team in each of B worlds: CB, TCB, TCB_others and a Q-table per agent."""

    message = CASE

    def __init__(
        self,
        params: DCBRLParams,
        n_agents: int,
        n_obs: int,
        n_actions: int,
        generators: list[np.random.Generator],
    ) -> None:
        self.params = params
        b = self.n_worlds = len(generators)
        self.tables = QTables(b, n_agents, n_obs, n_actions, params.dtype)
        self.cb = Cases.empty(b, n_agents, n_obs)
        self.tcb = Cases.empty(b, n_agents, n_obs)
        self.others = Cases.empty(b, n_agents, n_obs)
        self.used = np.zeros((b, n_agents, n_obs), dtype=bool)
        self.uniforms = UniformStream(generators, (n_agents, N_UNIFORMS))
        self._b = np.arange(b)[:, None]
        self._n = np.arange(n_agents)[None, :]
        self._reused = np.zeros((b, n_agents), dtype=bool)
        self._case_msg = np.zeros((b, n_agents, len(CASE.fields)))

    def act(self, obs: I, acting: Bool) -> I:
        u = self.uniforms.next()
        p = self.params
        found, cb_action = retrieve(self.cb, obs)
        reusing = acting & (u[..., 2] < p.p_cb) & found
        self._case_msg = reuse(self.cb, self.used, obs, reusing)
        solver = epsilon_greedy(self.tables.rows(obs), p.epsilon, u[..., 0], u[..., 1])
        actions = np.where(reusing, cb_action, solver)
        new_case = acting & ~reusing  # <o^p, a^p, 0.5, none> into the TCB, replacing this o's
        b, n = self._b, self._n
        self.tcb.present[b, n, obs] |= new_case
        self.tcb.action[b, n, obs] = np.where(new_case, actions, self.tcb.action[b, n, obs])
        self.tcb.tv[b, n, obs] = np.where(new_case, p.tv0, self.tcb.tv[b, n, obs])
        self._reused = reusing
        return actions

    def learn(self, obs: I, actions: I, rewards: F, next_obs: I, absorbing: Bool, acting: Bool
              ) -> Outgoing:
        p = self.params
        update = acting if p.q_update == "always" else acting & ~self._reused
        q_sa = self.tables.get(obs, actions)
        q_next = self.tables.rows(next_obs).max(axis=-1)
        target = qlearning.td_target(rewards, q_next, absorbing, p.gamma)
        self.tables.set(obs, actions, qlearning.update(q_sa, target, p.alpha), update)
        return Outgoing(self._reused & p.share_cases, self._case_msg)

    def receive(self, delivery: Delivery) -> None:
        share.collect(self.others, delivery)

    def end_episodes(self, worlds: I, success: Bool, returns: F) -> None:
        p = self.params
        cb = self.cb.take(worlds)
        revise(cb, self.used[worlds], success, returns, p.trust_up, p.trust_down)
        retain_.retain(cb, self.tcb.take(worlds), success, returns, p.tv0)
        retain_.merge_shared(cb, self.others.take(worlds), p.tv0)
        retain_.forget(cb, p.trust_min)
        self.cb.put(worlds, cb)
        self.tcb.clear(worlds)
        self.others.clear(worlds)
        self.used[worlds] = False

    def case_base_size(self) -> I:
        return self.cb.size()

    def state(self) -> dict[str, NDArray[Any]]:
        return {
            "q": self.tables.q,
            "cb_present": self.cb.present,
            "cb_action": self.cb.action,
            "cb_tv": self.cb.tv,
            "cb_er": self.cb.er,
        }

    def load_state(self, arrays: dict[str, NDArray[Any]]) -> None:
        self.tables.q[...] = arrays["q"]
        self.cb.present[...] = arrays["cb_present"]
        self.cb.action[...] = arrays["cb_action"]
        self.cb.tv[...] = arrays["cb_tv"]
        self.cb.er[...] = arrays["cb_er"]
