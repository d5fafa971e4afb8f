"""The PettingZoo façade: PettingZoo's own API tests, the registry, and the façade's semantics."""

from __future__ import annotations

import subprocess
import sys
import warnings
from typing import Any

import numpy as np
import pettingzoo
import pytest
from pettingzoo.test import api_test, parallel_api_test, render_test
from pettingzoo.utils.conversions import parallel_to_aec

import dcbrl.envs
from dcbrl.envs import ENV_ID, GridWorldParallelEnv, GridWorlds, load_scenario
from dcbrl.envs.pettingzoo_env import CELL_PX

UP, DOWN, LEFT, RIGHT = range(4)
A0, A1 = "agent_0", "agent_1"


def test_parallel_api() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        parallel_api_test(GridWorldParallelEnv("paper"), num_cycles=300)
    assert not [str(w.message) for w in caught if "NumPy array" in str(w.message)]


def test_aec_api_through_parallel_to_aec() -> None:
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        api_test(parallel_to_aec(GridWorldParallelEnv("paper")), num_cycles=300)
    assert not [str(w.message) for w in caught if "NumPy array" in str(w.message)]


def test_render_api(capsys: pytest.CaptureFixture[str]) -> None:
    def env_fn(render_mode: str | None = None) -> Any:
        return parallel_to_aec(GridWorldParallelEnv("paper", render_mode=render_mode))

    render_test(env_fn)  # PettingZoo's own test, "human" included, unmodified
    assert GridWorldParallelEnv("paper").scenario.ascii(0) in capsys.readouterr().out


def test_human_render_prints_the_grid(capsys: pytest.CaptureFixture[str]) -> None:
    env = GridWorldParallelEnv("paper", render_mode="human")
    env.reset()
    env.step({A0: DOWN, A1: LEFT})
    assert env.render() is None
    assert capsys.readouterr().out == env.scenario.ascii(0, [5, 3]) + "\n\n"


def test_import_dcbrl_alone_registers_without_numba() -> None:
    code = (
        "import sys, dcbrl\n"
        "assert 'numba' not in sys.modules and 'pettingzoo' not in sys.modules\n"
        "import pettingzoo\n"
        "env = pettingzoo.make('parallel', 'dcbrl/GridWorld-v0', scenario='paper')\n"
        "print(type(env).__name__, env.scenario.name)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.split() == ["GridWorldParallelEnv", "paper"]


def test_registry_make() -> None:
    assert ENV_ID in pettingzoo.parallel_registry  # registered on PettingZoo's import
    env = pettingzoo.make("parallel", ENV_ID, scenario="paper")
    assert isinstance(env, GridWorldParallelEnv) and env.scenario.name == "paper"
    aec = pettingzoo.make("aec", ENV_ID, scenario="paper")
    assert isinstance(aec, pettingzoo.AECEnv) and isinstance(aec.unwrapped, GridWorldParallelEnv)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # registering again is a no-op, not an "Overriding" warning
        dcbrl.envs.register_envs()


def test_spaces_and_agents() -> None:
    env = GridWorldParallelEnv()
    assert env.possible_agents == [A0, A1]
    for a in env.possible_agents:
        assert env.observation_space(a).n == 25 and env.action_space(a).n == 4
        assert env.action_space(a) is env.action_space(a)
        assert env.observation_space(a) is env.observation_space(a)
    obs, infos = env.reset()
    assert obs == {A0: 0, A1: 4}
    assert all(isinstance(o, np.ndarray) and o.shape == () and o.dtype == np.int64
               for o in obs.values())
    assert infos == {A0: {"episode": 0, "phase": 0}, A1: {"episode": 0, "phase": 0}}
    assert env.agents == [A0, A1]


def test_scenario_argument_forms(tmp_path: Any) -> None:
    sc = load_scenario("paper")  # a Scenario object, a preset name and a TOML path all work
    assert GridWorldParallelEnv(sc).scenario is sc
    path = tmp_path / "s.toml"
    path.write_text(
        "width = 3\nheight = 2\n[[agents]]\nstart = [0, 0]\ntarget = [1, 2]\n"
        "[[phases]]\nepisodes = 1\n[options]\nstay_action = true\n"
    )
    env = GridWorldParallelEnv(path)
    assert env.possible_agents == [A0] and env.action_space(A0).n == 5
    assert env.observation_space(A0).n == 6
    with pytest.raises(ValueError, match="render_mode"):
        GridWorldParallelEnv(render_mode="window")


def test_an_agent_at_the_target_leaves_the_agents_list() -> None:
    env = GridWorldParallelEnv()
    env.reset()
    for _ in range(4):
        env.step({A0: DOWN, A1: DOWN})  # agent 0 to (4,0), agent 1 to (4,4)
    env.step({A0: RIGHT, A1: LEFT})
    obs, rew, term, trunc, infos = env.step({A0: RIGHT, A1: UP})  # agent 0 reaches (4,2)
    assert obs == {A0: 22, A1: 18} and rew == {A0: 100.0, A1: -1.0}
    assert term == {A0: True, A1: False} and trunc == {A0: False, A1: False}
    assert infos[A0]["at_target"] and not infos[A1]["at_target"] and infos[A0]["return"] == 95.0
    assert env.agents == [A1]
    obs, rew, term, trunc, infos = env.step({A1: DOWN, A0: LEFT})  # A0's action is ignored
    assert set(obs) == {A1} and rew == {A1: -1.0} and env.positions == [22, 23]
    obs, rew, term, trunc, infos = env.step({A1: LEFT})
    assert rew == {A1: 100.0} and term == {A1: True} and infos[A1]["success"]
    assert env.agents == []
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})


