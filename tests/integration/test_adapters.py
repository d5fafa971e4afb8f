"""GymnasiumTeamEnv on a tiny team env (always); lbforaging and mpe2 when their extras are there."""

from __future__ import annotations

import importlib
import importlib.util
from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo.test import parallel_api_test

from dcbrl.integration.adapters import GymnasiumTeamEnv
from dcbrl.integration.driver import train_parallel_env
from dcbrl.integration.wrappers import TileCodingWrapper


class Meet(gymnasium.Env[Any, Any]):
    """Two agents on a line of 5 cells (Tuple spaces); both at cell 4 ends the episode (won),
    or the step cap `cap` does (lost); the env says terminated for both, as lbforaging does."""

    def __init__(self, cap: int = 8) -> None:
        self.observation_space = spaces.Tuple(
            [spaces.Box(0.0, 4.0, shape=(1,), dtype=np.float32) for _ in range(2)]
        )
        self.action_space = spaces.Tuple([spaces.Discrete(2), spaces.Discrete(2)])
        self.cap = cap
        self.pos = np.zeros(2)
        self.t = 0

    def _obs(self) -> tuple[Any, ...]:
        return tuple(np.array([p], dtype=np.float32) for p in self.pos)

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        super().reset(seed=seed)
        self.pos, self.t = np.zeros(2), 0
        return self._obs(), {}

    def step(self, action: Any) -> Any:
        self.pos = np.clip(self.pos + np.where(np.asarray(action) == 1, 1, -1), 0, 4)
        self.t += 1
        won = bool((self.pos == 4).all())
        rewards = [10.0 if won else -1.0] * 2
        return self._obs(), rewards, won or self.t >= self.cap, False, {}


def test_team_env_passes_parallel_api_test() -> None:
    parallel_api_test(GymnasiumTeamEnv(Meet()), num_cycles=50)


def test_success_splits_termination_from_truncation() -> None:
    env = GymnasiumTeamEnv(Meet(cap=8), success=lambda e: bool((e.pos == 4).all()))
    env.reset(seed=0)
    for _ in range(4):
        _, rewards, terms, truncs, infos = env.step({"agent_0": 1, "agent_1": 1})
    assert terms == {"agent_0": True, "agent_1": True} and not any(truncs.values())
    assert infos["agent_0"]["success"] and rewards["agent_1"] == 10.0
    assert env.agents == []
    env.reset()
    for _ in range(8):
        _, _, terms, truncs, infos = env.step({"agent_0": 0, "agent_1": 1})
    assert truncs == {"agent_0": True, "agent_1": True} and not any(terms.values())
    assert infos["agent_1"]["success"] is False


def test_without_success_the_env_flags_pass_through() -> None:
    env = GymnasiumTeamEnv(Meet(cap=2))
    env.reset()
    env.step({"agent_0": 0, "agent_1": 0})
    _, _, terms, truncs, infos = env.step({"agent_0": 0, "agent_1": 0})
    assert all(terms.values()) and not any(truncs.values()) and "success" not in infos["agent_0"]


def test_non_tuple_spaces_are_refused() -> None:
    with pytest.raises(ValueError, match="Tuple"):
        GymnasiumTeamEnv(gymnasium.make("CartPole-v1"))


def test_driver_learns_meet_through_adapter_and_wrapper() -> None:
    env = TileCodingWrapper(
        GymnasiumTeamEnv(Meet(), success=lambda e: bool((e.pos == 4).all())), tiles=5,
        low=-0.5, high=4.5,
    )
    _, history = train_parallel_env(env, "dcbrl", {"epsilon": 0.1}, episodes=150, seed=0)
    assert np.mean([h["success"] for h in history[-30:]]) > np.mean(
        [h["success"] for h in history[:10]]
    )


def test_lbforaging_through_the_adapter() -> None:
    pytest.importorskip("lbforaging")
    from dcbrl.integration.adapters import lbforaging_env

    env = lbforaging_env("Foraging-5x5-2p-1f-v3")
    parallel_api_test(env, num_cycles=60)
    wrapped = TileCodingWrapper(env, tiles=7, dims=(0, 1, 3, 4))
    assert wrapped.observation_space("agent_0") == spaces.Discrete(7**4)
    parallel_api_test(wrapped, num_cycles=60)
    _, history = train_parallel_env(wrapped, "ma-ql", None, episodes=5, seed=0)
    assert len(history) == 5 and all(isinstance(h["success"], bool) for h in history)


def test_mpe2_simple_spread_through_the_wrapper() -> None:
    pytest.importorskip("mpe2")
    # simple_spread_v4 from mpe2 1.2 on (which has no v3), v3 on mpe2 1.1: the same
    # observations, and the same episode end without terminate_on_success
    v4 = importlib.util.find_spec("mpe2.simple_spread_v4") is not None
    simple_spread = importlib.import_module(f"mpe2.simple_spread_v{4 if v4 else 3}")

    env = simple_spread.parallel_env(max_cycles=10, continuous_actions=False)
    dims = {a: (4 + 2 * i, 5 + 2 * i) for i, a in enumerate(env.possible_agents)}
    wrapped = TileCodingWrapper(env, tiles=9, dims=dims, low=-1.5, high=1.5)
    parallel_api_test(wrapped, num_cycles=20)
    _, history = train_parallel_env(
        wrapped, "dcbrl", None, episodes=3, seed=0, success_fn=lambda i, r: False
    )
    assert [h["cycles"] for h in history] == [10, 10, 10]
