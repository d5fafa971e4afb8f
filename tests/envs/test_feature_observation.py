"""``observation = "features"`` wired through: the scenario option, the grid's o^p (the exact
feature index), training on it, and the PettingZoo façade's MultiDiscrete space and action mask."""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from pettingzoo.test import api_test, parallel_api_test
from pettingzoo.utils.conversions import parallel_to_aec

from dcbrl.envs import features
from dcbrl.envs.features import DEFAULT_MAX_DISTANCE, FeatureLayout
from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.pettingzoo_env import GridWorldParallelEnv
from dcbrl.envs.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import ALGORITHMS, make_params


def with_options(name: str, **options: Any) -> Scenario:
    """Preset `name` with its options updated."""
    data = load_scenario(name).model_dump(mode="json")
    data["options"] = {**data["options"], **options}
    return parse_scenario(data)


def test_n_observations_is_the_layout_size_whatever_the_grid() -> None:
    paper = with_options("paper", observation="features")
    crater = with_options("mars-crater", observation="features")
    assert paper.n_observations == crater.n_observations == 2**8 * 9 * (DEFAULT_MAX_DISTANCE + 1)
    short = with_options("paper", observation="features", feature_max_distance=3)
    assert short.n_observations == 2**8 * 9 * 4
    assert short.feature_layout == FeatureLayout(5, 5, 3)
    assert load_scenario("paper").feature_layout is None


def test_default_clip_stays_out_of_the_identity() -> None:
    paper = load_scenario("paper")
    assert "feature_max_distance" not in paper.model_dump()["options"]
    feat = with_options("paper", observation="features")
    assert "feature_max_distance" not in feat.model_dump()["options"]
    clipped = with_options("paper", observation="features", feature_max_distance=4)
    assert clipped.model_dump()["options"]["feature_max_distance"] == 4
    assert parse_scenario(clipped.model_dump(mode="json")) == clipped


@pytest.mark.parametrize("bad", [-1, 1000, 2.5, True, "8"])
def test_bad_clip_is_refused_naming_the_field(bad: object) -> None:
    with pytest.raises(ScenarioError, match="feature_max_distance"):
        with_options("paper", observation="features", feature_max_distance=bad)


def test_clip_without_features_is_refused() -> None:
    with pytest.raises(ScenarioError, match='only with observation = "features"'):
        with_options("paper", feature_max_distance=3)


def test_unknown_observation_is_refused() -> None:
    with pytest.raises(ScenarioError, match="observation"):
        with_options("paper", observation="vectors")


@given(st.data())
@settings(max_examples=40, deadline=None)
def test_grid_obs_is_the_exact_index_of_the_encoder(data: st.DataObject) -> None:
    """o^p of the core (compiled `agent_code`) == FeatureLayout.index(encoder), any positions,
    phases and clip."""
    clip = data.draw(st.integers(0, 12))
    sc = with_options("mars-crater", observation="features", feature_max_distance=clip)
    layout = sc.feature_layout
    assert layout is not None
    worlds = GridWorlds(sc, 2)
    worlds.reset()
    cells = st.integers(0, sc.n_cells - 1)
    worlds.pos[:] = np.array(data.draw(st.lists(cells, min_size=16, max_size=16))).reshape(2, 8)
    worlds.episode[:] = data.draw(st.lists(st.integers(0, sc.total_episodes - 1), min_size=2,
                                           max_size=2))
    got = worlds.observe()
    want = layout.index(features.observe(worlds, layout))
    np.testing.assert_array_equal(got, want)
    assert ((got >= 0) & (got < sc.n_observations)).all()


def test_cell_observations_unchanged() -> None:
    sc = load_scenario("paper")
    worlds = GridWorlds(sc, 1)
    np.testing.assert_array_equal(worlds.reset(), [[sc.index(a.start) for a in sc.agents]])


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_every_learner_trains_on_features(algorithm: str) -> None:
    """`train` runs each learner on feature codes; its tables have one row per code."""
    sc = with_options("paper", observation="features")
    res = train(sc, algorithm, make_params(algorithm, {}), seeds=[0, 1], episodes=60)
    assert res.records.success.shape == (2, 60)
    q = res.learner.state()["q"]
    assert q.shape[2] == sc.n_observations
    touched = np.flatnonzero(np.abs(q[0]).sum(axis=(0, 2)))
    assert touched.size > 0  # some feature rows learned
    again = train(sc, algorithm, make_params(algorithm, {}), seeds=[0, 1], episodes=60)
    np.testing.assert_array_equal(res.records.team_return, again.records.team_return)


# ---- the PettingZoo façade ----------------------------------------------------------------------
@pytest.mark.parametrize("observation", ["cell", "features"])
@pytest.mark.parametrize("mask", [False, True])
def test_api_tests_pass(observation: str, mask: bool) -> None:
    sc = with_options("paper", observation=observation)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        parallel_api_test(GridWorldParallelEnv(sc, action_mask=mask), num_cycles=200)
        api_test(parallel_to_aec(GridWorldParallelEnv(sc, action_mask=mask)), num_cycles=200)


def test_feature_space_and_vectors() -> None:
    sc = with_options("mars-crater", observation="features")
    env = GridWorldParallelEnv(sc)
    space = env.observation_space("agent_0")
    assert space == FeatureLayout(32, 32).space()
    obs, _ = env.reset()
    layout = sc.feature_layout
    assert layout is not None
    codes = env.core.observe()[0]
    for i, agent in enumerate(env.possible_agents):
        assert obs[agent].dtype == np.int64 and obs[agent].shape == (features.N_FEATURES,)
        assert space.contains(obs[agent])
        assert int(layout.index(obs[agent])) == codes[i]


def test_action_mask_marks_moves_into_obstacles() -> None:
    """A scenario with a wall below agent 0: down (1) masked, the others allowed; the obs space
    is a Dict as in PettingZoo's classic envs."""
    sc = parse_scenario({
        "width": 4, "height": 3, "max_steps": 20,
        "agents": [{"start": [0, 0], "target": [0, 3]}],
        "phases": [{"episodes": 5, "obstacles": [[1, 0], [1, 1]]}],
        "options": {"observation": "features", "stay_action": True},
    })
    env = GridWorldParallelEnv(sc, action_mask=True)
    obs, _ = env.reset()
    o = obs["agent_0"]
    assert set(o) == {"observation", "action_mask"}
    np.testing.assert_array_equal(o["action_mask"], [1, 0, 1, 1, 1])  # up off-grid: a no-op
    assert env.observation_space("agent_0").contains(o)
    obs, *_ = env.step({"agent_0": 3})  # right, to [0, 1]: down still a wall
    np.testing.assert_array_equal(obs["agent_0"]["action_mask"], [1, 0, 1, 1, 1])
    obs, *_ = env.step({"agent_0": 3})  # [0, 2]: open below
    np.testing.assert_array_equal(obs["agent_0"]["action_mask"], [1, 1, 1, 1, 1])


@given(st.integers(0, 10_000))
@settings(max_examples=25, deadline=None)
def test_action_mask_agrees_with_the_dynamics(seed: int) -> None:
    """Random play on mars-crater: a move is masked exactly when taking it hits an obstacle."""
    env = GridWorldParallelEnv("mars-crater", action_mask=True)
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    for _ in range(30):
        if not env.agents:
            break
        acts = {a: int(rng.integers(4)) for a in env.agents}
        masks = {a: obs[a]["action_mask"] for a in env.agents}
        obs, _, _, _, infos = env.step(acts)
        for a, act in acts.items():
            assert infos[a]["hit_obstacle"] == (masks[a][act] == 0)