def test_failure_terminates_every_live_agent() -> None:
    env = GridWorldParallelEnv()
    env.reset()
    env.step({A0: DOWN, A1: DOWN})
    env.step({A0: RIGHT, A1: DOWN})
    obs, rew, term, trunc, infos = env.step({A0: DOWN, A1: DOWN})  # agent 0 into (2,1)
    assert rew == {A0: -100.0, A1: -1.0} and term == {A0: True, A1: True}
    assert trunc == {A0: False, A1: False} and env.agents == []
    assert infos[A0]["hit_obstacle"] and not infos[A1]["hit_obstacle"]
    assert infos[A1]["failure"] and not infos[A1]["success"]


def test_truncation_at_the_step_cap_truncates_every_live_agent() -> None:
    env = GridWorldParallelEnv()
    env.reset()
    for t in range(1, 100):
        _, _, term, trunc, _ = env.step({A0: UP, A1: UP})
        assert not any(term.values()) and not any(trunc.values()), t
    _, rew, term, trunc, infos = env.step({A0: UP, A1: UP})
    assert trunc == {A0: True, A1: True} and term == {A0: False, A1: False}
    assert infos[A0]["truncated"] and infos[A0]["step"] == 100 and env.agents == []
    assert rew == {A0: -1.0, A1: -1.0}


def test_bad_actions_are_refused() -> None:
    env = GridWorldParallelEnv()
    env.reset()
    with pytest.raises(ValueError, match="agent_1"):
        env.step({A0: DOWN})
    for bad in (4, -1, 1.0, True, "up"):
        with pytest.raises(ValueError, match="0..3"):
            env.step({A0: bad, A1: DOWN})
    env.step({A0: np.int32(DOWN), A1: np.int64(DOWN)})  # numpy integers are fine
    assert env.positions == [5, 9]


def end_episode(env: GridWorldParallelEnv) -> None:
    """Fail the current episode: agent 0 walks down to row 2, then right, into an obstacle."""
    while env.agents:
        env.step({a: (DOWN if env.positions[0] < 10 else RIGHT) for a in env.agents})
    assert env.core.returns[0, 0] <= -100  # it did end by the hit, not by the step cap


def test_episode_counter_and_phases() -> None:
    env = GridWorldParallelEnv("paper")
    _, infos = env.reset()
    assert infos[A0] == {"episode": 0, "phase": 0}
    env.step({A0: DOWN, A1: DOWN})
    _, infos = env.reset()  # mid-episode: the same episode again
    assert infos[A0]["episode"] == 0 and env.positions == [0, 4]
    end_episode(env)
    _, infos = env.reset()  # after an ended episode: the next one
    assert infos[A0]["episode"] == 1
    _, infos = env.reset(options={"episode": 999})
    assert infos[A0] == {"episode": 999, "phase": 0}
    end_episode(env)
    _, infos = env.reset()
    assert infos[A0] == {"episode": 1000, "phase": 1}
    _, infos = env.reset(options={"phase": 2})
    assert infos[A0] == {"episode": 2000, "phase": 2}
    # phase 3 closes (2,0): agent 0 walking down column 0 now hits an obstacle
    env.step({A0: DOWN, A1: DOWN})
    _, rew, term, _, infos = env.step({A0: DOWN, A1: DOWN})
    assert rew[A0] == -100.0 and term[A0] and infos[A0]["phase"] == 2
    _, infos = env.reset(seed=3)  # seeding does not rewind the schedule
    assert infos[A0]["episode"] == 2001
    for bad in ({"episode": -1}, {"episode": 1.5}, {"phase": 3}, {"phase": True}):
        with pytest.raises(ValueError, match="options"):
            env.reset(options=bad)
    env.reset(options={"unrelated": 1})  # other keys are ignored


