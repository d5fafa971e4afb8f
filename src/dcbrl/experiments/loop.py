"""The training loop: one compiled kernel plays every episode of one world, world after world.

One step of a world, read top to bottom in `run_world`: draw the world's uniforms, act (DCBRL:
retrieve/reuse or solve), env step, learn, send over the channel, deliver, receive; at the
episode's end the learner's end-of-episode work (DCBRL: revise, retain, merge, forget), the
record, and the reset. Each piece is the function of its own module (`envs.grid.step_world`,
`learners.*.act_world`/`learn_world`, `comms.channel.send_world`, `cbr.*`), the same code the
step-by-step API (`GridWorlds`, the learner classes, `Channel`) runs.

Worlds are independent and each draws from its own seed's generators, so a world's records do
not depend on how many worlds share a job, nor on their order (DESIGN.md, "Randomness").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit
from dcbrl.cbr.share import collect_world
from dcbrl.comms.channel import ChannelConfig, deliver_world, send_world
from dcbrl.envs.grid import GridWorlds, step_world
from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.records import EpisodeRecords
from dcbrl.learners import Learner, independent, make_learner
from dcbrl.learners import dcbrl as dcbrl_
from dcbrl.learners.consensus import self_weight
from dcbrl.learners.params import LearnerParams
from dcbrl.learners.tabular import blend_world
from dcbrl.streams import world_generators

#: Algorithm codes of the kernel: the three update rules, and DCBRL.
DCBRL_CODE = 3
#: Steps of uniforms drawn at once (the streams do not depend on it).
BLOCK = 256


@dataclass
class TrainResult:
    records: EpisodeRecords
    learner: Learner


@jit
def _observe(pos: NDArray[np.int64], phase: int, codes: NDArray[np.int64], obs: NDArray[np.int64]
             ) -> None:
    """o^p: the cell, times 256 plus the neighbour code when the scenario observes neighbours."""
    for n in range(pos.shape[0]):
        obs[n] = pos[n] if codes.shape[1] == 0 else pos[n] * 256 + codes[phase, pos[n]]


@jit
def run_world(  # noqa: C901 - one step of the algorithm, read top to bottom
    algorithm: int,
    learner_rng: np.random.Generator,
    channel_rng: np.random.Generator,
    env: Any,
    state: Any,
    params: Any,
    channel: Any,
    records: Any,
) -> None:
    """Play all the episodes of one world, updating its learner state and filling its records."""
    (starts, targets, target_cells, team, collisions, next_cell, obstacles, phase_starts, codes,
     r_obstacle, r_target, r_step, max_steps) = env
    (q, temperature, cb_present, cb_action, cb_tv, cb_er, used, tcb_present, tcb_action, tcb_tv,
     tcb_er, oth_present, oth_action, oth_tv, oth_er) = state
    (epsilon, alpha, gamma, beta, k, nu, share, w_self, alpha2, p_cb, tv0, trust_up, trust_down,
     trust_min, solver_only, share_cases) = params
    delay, drop, max_range, width, message_bytes, ring_received, ring_payload = channel
    rec_phase, rec_success, rec_return, rec_steps, rec_messages, rec_bytes, rec_cb = records

    n_agents = starts.shape[0]
    n_fields = ring_payload.shape[2]
    n_episodes = rec_success.shape[0]
    pos, at_target = starts.copy(), np.zeros(n_agents, np.bool_)
    claimed = np.zeros(target_cells.shape[0], np.bool_)
    t_episode = np.zeros(1, np.int64)
    returns, steps = np.zeros(n_agents), np.zeros(n_agents, np.int64)
    obs, next_obs = np.empty(n_agents, np.int64), np.empty(n_agents, np.int64)
    actions = np.zeros(n_agents, np.int64)
    rewards, acting = np.zeros(n_agents), np.zeros(n_agents, np.bool_)
    absorbing, hit = np.zeros(n_agents, np.bool_), np.zeros(n_agents, np.bool_)
    arrived = np.zeros(n_agents, np.bool_)
    u_block, u_drop = np.empty((BLOCK, n_agents, 4)), np.ones((n_agents, n_agents))
    drop_block = np.ones((BLOCK, n_agents, n_agents))
    send, reused = np.zeros(n_agents, np.bool_), np.zeros(n_agents, np.bool_)
    update = np.zeros(n_agents, np.bool_)
    message, solver_message = np.zeros((n_agents, n_fields)), np.zeros((n_agents, 3))
    received, payload = np.zeros((n_agents, n_agents), np.bool_), np.zeros((n_agents, n_fields))
    episode, t, messages, cb_size = 0, 0, 0, int(cb_present.sum())
    phase = int(np.searchsorted(phase_starts, episode, side="right")) - 1
    _observe(pos, phase, codes, obs)
    while True:
        if t % BLOCK == 0:  # the world's uniforms, 4 per agent and step, used or not
            u_block = learner_rng.random((BLOCK, n_agents, 4))
            if drop > 0:
                drop_block = channel_rng.random((BLOCK, n_agents, n_agents))
        u = u_block[t % BLOCK]
        # act
        for n in range(n_agents):
            acting[n] = not at_target[n]
        if algorithm == DCBRL_CODE:
            dcbrl_.act_world(q, cb_present, cb_action, cb_tv, cb_er, used, tcb_present,
                             tcb_action, tcb_tv, obs, acting, u, epsilon, p_cb, tv0, actions,
                             reused, message)
        else:
            independent.act_world(q, obs, u, epsilon, actions)
        # env step
        success, failure, truncated = step_world(
            pos, at_target, claimed, t_episode, returns, steps, actions, phase, next_cell,
            obstacles, targets, target_cells, team, collisions, r_obstacle, r_target, r_step,
            max_steps, rewards, acting, absorbing, hit, arrived)
        _observe(pos, phase, codes, next_obs)
        # learn
        if algorithm == DCBRL_CODE:
            for n in range(n_agents):
                update[n] = acting[n] and not (solver_only and reused[n])
            independent.learn_world(independent.RULE_Q, q, temperature, obs, actions, rewards,
                                    next_obs, absorbing, update, u, alpha, gamma, 0.0, 0.0, 1.0,
                                    False, send, solver_message)
            for n in range(n_agents):
                send[n] = reused[n] and share_cases
        else:
            independent.learn_world(algorithm, q, temperature, obs, actions, rewards, next_obs,
                                    absorbing, acting, u, alpha, gamma, beta, k, nu, share, send,
                                    message)
        # communicate: send, deliver what is due, receive
        for n in range(n_agents):
            send[n] &= acting[n]
        if drop > 0:
            u_drop = drop_block[t % BLOCK]
        sent, _ = send_world(ring_received, ring_payload, t + delay, send, message, pos, width,
                             max_range, drop, u_drop)
        messages += sent
        deliver_world(ring_received, ring_payload, t, received, payload)
        t += 1
        if algorithm == DCBRL_CODE:
            collect_world(oth_present, oth_action, oth_er, received, payload)
        else:
            blend_world(q, received, payload, w_self, alpha2)
        if not (success or failure or truncated):
            obs[:] = next_obs
            continue
        # the episode's end
        if algorithm == DCBRL_CODE:
            cb_size += dcbrl_.end_world(cb_present, cb_action, cb_tv, cb_er, used, tcb_present,
                                        tcb_action, tcb_tv, tcb_er, oth_present, oth_action,
                                        oth_tv, oth_er, success, returns, trust_up, trust_down,
                                        trust_min, tv0)
        rec_phase[episode] = phase
        rec_success[episode] = success
        rec_return[episode] = returns.sum()
        rec_steps[episode] = steps.sum()
        rec_messages[episode] = messages
        rec_bytes[episode] = messages * message_bytes
        rec_cb[episode] = cb_size
        messages = 0
        episode += 1
        if episode >= n_episodes:
            return
        pos[:] = starts
        at_target[:] = False
        claimed[:] = False
        t_episode[0] = 0
        returns[:] = 0.0
        steps[:] = 0
        phase = int(np.searchsorted(phase_starts, episode, side="right")) - 1
        _observe(pos, phase, codes, obs)


def _state(learner: Learner, b: int, n_agents: int) -> tuple[NDArray[Any], ...]:
    """World b's learner arrays, in `run_world`'s order (empty case stores for the baselines)."""
    if isinstance(learner, dcbrl_.DCBRL):
        stores = [learner.cb, learner.tcb, learner.others]
        cb, tcb, oth = ((s.present[b], s.action[b], s.tv[b], s.er[b]) for s in stores)
        return (learner.tables.q[b], independent.NO_TEMPERATURE, *cb, learner.used[b], *tcb, *oth)
    assert isinstance(learner, independent.IndependentQ)
    none = (np.zeros((n_agents, 0), np.bool_), np.zeros((n_agents, 0), np.int64),
            np.zeros((n_agents, 0)), np.zeros((n_agents, 0)))
    return (learner.tables.q[b], learner.world_temperature(b), *none, none[0], *none, *none)


def _params(p: LearnerParams) -> tuple[Any, ...]:
    """The parameters in `run_world`'s order (those an algorithm lacks take neutral values)."""
    g = p.model_dump()
    w_self = self_weight(g.get("alpha1", 1.0), g.get("consensus", "convex"))
    return (p.epsilon, p.alpha, p.gamma, float(g.get("beta", 0.0)), float(g.get("k", 0.0)),
            float(g.get("nu", 1.0)), bool(g.get("share", False)), w_self,
            float(g.get("alpha2", 0.0)), float(g.get("p_cb", 0.0)), float(g.get("tv0", 0.5)),
            float(g.get("trust_up", 0.0)), float(g.get("trust_down", 0.0)),
            float(g.get("trust_min", 0.0)), g.get("q_update") == "solver-only",
            bool(g.get("share_cases", False)))


