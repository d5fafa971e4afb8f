"""The per-world step of every learner, written once: the compiled training loop
(`dcbrl.experiments.loop.run_world`) and the step-by-step API (`dcbrl.learners.team.Team`)
both run these functions, one world's agents at a time (arrays [N, ...]).

A step is act -> (env step) -> learn, which also decides who sends -> (channel) -> receive; at
an episode's end, `end_world`. Each function branches on `p.algorithm` (an `Algorithm`).
"""

from __future__ import annotations

import numpy as np

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import F32, Bool, F, I
from dcbrl.cbr.cycle import end_episode
from dcbrl.cbr.reputation import (
    forget_trust,
    gate_finders,
    gate_world,
    judge_cases,
    judge_entries,
    verify_finders,
)
from dcbrl.cbr.share import collect_world
from dcbrl.cbr.vectors import collect_vectors, end_vectors, learn_vectors
from dcbrl.learners.base import (
    Algorithm,
    LearnParams,
    Safety,
    StepBuffers,
    TeamState,
    Transition,
)
from dcbrl.learners.dcbrl import record_solver_case, reuse_cell, reuse_vector
from dcbrl.learners.independent import solver_action, td_update_world
from dcbrl.learners.tabular import blend_world

#: DCBRL's problem solver learns by Q-learning [paper].
SOLVER_RULE = int(Algorithm.Q)


@jit_inline
def exploration(p: LearnParams, episode: int) -> float:
    """epsilon_e = max(epsilon_min, epsilon * epsilon_decay^e) in training episode e [SPEC 6.2]."""
    if p.epsilon_decay == 1.0:
        return p.epsilon
    return max(p.epsilon_min, p.epsilon * p.epsilon_decay ** episode)


@jit_inline
def mask_hazards(p: LearnParams, team: TeamState, obs: I, allowed: Bool) -> None:
    """Safety "learned" (SPEC 6.3): mask each agent's (o, a) pairs whose hit, its own or a
    teammate's, was confirmed fewer than hazard_ttl episodes ago."""
    hazard, episode = team.hazard, team.episodes[0]
    for n in range(obs.shape[0]):
        for a in range(allowed.shape[1]):
            last = hazard[n, obs[n], a]
            if last >= 0 and episode - last < p.hazard_ttl:
                allowed[n, a] = False


@jit_inline
def act_world(p: LearnParams, team: TeamState, obs: I, keys: F32, acting: Bool, u: F,
              buf: StepBuffers) -> None:
    """a^p of every agent into buf.actions (DCBRL: steps 1-2 of SPEC 4, else epsilon-greedy).

    obs [N]: each agent's o^p as a table row (cell, feature index or tile); keys [N, D]: the
    same observation as a vector (SPEC 6.5; D = 0 where the world gives none), which
    similarity retrieval reads.

    The one place actions are chosen. With safety on, the caller has set buf.allowed (the
    sensed mask, `envs.grid.sensed_mask_world`, or all True) and learned hazards are masked
    here; greedy, random and case choices all keep to it (SPEC 6.3).
    """
    epsilon = exploration(p, team.episodes[0])
    if p.safety == Safety.LEARNED:
        mask_hazards(p, team, obs, buf.allowed)
    dcbrl, safe = p.algorithm == Algorithm.DCBRL, p.safety != Safety.NONE
    q, actions, reused = team.q, buf.actions, buf.reused
    for n in range(obs.shape[0]):
        o = obs[n]
        if dcbrl and p.similar:  # steps 1-2: the CB's case first
            reused[n] = reuse_vector(p, team, n, o, keys, acting[n], u[n, 2], safe, buf)
        elif dcbrl:
            reused[n] = reuse_cell(p, team, n, o, acting[n], u[n, 2], safe, buf)
        if dcbrl and reused[n]:
            continue
        actions[n] = solver_action(q, n, o, epsilon, u[n, 0], u[n, 1], safe, buf.allowed,
                                   acting[n], buf.interventions)
        if dcbrl and not p.similar and acting[n]:
            record_solver_case(team, n, o, actions[n])


