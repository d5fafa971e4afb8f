"""DCBRL's action (SPEC section 4, steps 1-3): each agent's CB first, a Q-learner as solver.

For every agent (`learners.step.act_world`, with `reuse_cell` or `reuse_vector`):
  1. with probability p_cb try the CB: RETRIEVE the case for o^p; if found, REUSE its action and
     broadcast the case (the communication action a^c; under "beta-finder" with its finder,
     SPEC 6.4);
  2. otherwise the problem solver (epsilon-greedy Q) picks a^p and a new case <o^p, a^p> goes
     into the TCB (it gets tv0 and er when RETAINed);
  3. the Q-table learns from the transition, always or only after solver steps
     (`dcbrl.learners.step.learn_world`).
Received cases go into TCB_others (`cbr.share`); the episode's end is `cbr.cycle.end_episode`.
"""

from __future__ import annotations

from dcbrl._jit import jit_inline
from dcbrl.arrays import F32
from dcbrl.cbr.case_base import touch
from dcbrl.cbr.reputation import finder_of
from dcbrl.cbr.retrieve import retrieve_case
from dcbrl.cbr.reuse import reuse_case
from dcbrl.cbr.vectors import case_message, retrieve_vector, set_query
from dcbrl.learners.base import LearnParams, StepBuffers, TeamState


@jit_inline
def reuse_cell(p: LearnParams, team: TeamState, n: int, o: int, acting: bool, u_cb: float,
               safe: bool, buf: StepBuffers) -> bool:
    """Steps 1-2 for agent n at o^p = o: with probability p_cb (draw u_cb) RETRIEVE its CB case
    for o and REUSE it (its action into buf.actions, a^c into buf.message). False when there is
    none, or (SPEC 6.3, `safe`) when buf.allowed masks its move, counted in buf.interventions:
    the solver then acts (`learners.step.act_world`)."""
    cb = team.cases.cb
    if not (acting and u_cb < p.p_cb and retrieve_case(cb.present, n, o)):
        return False
    if safe and not buf.allowed[n, cb.action[n, o]]:
        buf.interventions[0] += 1
        return False
    touch(team.cases.touched, n, o)
    buf.actions[n] = reuse_case(cb, team.cases.used, n, o, buf.message)
    if p.gate.finder:  # SPEC 6.4, "beta-finder": the case names its finder, the last field
        buf.message[n, buf.message.shape[1] - 1] = finder_of(team.trust, n, o)
    return True


@jit_inline
def record_solver_case(team: TeamState, n: int, o: int, a: int) -> None:
    """Step 2's new case <o^p, a^p> into agent n's TCB: the episode's latest case for o."""
    touch(team.cases.touched, n, o)
    team.cases.tcb.present[n, o] = True
    team.cases.tcb.action[n, o] = a


@jit_inline
def reuse_vector(p: LearnParams, team: TeamState, n: int, o: int, keys: F32, acting: bool,
                 u_cb: float, safe: bool, buf: StepBuffers) -> bool:
    """`reuse_cell` with similarity retrieval (SPEC 6.5): RETRIEVE the nearest case within theta
    of o^p as a vector (keys [N, D], or decoded from the exact feature code o), REUSE its action
    and send it as a^c with its key. Only the step's scratch is written (the query and the
    reused slot): `learn_world` marks the case used or records the TCB case, so greedy
    evaluation leaves the stores as they were."""
    vs = team.vectors
    code = set_query(vs, n, o, keys)
    slot = -1
    if acting and u_cb < p.p_cb:
        slot = retrieve_vector(vs, n, code, p.theta)
    if slot >= 0 and safe and not buf.allowed[n, vs.action[n, slot]]:
        slot = -1  # the case's move is masked: the solver acts
        buf.interventions[0] += 1
    vs.slot[n] = slot
    if slot < 0:
        return False
    buf.actions[n] = vs.action[n, slot]
    case_message(vs, n, slot, buf.message[n])
    if p.gate.finder:  # SPEC 6.4, "beta-finder": the case names its finder, the last field
        buf.message[n, buf.message.shape[1] - 1] = finder_of(team.trust, n, slot)
    return True