def train(
    scenario: Scenario,
    algorithm: str,
    params: LearnerParams,
    seeds: Sequence[int],
    episodes: int | None = None,
    channel: ChannelConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train one team per seed; returns the per-episode records [len(seeds), E] and the teams."""
    seeds = list(seeds)
    n_worlds, n_agents = len(seeds), scenario.n_agents
    n_episodes = episodes if episodes is not None else scenario.total_episodes
    cfg = channel or ChannelConfig()
    grid = GridWorlds(scenario, 1)  # the scenario's lookup tables
    learner = make_learner(algorithm, params, n_agents, scenario.n_observations,
                           scenario.n_actions, world_generators(seeds, "learner"))
    code = DCBRL_CODE if algorithm == "dcbrl" else getattr(learner, "rule")  # noqa: B009
    r = scenario.rewards
    codes = grid.neighbour_code if grid.neighbour_code is not None else np.zeros((1, 0), np.int64)
    env = (grid.starts, grid.targets, grid.target_cells, grid.team,
           scenario.options.collisions, grid.next_cell, grid.obstacles, grid.phase_starts, codes,
           float(r.obstacle), float(r.target), float(r.step), scenario.max_steps)
    kind = learner.message
    rec = EpisodeRecords.empty(n_worlds, n_episodes)
    learner_rngs = getattr(learner, "uniforms").generators  # noqa: B009 - "learner" streams
    # the channel's streams are drawn only with drop > 0 (the kernel's argument otherwise idle)
    channel_rngs = world_generators(seeds, "channel") if cfg.drop > 0 else learner_rngs
    values = _params(params)
    for b in range(n_worlds):
        ring = (np.zeros((cfg.delay + 1, n_agents, n_agents), np.bool_),
                np.zeros((cfg.delay + 1, n_agents, len(kind.fields))))
        link = (cfg.delay, cfg.drop, -1 if cfg.range is None else cfg.range, scenario.width,
                kind.size_bytes, *ring)
        run_world(code, learner_rngs[b], channel_rngs[b], env, _state(learner, b, n_agents),
                  values, link, tuple(getattr(rec, f.name)[b] for f in fields(rec)))
        if progress is not None:
            progress(n_episodes)
    return TrainResult(rec, learner)