@jit_inline
def learn_world(p: LearnParams, team: TeamState, tr: Transition, acting: Bool, u: F,
                buf: StepBuffers) -> None:
    """The acting agents' TD updates, then who sends (buf.send) what (buf.message).

    With safety on, the TD target's max runs over buf.next_allowed, the mask at s' (SPEC 6.3):
    "sensed" is set by the caller (the sensing at s'), "learned" here from the hazard memory
    at tr.next_obs.

    Baselines: every acting agent updates by its rule and, with `share`, sends (o, a, new Q).
    DCBRL: the solver learns by Q-learning (with `solver_only`, not after a reused case), and an
    agent that reused a case sends it (a^c) when `share_cases`. Safety "learned": an agent whose
    move hit an obstacle records the hazard (o, a) and sends it (buf.hazard_send).
    """
    dcbrl = p.algorithm == Algorithm.DCBRL
    update, reused, send, message, new_q = buf.update, buf.reused, buf.send, buf.message, buf.new_q
    for n in range(acting.shape[0]):
        update[n] = acting[n] and not (dcbrl and p.solver_only and reused[n])
    rule = SOLVER_RULE if dcbrl else p.algorithm
    if p.safety == Safety.LEARNED:
        buf.next_allowed[:] = True
        mask_hazards(p, team, tr.next_obs, buf.next_allowed)
    td_update_world(rule, p, team.q, team.temperature, tr, update, u, buf.next_allowed, new_q)
    obs, actions = tr.obs, tr.actions
    if dcbrl and p.similar:  # the reused case is marked used, the solver's case into the TCB
        learn_vectors(team.vectors, acting, reused, actions, obs)
    for n in range(acting.shape[0]):
        if dcbrl:
            send[n] = acting[n] and reused[n] and p.share_cases
        else:
            send[n] = acting[n] and p.share
            if acting[n]:
                message[n, 0], message[n, 1], message[n, 2] = obs[n], actions[n], new_q[n]
    if p.safety == Safety.LEARNED:
        hazard, hazard_send, hazard_message = team.hazard, buf.hazard_send, buf.hazard_message
        for n in range(acting.shape[0]):
            hazard_send[n] = acting[n] and tr.hit[n]
            if hazard_send[n]:
                hazard[n, obs[n], actions[n]] = team.episodes[0]
                hazard_message[n, 0], hazard_message[n, 1] = obs[n], actions[n]


@jit_inline
def receive_world(p: LearnParams, team: TeamState, received: Bool, payload: F) -> None:
    """Take in the delivered messages: cases into TCB_others (DCBRL), else the Q blend."""
    if p.algorithm == Algorithm.DCBRL:
        if p.gate.signed:  # "beta-finder-signed": forged finders dropped (compiled apart)
            verify_finders(team.trust, p.gate, received, payload)
        # (each defence's rule is compiled apart, and called only when it is in force)
        continuous = p.similar and team.vectors.lattice.shape[1] == 0  # keys name no Q row
        if p.gate.agree and not continuous:  # "beta-agree": evidence from the own Q's choice
            judge_cases(team.trust, p.gate, team.q, received, payload)
        if p.gate.beta:  # SPEC 6.4: drop distrusted senders
            gate_world(team.trust, p.gate, received)
        if p.gate.finder:  # and distrusted finders (compiled apart: the finder defences only)
            gate_finders(team.trust, p.gate, received, payload)
        if p.similar:
            collect_vectors(team.vectors, received, payload, p.gate)
            return
        collect_world(team.cases.others, received, payload, team.trust.others_from,
                      team.cases.touched, team.trust.others_finder, p.gate)
    else:  # SPEC 6.4 for the baselines: judge each Q-entry's sender, drop the distrusted
        judge_entries(team.trust, p.gate, team.q, received, payload, int(team.episodes[0]))
        blend_world(team.q, received, payload, p.w_self, p.alpha2)


@jit_inline
def receive_hazards_world(p: LearnParams, team: TeamState, received: Bool, payload: F) -> None:
    """Take in delivered hazards (o, a) [N, 2]: each receiver masks them from this episode on.

    With a sender-trust defence (SPEC 6.4) a hazard is judged as the sender's cases or Q-entries
    are: one from a sender the receiver distrusts is not taken in (`gate_world`, the one rule)
    [ours: a liar's hazards could mask a team's only way through]."""
    if p.gate.beta:
        gate_world(team.trust, p.gate, received)
    hazard, episode = team.hazard, team.episodes[0]
    for r in range(received.shape[1]):
        for s in range(received.shape[0]):
            if received[s, r]:
                o, a = int(payload[s, 0]), int(payload[s, 1])
                hazard[r, o, a] = max(hazard[r, o, a], episode)


@jit
def stored_cases(team: TeamState) -> int:
    """Cases held over one world's team (CB slots, or vector cases with similarity)."""
    return int(team.cases.cb.present.sum()) + int(team.vectors.present.sum())


@jit_inline
def end_world(p: LearnParams, team: TeamState, success: bool, reached: Bool, failure: bool,
              returns: F) -> int:
    """The episode's end (DCBRL: SPEC 4 steps 5-8); returns the change in stored cases.

    reached [N]: who is at its own target; with outcome "own" (SPEC 6.6) agent n learns from
    reached[n] and no obstacle hit, else every agent from the team's success. Counts the
    training episode (team.episodes) for epsilon_e and the hazards' age, and lets the sender
    reputation's old evidence fade (`forget_trust`).
    """
    team.episodes[0] += 1
    changed = 0
    if p.algorithm == Algorithm.DCBRL:
        outcome = np.empty(reached.shape[0], np.bool_)
        for n in range(reached.shape[0]):
            outcome[n] = (reached[n] and not failure) if p.trust.own_outcome else success
        if p.similar:
            changed = end_vectors(team.vectors, outcome, returns, p.trust, p.theta, team.trust,
                                  p.gate)
        else:
            changed = end_episode(team.cases, outcome, returns, p.trust, team.trust, p.gate)
    forget_trust(team.trust, p.gate)  # SPEC 6.4: old evidence fades (sender_trust_forget)
    return changed