def test_facade_follows_the_core() -> None:
    """The façade's observations and rewards are exactly the B = 1 core's for the same actions."""
    sc = load_scenario("paper")
    env, core = GridWorldParallelEnv(sc), GridWorlds(sc, 1)
    rng = np.random.default_rng(7)
    env.reset()
    core.reset()
    for _ in range(400):
        if not env.agents:
            env.reset()
            core.reset_worlds(np.ones(1, dtype=bool))
        acts = rng.integers(4, size=2)
        live = list(env.agents)
        index = {a: int(a.removeprefix("agent_")) for a in live}
        obs, rew, term, trunc, _ = env.step({a: int(acts[i]) for a, i in index.items()})
        res = core.step(acts[None, :])
        for a, i in index.items():
            assert obs[a] == res.next_obs[0, i] and rew[a] == res.rewards[0, i]
            assert term[a] == res.absorbing[0, i]
        assert env.episode == int(core.episode[0])


def rollout(seed: int, n_steps: int) -> tuple[list[Any], int]:
    """Actions sampled from the seeded action spaces: everything the env returns, in order, and
    the number of episodes played."""
    env = GridWorldParallelEnv("paper")
    out: list[Any] = [env.reset(seed=seed)]
    for _ in range(n_steps):
        if not env.agents:
            out.append(env.reset())
        actions = {a: env.action_space(a).sample() for a in env.agents}
        out.append((actions, env.step(actions)))
    return out, env.episode + 1


def test_same_seed_same_trajectory_over_several_episodes() -> None:
    (a, episodes), (b, _), (other, _) = rollout(11, 1500), rollout(11, 1500), rollout(12, 1500)
    assert episodes >= 5  # several episodes were played
    assert a == b
    assert a != other  # the seed does drive the sampled actions


def test_render_ansi_is_the_scenario_text_grid() -> None:
    env = GridWorldParallelEnv("paper", render_mode="ansi")
    env.reset()
    assert env.render() == env.scenario.ascii(0)
    env.step({A0: DOWN, A1: LEFT})
    text = env.render()
    assert isinstance(text, str) and text == env.scenario.ascii(0, [5, 3])
    assert text.splitlines()[1].split()[0] == "0" and text.splitlines()[0].split()[3] == "1"


def test_render_rgb_array_image() -> None:
    env = GridWorldParallelEnv("paper", render_mode="rgb_array")
    env.reset(options={"phase": 2})
    img = env.render()
    assert isinstance(img, np.ndarray) and img.dtype == np.uint8
    assert img.shape == (5 * CELL_PX, 5 * CELL_PX, 3)

    def centre(r: int, c: int) -> list[int]:
        assert isinstance(img, np.ndarray)
        return [int(v) for v in img[r * CELL_PX + CELL_PX // 2, c * CELL_PX + CELL_PX // 2]]

    obstacle, free, target = centre(2, 0), centre(0, 2), centre(4, 2)
    assert centre(2, 1) == centre(2, 2) == obstacle  # phase 3 obstacles (2,0), (2,1), (2,2)
    assert len({tuple(obstacle), tuple(free), tuple(target), tuple(centre(0, 0))}) == 4
    assert centre(0, 0) != centre(0, 4)  # each agent its own colour
    assert centre(2, 3) == free
    env.close()
    plain = GridWorldParallelEnv("paper")
    plain.reset()
    with pytest.warns(UserWarning, match="render_mode=None"):
        assert plain.render() is None


def test_import_dcbrl_registers_the_rover_world_too() -> None:
    code = ("import dcbrl, pettingzoo; "
            "env = pettingzoo.make('parallel', 'dcbrl/Rover-v0', scenario='rover-crater'); "
            "obs, _ = env.reset(seed=0); print(len(obs))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "8"
