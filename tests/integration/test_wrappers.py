"""TileCodingWrapper: Box observations to Discrete tile rows, on the rover world and a tiny env."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test

from dcbrl.envs.rover import RoverParallelEnv, TileCoder, position_coder
from dcbrl.integration.driver import space_map, train_parallel_env
from dcbrl.integration.wrappers import TileCodingWrapper


class Drift(ParallelEnv):  # type: ignore[misc]
    """Two agents on an unbounded line: obs = [position, velocity]; action 0/1 moves -/+ 0.3.

    Episodes last `horizon` steps, then both agents are truncated."""

    metadata: dict[str, Any] = {"name": "drift_v0", "render_modes": []}

    def __init__(self, horizon: int = 6) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []
        self.horizon = horizon
        box = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)
        self._obs = {a: box for a in self.possible_agents}
        self._act = {a: spaces.Discrete(2) for a in self.possible_agents}
        self.pos = np.zeros(2)
        self.t = 0

    def observation_space(self, agent: str) -> spaces.Box:
        return self._obs[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._act[agent]

    def _observe(self) -> dict[str, Any]:
        return {
            a: np.array([self.pos[i], 0.3], dtype=np.float32)
            for i, a in enumerate(self.possible_agents)
            if a in self.agents
        }

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        self.agents = self.possible_agents[:]
        self.pos = np.zeros(2)
        self.t = 0
        return self._observe(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, Any]) -> Any:
        for i, a in enumerate(self.possible_agents):
            if a in actions:
                self.pos[i] += 0.3 if int(actions[a]) == 1 else -0.3
        self.t += 1
        obs = self._observe()
        live = self.agents
        rewards = {a: float(self.pos[i]) for i, a in enumerate(self.possible_agents) if a in live}
        done = self.t >= self.horizon
        terms = dict.fromkeys(live, False)
        truncs = dict.fromkeys(live, done)
        if done:
            self.agents = []
        return obs, rewards, terms, truncs, {a: {} for a in live}


def test_rover_wrapped_passes_parallel_api_test() -> None:
    env = TileCodingWrapper(RoverParallelEnv("rover-crater"), tiles=(32, 32), dims=(0, 1))
    parallel_api_test(env, num_cycles=300)
    assert env.observation_space("rover_0") == spaces.Discrete(1024)
    assert env.action_space("rover_0") is env.env.action_space("rover_0")


def test_single_tiling_row_equals_position_coder() -> None:
    raw = RoverParallelEnv("rover-crater")
    env = TileCodingWrapper(RoverParallelEnv("rover-crater"), tiles=(32, 32), dims=(0, 1))
    coder = position_coder(raw.scenario)
    obs_raw, _ = raw.reset(seed=3)
    obs, _ = env.reset(seed=3)
    for _ in range(20):
        for agent in obs_raw:
            assert int(obs[agent]) == int(coder.row(obs_raw[agent]))
        if not raw.agents:
            break
        actions = {a: (i + 2) % 8 for i, a in enumerate(raw.agents)}
        obs_raw, *_ = raw.step(actions)
        obs, *_ = env.step(actions)


def test_unbounded_components_need_bounds() -> None:
    with pytest.raises(ValueError, match="unbounded"):
        TileCodingWrapper(Drift())
    env = TileCodingWrapper(Drift(), low=-3.0, high=3.0, tiles=6, dims=(0,))
    assert env.observation_space("a") == spaces.Discrete(6)
    parallel_api_test(env, num_cycles=20)


def test_bad_arguments_are_named() -> None:
    with pytest.raises(ValueError, match="dims"):
        TileCodingWrapper(Drift(), low=-1, high=1, dims=(0, 5))
    with pytest.raises(ValueError, match="tiles"):
        TileCodingWrapper(Drift(), low=-1, high=1, tiles=(4, 4, 4))
    with pytest.raises(ValueError, match="n_tilings"):
        TileCodingWrapper(Drift(), low=-1, high=1, n_tilings=0)
    with pytest.raises(ValueError, match="combine"):
        TileCodingWrapper(Drift(), low=-1, high=1, combine="hash")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match="agent 'b'"):
        TileCodingWrapper(Drift(), low=-1, high=1, dims={"a": (0,)})


def test_per_agent_dims() -> None:
    env = TileCodingWrapper(Drift(), low=[-3, 0], high=[3, 1], tiles=6, dims={"a": (0,), "b": (1,)})
    obs, _ = env.reset()
    obs, *_ = env.step({"a": 1, "b": 1})
    # a codes its position 0.3 (tile 3 of 6 over [-3, 3]); b its constant velocity 0.3 (tile 1)
    assert int(obs["a"]) == 3
    assert int(obs["b"]) == 1


def test_joint_code_is_the_overlay_cell_numbered_exactly() -> None:
    """Several tilings, combine="joint": two observations share a row exactly when every tiling
    puts them in the same tile (no hashing collisions), and the rows fit the Discrete space."""
    env = TileCodingWrapper(Drift(), low=[-3, -2], high=[3, 2], tiles=(5, 4), n_tilings=4)
    coder = env.coders["a"]
    rng = np.random.default_rng(0)
    x = rng.uniform([-3.5, -2.5], [3.5, 2.5], size=(4000, 2))
    rows = np.array([env.code("a", v) for v in x])
    assert rows.min() >= 0 and rows.max() < env.observation_space("a").n
    tuples = [tuple(t) for t in coder.indices(x)]
    by_tuple: dict[tuple[int, ...], int] = {}
    by_row: dict[int, tuple[int, ...]] = {}
    for t, r in zip(tuples, rows, strict=True):
        assert by_tuple.setdefault(t, int(r)) == r
        assert by_row.setdefault(int(r), t) == t
    # finer than one tiling: more distinct rows than tiling 0 alone has tiles hit
    assert len(by_row) > len({t[0] for t in tuples})


def test_first_tiling_combine() -> None:
    env = TileCodingWrapper(
        Drift(), low=[-3, -2], high=[3, 2], tiles=(5, 4), n_tilings=4, combine="first"
    )
    coder = TileCoder([-3, -2], [3, 2], tiles=(5, 4), n_tilings=4)
    assert env.observation_space("a").n == coder.tiles_per_tiling == 6 * 5
    for v in ([0.1, 0.2], [-2.9, 1.9], [5.0, -5.0]):
        assert env.code("a", v) == int(coder.indices(v)[0])


def test_driver_runs_on_the_wrapper_and_learns_drift() -> None:
    """The driver accepts the wrapped env (Discrete spaces) and Q-learning on it prefers +."""
    env = TileCodingWrapper(Drift(), low=-3.0, high=3.0, tiles=12, dims=(0,))
    m = space_map(env)
    assert (m.n_obs, m.n_actions) == (12, 2)
    learner, history = train_parallel_env(
        env, "ma-ql", {"epsilon": 0.2}, episodes=200, seed=0, success_fn=lambda i, r: False
    )
    first = np.mean([h["return"] for h in history[:20]])
    last = np.mean([h["return"] for h in history[-20:]])
    assert last > first
    assert all(not h["success"] for h in history)


def test_dcbrl_without_successes_retains_nothing() -> None:
    """success_fn always False (an env with no success, e.g. simple_spread): RETAIN stores no
    case, so DCBRL's case base stays empty and nothing is sent."""
    env = TileCodingWrapper(Drift(), low=-3.0, high=3.0, tiles=12, dims=(0,))
    learner, history = train_parallel_env(
        env, "dcbrl", None, episodes=30, seed=0, success_fn=lambda i, r: False
    )
    assert not learner.state()["cb_present"].any()
    assert sum(h["messages"] for h in history) == 0
    _, with_success = train_parallel_env(
        env, "dcbrl", None, episodes=30, seed=0, success_fn=lambda i, r: True
    )
    assert sum(h["messages"] for h in with_success) > 0
