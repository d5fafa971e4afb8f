"""The PettingZoo driver on vector observations (SPEC 6.5): MultiDiscrete features give the
compiled loop's episodes on the grid's façade, and DCBRL learns a Box (continuous) world by
similarity retrieval, where the baselines are refused without tile coding."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv

from dcbrl.envs import GridWorldParallelEnv, load_scenario
from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.loop import train
from dcbrl.integration.driver import (
    acting_copy,
    evaluate_parallel_env,
    space_map,
    train_parallel_env,
)
from dcbrl.learners import make_params
from dcbrl.streams import world_generators

EPISODES = 80


def features(name: str = "paper") -> Scenario:
    base = load_scenario(name)
    return base.model_copy(update={"options": base.options.model_copy(
        update={"observation": "features"})})


@pytest.mark.parametrize(("algorithm", "values"), [
    ("dcbrl", {}), ("dcbrl", {"theta": 0.3}), ("ma-ql", {}),
])
def test_features_through_the_driver_give_the_records_of_train(
    algorithm: str, values: dict[str, Any]
) -> None:
    """The façade's MultiDiscrete feature vectors: the row is the exact index (the core's o^p)
    and the vector DCBRL's key, so the driver's episodes are `train`'s, bit for bit."""
    sc = features()
    env = GridWorldParallelEnv(sc)
    m = space_map(env, algorithm)
    assert m.keys is not None and m.keys.discrete and m.n_obs == sc.n_observations
    params = make_params(algorithm, values)
    expected = train(sc, algorithm, params, [4], EPISODES)
    learner, history = train_parallel_env(env, algorithm, params, episodes=EPISODES, seed=4)
    rec = expected.records
    assert learner.params.share_scope == "all"  # SPEC 6.5's default on vectors
    assert [e["success"] for e in history] == rec.success[0].tolist()
    assert [e["return"] for e in history] == rec.team_return[0].tolist()
    assert [e["messages"] for e in history] == rec.messages[0].tolist()
    assert [e["bytes"] for e in history] == rec.bytes[0].tolist()
    assert rec.success[0].any()
    for name, arr in expected.learner.state().items():
        np.testing.assert_array_equal(learner.state()[name], arr, err_msg=name)


class Line(ParallelEnv):  # type: ignore[misc]
    """Two agents on a segment [0, 1], observed as a continuous Box position (plus a constant
    feature); actions Discrete(2): step 0.1 right (0) or left (1); +10 on reaching x >= 0.35, -1 per
    move; truncated after 30 steps. The start is 0.05."""

    metadata = {"name": "line_v0"}

    def __init__(self) -> None:
        self.possible_agents = ["a", "b"]
        self.agents: list[str] = []

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return spaces.Box(np.array([0.0, 0.0], np.float32), np.array([1.0, 1.0], np.float32))

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return spaces.Discrete(2)

    def _obs(self) -> dict[str, np.ndarray]:
        return {a: np.array([self.x[a], 0.5], np.float32) for a in self.agents}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, np.ndarray], dict[str, dict[str, Any]]]:
        self.agents = list(self.possible_agents)
        self.x = dict.fromkeys(self.agents, 0.05)
        self.t = 0
        return self._obs(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[Any, ...]:
        self.t += 1
        rewards, terms, truncs, infos = {}, {}, {}, {}
        for a in self.agents:
            self.x[a] = float(np.clip(self.x[a] + (0.1 if actions[a] == 0 else -0.1), 0, 1))
            done = self.x[a] >= 0.35 - 1e-6
            rewards[a], terms[a] = (10.0 if done else -1.0), done
            truncs[a] = not done and self.t >= 30
            infos[a] = {}
        obs = self._obs()
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos


def test_dcbrl_learns_a_continuous_world_by_similarity() -> None:
    """Box observations: DCBRL's cases carry the vector; after training the greedy policy
    (cases within theta, else the one-row solver) walks right, and evaluation changes nothing."""
    env = Line()
    m = space_map(env, "dcbrl")
    assert m.keys is not None and not m.keys.discrete and m.n_obs == 1
    params = make_params("dcbrl", {"theta": 0.04, "epsilon": 0.3})
    learner, history = train_parallel_env(env, "dcbrl", params, episodes=300, seed=1)
    assert learner.kernel_params.similar
    assert learner.message.size_bytes == 4 * 2 + 9  # the vector on the link
    assert sum(e["messages"] for e in history) > 0
    cases = learner.case_base_size()[0]
    assert cases > 0
    before = {k: v.copy() for k, v in learner.state().items()}
    late = [e["success"] for e in history[-50:]]
    greedy = evaluate_parallel_env(env, learner, 5, seed=2)
    assert all(e["success"] for e in greedy), greedy
    assert np.mean(late) > 0.5
    for name, arr in learner.state().items():
        np.testing.assert_array_equal(arr, before[name], err_msg=name)
    keys = np.array([[[0.05, 0.5], [0.15, 0.5]]], np.float32)
    player = acting_copy(learner, True, world_generators([0], "evaluation"))
    assert player.act(np.zeros((1, 2), np.int64), np.ones((1, 2), bool), None,
                      keys).tolist() == [[0, 0]]


def test_box_observations_need_dcbrl_or_tile_coding() -> None:
    with pytest.raises(ValueError, match="need DCBRL.*TileCodingWrapper"):
        train_parallel_env(Line(), "ma-ql", episodes=1)
