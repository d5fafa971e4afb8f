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
from dcbrl.arrays import F32, Bool, F, I
from dcbrl.cbr.case_base import touch
from dcbrl.cbr.retrieve import retrieve_case
from dcbrl.cbr.reuse import reuse_case
from dcbrl.cbr.vectors import case_message, retrieve_vector, set_query
from dcbrl.learners.base import LearnParams, Safety, StepBuffers, TeamState
from dcbrl.learners.tabular import choose, choose_safe


@jit_inline
def act_cases(p: LearnParams, team: TeamState, obs: I, acting: Bool, u: F, epsilon: float,
              buf: StepBuffers) -> None:
    """Steps 1-2 for one world's agents: the reused case's action (a^c into buf.message) or the
    solver's epsilon-greedy a^p, recorded as the TCB's case for o^p.

    With safety on (SPEC 6.3) a case whose action buf.allowed masks is not reused (the solver
    acts), and the solver chooses among the allowed moves; buf.interventions counts the choices
    the mask changed."""
    # short names for the loop (fields of the borrowed arguments: no reference count is taken,
    # `dcbrl._jit.BorrowingLower`)
    cb, used, tcb, touched = team.cases.cb, team.cases.used, team.cases.tcb, team.cases.touched
    action = cb.action
    q, actions, reused, message = team.q, buf.actions, buf.reused, buf.message
    allowed, safe = buf.allowed, p.safety != Safety.NONE
    for n in range(obs.shape[0]):
        o = obs[n]
        reused[n] = acting[n] and u[n, 2] < p.p_cb and retrieve_case(cb.present, n, o)
        if reused[n] and safe and not allowed[n, action[n, o]]:
            reused[n] = False  # the case's move is masked: the solver acts
            buf.interventions[0] += 1
        if reused[n]:
            touch(touched, n, o)
            actions[n] = reuse_case(cb, used, n, o, message)
            continue
        if safe:
            actions[n] = choose_safe(q, n, o, epsilon, u[n, 0], u[n, 1], allowed, acting[n],
                                     buf.interventions)
        else:
            actions[n] = choose(q, n, o, epsilon, u[n, 0], u[n, 1])
        if acting[n]:  # the TCB holds this episode's latest case for o
            touch(touched, n, o)
            tcb.present[n, o] = True
            tcb.action[n, o] = actions[n]


@jit_inline
def act_vectors(p: LearnParams, team: TeamState, obs: I, keys: F32, acting: Bool, u: F,
                epsilon: float, buf: StepBuffers) -> None:
    """Steps 1-2 with similarity retrieval (SPEC 6.5): RETRIEVE the nearest case within theta of
    o^p as a vector (keys [N, D], or decoded from the exact feature code obs), REUSE its action
    and send it as a^c with its key, else the solver's epsilon-greedy a^p over the Q row obs.

    Only the step's scratch is written (the query and the reused slot): `learn_world` marks the
    case used or records the TCB case, so greedy evaluation leaves the stores as they were.
    Safety as in `act_cases`."""
    vs, q = team.vectors, team.q
    actions, reused, message, allowed = buf.actions, buf.reused, buf.message, buf.allowed
    safe = p.safety != Safety.NONE
    slots, action = vs.slot, vs.action
    for n in range(obs.shape[0]):
        o = obs[n]
        code = set_query(vs, n, o, keys)
        slot = -1
        if acting[n] and u[n, 2] < p.p_cb:
            slot = retrieve_vector(vs, n, code, p.theta)
        if slot >= 0 and safe and not allowed[n, action[n, slot]]:
            slot = -1  # the case's move is masked: the solver acts
            buf.interventions[0] += 1
        slots[n] = slot
        reused[n] = slot >= 0
        if reused[n]:
            actions[n] = action[n, slot]
            case_message(vs, n, slot, message[n])
            continue
        if safe:
            actions[n] = choose_safe(q, n, o, epsilon, u[n, 0], u[n, 1], allowed, acting[n],
                                     buf.interventions)
        else:
            actions[n] = choose(q, n, o, epsilon, u[n, 0], u[n, 1])
