"""The rover façade: PettingZoo's API tests, the registry, rendering and seeded determinism."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, render_test
from pettingzoo.test.seed_test import parallel_seed_test
from pettingzoo.utils.conversions import parallel_to_aec

from dcbrl import ROVER_ENV_ID
from dcbrl.envs.rover.pettingzoo_env import (
    UNIT_PX,
    RoverParallelEnv,
    register_rover,
)
from dcbrl.envs.rover.scenario import load_rover_scenario, parse_rover_scenario

EAST = 0


def test_parallel_api() -> None:
    parallel_api_test(RoverParallelEnv("rover-crater"), num_cycles=300)


def test_aec_api_through_parallel_to_aec() -> None:
    api_test(parallel_to_aec(RoverParallelEnv("rover-crater")), num_cycles=300)


def test_render_api(capsys: pytest.CaptureFixture[str]) -> None:
    def env_fn(render_mode: str | None = None) -> Any:
        return parallel_to_aec(RoverParallelEnv("rover-crater", render_mode=render_mode))

    render_test(env_fn)
    assert "episode 0 phase 0" in capsys.readouterr().out  # "human" printed the ansi frame


def test_render_frames_show_the_world() -> None:
    env = RoverParallelEnv("rover-crater", render_mode="ansi")
    env.reset(seed=0)
    frame = env.render()
    assert isinstance(frame, str)
    rows = frame.splitlines()[1:]
    assert len(rows) == 32 and all(len(r) == 32 for r in rows)
    assert frame.count("T") == 4 and "O" in frame and "~" in frame
    # rover 0 at (3, 16): column 3, row int(32 - 16) = 16 (north up, row r holds y in (31-r, 32-r])
    assert rows[16][3] == "0" and rows[15][3] == "1"
    img = RoverParallelEnv("rover-crater", render_mode="rgb_array")
    img.reset(seed=0)
    pixels = img.render()
    assert isinstance(pixels, np.ndarray)
    assert pixels.shape == (32 * UNIT_PX, 32 * UNIT_PX, 3) and pixels.dtype == np.uint8
    assert len(np.unique(pixels.reshape(-1, 3), axis=0)) >= 4  # ground, crater, storm, target...


def test_registry_make() -> None:
    register_rover()
    assert ROVER_ENV_ID in pettingzoo.parallel_registry
    env = pettingzoo.make("parallel", ROVER_ENV_ID, scenario="rover-crater")
    assert isinstance(env, RoverParallelEnv) and env.scenario.name == "rover-crater"
    aec = pettingzoo.make("aec", ROVER_ENV_ID, scenario="rover-crater")
    assert isinstance(aec.unwrapped, RoverParallelEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # registering again is a no-op
        register_rover()


def test_pettingzoo_seed_test() -> None:
    parallel_seed_test(lambda: RoverParallelEnv("rover-crater"), num_cycles=200)


def _trajectory(seed: int, episodes: int) -> list[Any]:
    """Observations, rewards and flags over several episodes with seeded random actions."""
    env = RoverParallelEnv("rover-crater")
    out: list[Any] = []
    obs, _ = env.reset(seed=seed)
    for _ in range(episodes):
        while env.agents:
            actions = {a: env.action_space(a).sample() for a in env.agents}
            obs, rew, term, trunc, _ = env.step(actions)
            out.append((sorted(obs), [obs[a].tolist() for a in sorted(obs)],
                        sorted(rew.items()), sorted(term.items()), sorted(trunc.items())))
        obs, _ = env.reset()
        out.append(env.episode)
    return out


def test_same_seed_same_trajectory_over_episodes() -> None:
    first = _trajectory(3, 5)
    assert first == _trajectory(3, 5)
    assert first != _trajectory(4, 5)  # the seed matters: slip noise and sampled actions
    assert first[-1] == 5  # every reset after an ended episode started the next one


def test_spaces_and_observation_bounds() -> None:
    env = RoverParallelEnv("rover-crater")
    obs, infos = env.reset(seed=1)
    assert env.possible_agents == [f"rover_{i}" for i in range(8)]
    for a in env.agents:
        assert env.observation_space(a).contains(obs[a])
        assert env.action_space(a).n == 8
        assert infos[a] == {"episode": 0, "phase": 0}


def test_rover_at_target_leaves_and_bad_actions_raise() -> None:
    data = load_rover_scenario("rover-crater").model_dump()
    data["dynamics"]["slip"] = 0.0
    data["phases"] = [{"episodes": 5}]  # no storm
    data["rovers"] = [{"start": [24.0, 28.0], "target": 0}, {"start": [3.0, 16.0], "target": 1}]
    env = RoverParallelEnv(parse_rover_scenario(data))
    env.reset(seed=0)
    _, rew, term, _, _ = env.step({"rover_0": EAST, "rover_1": 2})  # to (25, 28)
    assert rew["rover_0"] == -1.0 and not term["rover_0"]  # 2 from the target (27, 28), r 1
    _, rew, term, _, info = env.step({"rover_0": EAST, "rover_1": 2})  # (26, 28): at 1
    assert rew["rover_0"] == 100.0 and term["rover_0"] and info["rover_0"]["at_target"]
    assert env.agents == ["rover_1"]
    with pytest.raises(ValueError, match="rover_1"):
        env.step({"rover_1": 8})
    with pytest.raises(ValueError, match="no action"):
        env.step({})
    with pytest.raises(ValueError, match="render_mode"):
        RoverParallelEnv(render_mode="video")
