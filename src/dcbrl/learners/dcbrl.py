"""DCBRL's action (SPEC section 4, steps 1-3): each agent's CB first, a Q-learner as solver.

For every agent, `act_cases`:
  1. with probability p_cb try the CB: RETRIEVE the case for o^p; if found, REUSE its action and
     broadcast the case (the communication action a^c);
  2. otherwise the problem solver (epsilon-greedy Q) picks a^p and a new case <o^p, a^p> goes
     into the TCB (it gets tv0 and er when RETAINed);
  3. the Q-table learns from the transition, always or only after solver steps
     (`dcbrl.learners.step.learn_world`).
Received cases go into TCB_others (`cbr.share`); the episode's end is `cbr.cycle.end_episode`.
"""

from __future__ import annotations

from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool, F, I
from dcbrl.cbr.case_base import CaseBase
from dcbrl.cbr.retrieve import retrieve_case
from dcbrl.cbr.reuse import reuse_case
from dcbrl.learners.base import LearnParams, StepBuffers, TeamState
from dcbrl.learners.tabular import choose


@jit_inline
def act_cases(p: LearnParams, team: TeamState, obs: I, acting: Bool, u: F, buf: StepBuffers
              ) -> None:
    """Steps 1-2 for one world's agents: the reused case's action (a^c into buf.message) or the
    solver's epsilon-greedy a^p, recorded as the TCB's case for o^p."""
    cases = team.cases
    for n in range(obs.shape[0]):
        o = obs[n]
        cb = CaseBase(cases.cb.present[n], cases.cb.action[n], cases.cb.tv[n], cases.cb.er[n])
        buf.reused[n] = acting[n] and u[n, 2] < p.p_cb and retrieve_case(cb.present, o)
        if buf.reused[n]:
            buf.actions[n] = reuse_case(cb, cases.used[n], o, buf.message[n])
            continue
        buf.actions[n] = choose(team.q[n, o], p.epsilon, u[n, 0], u[n, 1])
        if acting[n]:  # the TCB holds this episode's latest case for o
            cases.tcb.present[n, o] = True
            cases.tcb.action[n, o] = buf.actions[n]
