"""The per-world step of every learner, written once: the compiled training loop
(`dcbrl.experiments.loop.run_world`) and the step-by-step API (`dcbrl.learners.team.Team`)
both run these functions, one world's agents at a time (arrays [N, ...]).

A step is act -> (env step) -> learn, which also decides who sends -> (channel) -> receive; at
an episode's end, `end_world`. Each function branches on `p.algorithm` (an `Algorithm`).
"""

from __future__ import annotations

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import Bool, F, I
from dcbrl.cbr.cycle import end_episode
from dcbrl.cbr.reputation import gate_world
from dcbrl.cbr.share import collect_world
from dcbrl.learners.base import Algorithm, LearnParams, StepBuffers, TeamState, Transition
from dcbrl.learners.dcbrl import act_cases
from dcbrl.learners.independent import act_greedy, td_update_world
from dcbrl.learners.tabular import blend_world

#: DCBRL's problem solver learns by Q-learning [paper].
SOLVER_RULE = int(Algorithm.Q)


@jit_inline
def act_world(p: LearnParams, team: TeamState, obs: I, acting: Bool, u: F, buf: StepBuffers
              ) -> None:
    """a^p of every agent into buf.actions (DCBRL: steps 1-2 of SPEC 4, else epsilon-greedy)."""
    if p.algorithm == Algorithm.DCBRL:
        act_cases(p, team, obs, acting, u, buf)
    else:
        act_greedy(team.q, obs, u, p.epsilon, buf.actions)


@jit_inline
def learn_world(p: LearnParams, team: TeamState, tr: Transition, acting: Bool, u: F,
                buf: StepBuffers) -> None:
    """The acting agents' TD updates, then who sends (buf.send) what (buf.message).

    Baselines: every acting agent updates by its rule and, with `share`, sends (o, a, new Q).
    DCBRL: the solver learns by Q-learning (with `solver_only`, not after a reused case), and an
    agent that reused a case sends it (a^c) when `share_cases`.
    """
    dcbrl = p.algorithm == Algorithm.DCBRL
    update, reused, send, message, new_q = buf.update, buf.reused, buf.send, buf.message, buf.new_q
    for n in range(acting.shape[0]):
        update[n] = acting[n] and not (dcbrl and p.solver_only and reused[n])
    rule = SOLVER_RULE if dcbrl else p.algorithm
    td_update_world(rule, p, team.q, team.temperature, tr, update, u, new_q)
    obs, actions = tr.obs, tr.actions
    for n in range(acting.shape[0]):
        if dcbrl:
            send[n] = acting[n] and reused[n] and p.share_cases
        else:
            send[n] = acting[n] and p.share
            if acting[n]:
                message[n, 0], message[n, 1], message[n, 2] = obs[n], actions[n], new_q[n]


@jit_inline
def receive_world(p: LearnParams, team: TeamState, received: Bool, payload: F) -> None:
    """Take in the delivered messages: cases into TCB_others (DCBRL), else the Q blend."""
    if p.algorithm == Algorithm.DCBRL:
        gate_world(team.trust, p.gate, received)  # SPEC 6.4: drop distrusted senders
        collect_world(team.cases.others, received, payload, team.trust.others_from)
    else:
        blend_world(team.q, received, payload, p.w_self, p.alpha2)


@jit
def end_world(p: LearnParams, team: TeamState, success: bool, returns: F) -> int:
    """The episode's end (DCBRL: SPEC 4 steps 5-8); returns the change in stored cases."""
    if p.algorithm == Algorithm.DCBRL:
        return end_episode(team.cases, success, returns, p.trust, team.trust, p.gate)
    return 0
