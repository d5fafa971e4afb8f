"""The batched training loop: B worlds of one scenario, one learner team per world, one channel.

One step for all worlds: act -> env step -> learn -> send -> deliver; then the worlds whose
episode ended are revised/retained (learner), recorded and reset, while the others go on. Each
world stops when it has played its `episodes`; the loop ends when every world has.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

from dcbrl.comms.channel import Channel, ChannelConfig
from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import Scenario
from dcbrl.learners import Learner, make_learner
from dcbrl.learners.params import LearnerParams
from dcbrl.streams import world_generators

#: Bytes of episode records per world and episode (the fields of EpisodeRecords).
RECORD_BYTES = 1 + 1 + 8 + 4 + 8 + 8 + 4


@dataclass
class EpisodeRecords:
    """Per-episode metrics [B, E] (SPEC section 5); `steps` sums over agents the steps each took."""

    phase: NDArray[np.int8]
    success: NDArray[np.bool_]
    team_return: NDArray[np.float64]
    steps: NDArray[np.int32]
    messages: NDArray[np.int64]
    bytes: NDArray[np.int64]
    cb_size: NDArray[np.int32]

    @classmethod
    def empty(cls, n_worlds: int, n_episodes: int) -> EpisodeRecords:
        shape = (n_worlds, n_episodes)
        return cls(*(np.zeros(shape, dtype=f.type) for f in _dtypes()))

    def world(self, b: int) -> dict[str, NDArray[np.generic]]:
        return {f.name: getattr(self, f.name)[b] for f in fields(self)}


@dataclass(frozen=True)
class _Field:
    name: str
    type: type[np.generic]


def _dtypes() -> list[_Field]:
    return [
        _Field("phase", np.int8),
        _Field("success", np.bool_),
        _Field("team_return", np.float64),
        _Field("steps", np.int32),
        _Field("messages", np.int64),
        _Field("bytes", np.int64),
        _Field("cb_size", np.int32),
    ]


@dataclass
class TrainResult:
    records: EpisodeRecords
    learner: Learner
    env: GridWorlds


def train(
    scenario: Scenario,
    algorithm: str,
    params: LearnerParams,
    seeds: Sequence[int],
    episodes: int | None = None,
    channel: ChannelConfig | None = None,
    progress: Callable[[int], None] | None = None,
) -> TrainResult:
    """Train one team per seed, all batched; returns the per-episode records [len(seeds), E]."""
    n_worlds = len(seeds)
    n_episodes = episodes if episodes is not None else scenario.total_episodes
    env = GridWorlds(scenario, n_worlds)
    learner = make_learner(
        algorithm,
        params,
        scenario.n_agents,
        scenario.n_observations,
        scenario.n_actions,
        world_generators(seeds, "learner"),
    )
    link = Channel(
        learner.message,
        scenario.n_agents,
        channel or ChannelConfig(),
        world_generators(seeds, "channel"),
        scenario.width,
    )
    rec = EpisodeRecords.empty(n_worlds, n_episodes)
    live = np.ones(n_worlds, dtype=bool)
    obs = env.reset()
    while live.any():
        acting = ~env.at_target & live[:, None]
        actions = learner.act(obs, acting)
        res = env.step(actions, live)
        out = learner.learn(obs, actions, res.rewards, res.next_obs, res.absorbing, res.acting)
        link.send(out.mask & res.acting, out.payload, env.pos)
        learner.receive(link.deliver())
        ended = res.ended
        if not ended.any():
            obs = res.next_obs
            continue
        w = np.flatnonzero(ended)
        learner.end_episodes(w, res.success[w], env.returns[w])
        e = env.episode[w]
        rec.phase[w, e] = env.phase[w]
        rec.success[w, e] = res.success[w]
        rec.team_return[w, e] = env.returns[w].sum(axis=1)
        rec.steps[w, e] = env.steps[w].sum(axis=1)
        rec.messages[w, e] = link.messages[w]
        rec.bytes[w, e] = link.bytes[w]
        rec.cb_size[w, e] = learner.case_base_size()[w]
        link.reset_counts(ended)
        live[w[e + 1 >= n_episodes]] = False
        obs = env.reset_worlds(ended & live)
        if progress is not None:
            progress(len(w))
    return TrainResult(rec, learner, env)
