"""DCBRL (SPEC section 4): each agent's own CBR cycle over its case base, a Q-learner as solver.

One step, for every acting agent (`act_world`, then the solver's update in `learn`):
  1. with probability p_cb try the CB: RETRIEVE the case for o^p; if found, REUSE its action and
     broadcast the case (the communication action a^c);
  2. otherwise the problem solver (epsilon-greedy Q) picks a^p and a new case <o^p, a^p, 0.5, none>
     goes into the TCB;
  3. the Q-table learns from the transition (always, or only after solver steps).
Cases received from others go into TCB_others (`cbr.share`). At an episode's end (`end_world`):
REVISE, RETAIN (on success), merge TCB_others, remove cases with tv < trust_min; then the
episode's stores are emptied. Each phase is the function of its own `cbr` module.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline
from dcbrl.cbr import share
from dcbrl.cbr.case_base import Cases
from dcbrl.cbr.retain import adopt_case, forget_case
from dcbrl.cbr.retrieve import retrieve_case
from dcbrl.cbr.reuse import reuse_case
from dcbrl.cbr.revise import revise_case
from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import CASE
from dcbrl.learners.base import Bool, F, I, Outgoing
from dcbrl.learners.independent import N_UNIFORMS, NO_TEMPERATURE, RULE_Q, learn_world
from dcbrl.learners.params import DCBRLParams
from dcbrl.learners.tabular import QTables, Table, choose
from dcbrl.streams import UniformStream


@jit_inline
def act_world(
    q: Table,
    cb_present: Bool, cb_action: I, cb_tv: F, cb_er: F, used: Bool,
    tcb_present: Bool, tcb_action: I, tcb_tv: F,
    obs: I, acting: Bool, u: F, epsilon: float, p_cb: float, tv0: float,
    actions: I, reused: Bool, message: F,
) -> None:
    """Steps 1-3 of SPEC section 4 for one world's agents (arrays [N, ...]).

    With probability p_cb RETRIEVE the case for o^p and, if found, REUSE it (a^c in message);
    otherwise the solver's epsilon-greedy a^p, and a new case <o^p, a^p, tv0, none> in the TCB.
    """
    for n in range(obs.shape[0]):
        o = obs[n]
        found, _ = retrieve_case(cb_present[n], cb_action[n], o)
        reused[n] = acting[n] and u[n, 2] < p_cb and found
        if reused[n]:
            actions[n] = reuse_case(cb_action[n], cb_tv[n], cb_er[n], used[n], o, message[n])
            continue
        actions[n] = choose(q[n, o], epsilon, u[n, 0], u[n, 1])
        if acting[n]:  # the TCB holds this episode's latest case for o
            tcb_present[n, o] = True
            tcb_action[n, o] = actions[n]
            tcb_tv[n, o] = tv0


@jit
def end_world(
    cb_present: Bool, cb_action: I, cb_tv: F, cb_er: F, used: Bool,
    tcb_present: Bool, tcb_action: I, tcb_tv: F, tcb_er: F,
    others_present: Bool, others_action: I, others_tv: F, others_er: F,
    success: bool, returns: F,
    trust_up: float, trust_down: float, trust_min: float, tv0: float,
) -> int:
    """Steps 5-8 of SPEC section 4 at one world's episode end, then its episode stores emptied:
    REVISE the used cases, RETAIN the TCB (on success), merge TCB_others, remove low trust.

    Only the slots this episode touched (a case used, made or received) can change, so only
    those are visited; a stored case elsewhere keeps its tv, which passed the removal test
    when it last changed. Returns the change in the number of stored cases.
    """
    change = 0
    for n in range(cb_present.shape[0]):
        present, action, tv, er = cb_present[n], cb_action[n], cb_tv[n], cb_er[n]
        for o in range(cb_present.shape[1]):
            if not (used[n, o] or tcb_present[n, o] or others_present[n, o]):
                continue
            if used[n, o]:
                revise_case(tv, er, o, success, returns[n], trust_up, trust_down)
            if tcb_present[n, o] and success:  # RETAIN: er = this episode's return
                change += adopt_case(present, action, tv, er, o, tcb_action[n, o], returns[n],
                                     tv0)
            if others_present[n, o]:  # merge a received case
                change += adopt_case(present, action, tv, er, o, others_action[n, o],
                                     others_er[n, o], tv0)
            change -= forget_case(present, tv, o, trust_min)
            used[n, o] = tcb_present[n, o] = others_present[n, o] = False  # stores emptied
            tcb_tv[n, o] = others_tv[n, o] = 0.5
            tcb_er[n, o] = others_er[n, o] = np.nan
    return change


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
        self._u = np.zeros((b, n_agents, N_UNIFORMS))
        self._reused = np.zeros((b, n_agents), dtype=bool)
        self._case_msg = np.zeros((b, n_agents, len(CASE.fields)))

    def act(self, obs: I, acting: Bool) -> I:
        u = self.uniforms.next()
        p = self.params
        actions = np.empty_like(obs)
        for b in range(self.n_worlds):
            act_world(self.tables.q[b], *self._cases(b, self.cb), self.used[b],
                      *self._cases(b, self.tcb)[:3], obs[b], acting[b], u[b], p.epsilon,
                      p.p_cb, p.tv0, actions[b], self._reused[b], self._case_msg[b])
        self._u = u
        return actions

    def learn(self, obs: I, actions: I, rewards: F, next_obs: I, absorbing: Bool, acting: Bool
              ) -> Outgoing:
        """The solver's Q-learning update; the message is the case reused at this step."""
        p = self.params
        update = acting if p.q_update == "always" else acting & ~self._reused
        unused = np.zeros(obs.shape[1], dtype=bool), np.zeros((obs.shape[1], 3))
        for b in range(self.n_worlds):
            learn_world(RULE_Q, self.tables.q[b], NO_TEMPERATURE, obs[b], actions[b], rewards[b],
                        next_obs[b], absorbing[b], update[b], self._u[b], p.alpha, p.gamma,
                        0.0, 0.0, 1.0, False, *unused)
        return Outgoing(self._reused & p.share_cases, self._case_msg.copy())

    def receive(self, delivery: Delivery) -> None:
        share.collect(self.others, delivery)

    def end_episodes(self, worlds: I, success: Bool, returns: F) -> None:
        p = self.params
        for i, b in enumerate(worlds):
            end_world(*self._cases(b, self.cb), self.used[b], *self._cases(b, self.tcb),
                      *self._cases(b, self.others), bool(success[i]), returns[i],
                      p.trust_up, p.trust_down, p.trust_min, p.tv0)

    @staticmethod
    def _cases(b: int, store: Cases) -> tuple[Bool, I, F, F]:
        return store.present[b], store.action[b], store.tv[b], store.er[b]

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
