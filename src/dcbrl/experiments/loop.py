"""The training loop: one compiled kernel plays every episode of one world, world after world.

One step of a world, read top to bottom in `run_world`: draw the world's uniforms, act (DCBRL:
retrieve/reuse or solve), env step, learn (and who sends), send over the channel, deliver,
receive; at the episode's end the learner's end-of-episode work (DCBRL: `cbr.cycle`), the record,
and the reset. Each piece is a per-world function of its own module (`envs.grid.step_world`,
`learners.step.*_world`, `comms.channel.send_world`/`deliver_world`), the same code the
step-by-step API (`GridWorlds`, the learner teams, `Channel`) runs. The kernel's inputs are
NamedTuples: `EnvSpec` (grid), `TeamState` and `LearnParams` (learners), `Link` (channel) and
`Records` (here).

Worlds are independent and each draws from its own seed's generators, so a world's records do
not depend on how many worlds share a job, nor on their order (DESIGN.md, "Randomness").
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit
from dcbrl.arrays import Bool, F, I
from dcbrl.comms.channel import ChannelConfig, Link, deliver_world, make_link, send_world
from dcbrl.comms.faults import FaultTable, corrupt_world, fault_table
from dcbrl.envs.grid import (
    EnvSpec,
    GridWorlds,
    WorldState,
    observe_world,
    phase_of,
    reset_world,
    step_out,
    step_world,
)
from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.records import EpisodeRecords
from dcbrl.learners import Learner, make_learner
from dcbrl.learners.base import (
    N_UNIFORMS,
    Algorithm,
    LearnParams,
    StepBuffers,
    TeamState,
    Transition,
    world,
)
from dcbrl.learners.params import LearnerParams
from dcbrl.learners.step import act_world, end_world, learn_world, receive_world
from dcbrl.streams import world_generators

#: Steps of uniforms drawn at once (the streams do not depend on it).
BLOCK = 256


class Records(NamedTuple):
    """One world's per-episode records [E], the fields of `EpisodeRecords`."""

    phase: NDArray[np.int8]
    success: Bool
    team_return: F
    steps: NDArray[np.int32]
    messages: I
    bytes: I
    cb_size: NDArray[np.int32]


@dataclass
class TrainResult:
    records: EpisodeRecords
    learner: Learner


@jit
def run_world(p: LearnParams, learner_rng: np.random.Generator,
              channel_rng: np.random.Generator, env: EnvSpec, team: TeamState, link: Link,
              records: Records, faults: FaultTable, fault_rng: np.random.Generator) -> None:
    """Play all the episodes of one world, updating its team state and filling its records."""
    n_agents = env.starts.shape[0]
    n_episodes = records.success.shape[0]
    s = WorldState(env.starts.copy(), np.zeros(n_agents, np.bool_),
                   np.zeros(env.target_cells.shape[0], np.bool_), np.zeros(1, np.int64),
                   np.zeros(1, np.int64), np.zeros(n_agents), np.zeros(n_agents, np.int64))
    moved = step_out(n_agents)
    buf = StepBuffers(np.zeros(n_agents, np.int64), np.zeros(n_agents, np.bool_),
                      np.zeros(n_agents, np.bool_), np.zeros(n_agents),
                      np.zeros(n_agents, np.bool_),
                      np.zeros((n_agents, link.ring_payload.shape[2])))
    obs, next_obs = np.empty(n_agents, np.int64), np.empty(n_agents, np.int64)
    tr = Transition(obs, buf.actions, moved.rewards, next_obs, moved.absorbing)
    acting = np.zeros(n_agents, np.bool_)
    u_block, u_drop = np.empty((BLOCK, n_agents, N_UNIFORMS)), np.ones((n_agents, n_agents))
    drop_block = np.ones((BLOCK, n_agents, n_agents))
    received = np.zeros((n_agents, n_agents), np.bool_)
    payload = np.zeros((n_agents, link.ring_payload.shape[2]))
    episode, t, messages, cb_size = 0, 0, 0, int(team.cases.cb.present.sum())
    phase = phase_of(env, episode)
    at_target = s.at_target
    observe_world(env, s.pos, phase, obs)
    while True:
        if t % BLOCK == 0:  # the world's uniforms, 4 per agent and step, used or not
            u_block = learner_rng.random((BLOCK, n_agents, N_UNIFORMS))
            if link.drop > 0:
                drop_block = channel_rng.random((BLOCK, n_agents, n_agents))
        u = u_block[t % BLOCK]
        # act
        for n in range(n_agents):
            acting[n] = not at_target[n]
        act_world(p, team, obs, acting, u, buf)
        # env step
        success, failure, truncated = step_world(env, s, buf.actions, phase, moved)
        observe_world(env, s.pos, phase, next_obs)
        # learn, and who sends
        learn_world(p, team, tr, moved.acting, u, buf)
        corrupt_world(faults, episode, p.algorithm == Algorithm.DCBRL, buf.send, buf.message,
                      team.q.shape[2], fault_rng)  # SPEC 6.4: what faulty senders send
        # communicate: send, deliver what is due, receive
        if link.drop > 0:
            u_drop = drop_block[t % BLOCK]
        sent, _ = send_world(link, t + link.delay, buf.send, buf.message, s.pos, u_drop)
        messages += sent
        deliver_world(link, t, received, payload)
        t += 1
        receive_world(p, team, received, payload)
        if not (success or failure or truncated):
            obs[:] = next_obs
            continue
        # the episode's end
        cb_size += end_world(p, team, success, s.returns)
        records.phase[episode] = phase
        records.success[episode] = success
        records.team_return[episode] = s.returns.sum()
        records.steps[episode] = s.steps.sum()
        records.messages[episode] = messages
        records.bytes[episode] = messages * link.message_bytes
        records.cb_size[episode] = cb_size
        messages = 0
        episode += 1
        if episode >= n_episodes:
            return
        s.episode[0] = episode
        reset_world(env, s)
        phase = phase_of(env, episode)
        observe_world(env, s.pos, phase, obs)


def train(
    scenario: Scenario,
    algorithm: str,
    params: LearnerParams,
    seeds: Sequence[int],
    episodes: int | None = None,
    channel: ChannelConfig | None = None,
    progress: Callable[[int], None] | None = None,
    faults: Sequence[tuple[Sequence[int], str, int]] = (),
) -> TrainResult:
    """Train one team per seed; returns the per-episode records [len(seeds), E] and the teams.

    `faults`: (agents, kind, start) of the faulty senders (SPEC 6.4, `dcbrl.comms.faults`)."""
    seeds = list(seeds)
    n_worlds, n_agents = len(seeds), scenario.n_agents
    n_episodes = episodes if episodes is not None else scenario.total_episodes
    cfg = channel or ChannelConfig()
    env = GridWorlds(scenario, 1).spec  # the scenario's lookup tables
    learner = make_learner(algorithm, params, n_agents, scenario.n_observations,
                           scenario.n_actions, world_generators(seeds, "learner"))
    rec = EpisodeRecords.empty(n_worlds, n_episodes)
    learner_rngs = learner.uniforms.generators  # the "learner" streams
    # the channel's streams are drawn only with drop > 0 (the kernel's argument otherwise idle)
    channel_rngs = world_generators(seeds, "channel") if cfg.drop > 0 else learner_rngs
    table = fault_table(n_agents, faults)
    fault_rngs = world_generators(seeds, "faults")
    for b in range(n_worlds):
        link = make_link(cfg, learner.message, n_agents, scenario.width)
        records = Records(**{f.name: getattr(rec, f.name)[b] for f in fields(rec)})
        run_world(learner.kernel_params, learner_rngs[b], channel_rngs[b], env,
                  world(learner.team, b), link, records, table, fault_rngs[b])
        if progress is not None:
            progress(n_episodes)
    return TrainResult(rec, learner)
