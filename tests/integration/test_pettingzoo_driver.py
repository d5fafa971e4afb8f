"""The PettingZoo driver trains all four learners on a foreign ParallelEnv defined here."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from gymnasium import spaces
from pettingzoo import ParallelEnv
from pettingzoo.test import parallel_api_test

from dcbrl.comms.config import ChannelConfig
from dcbrl.integration.driver import (
    acting_copy,
    play_episode,
    space_map,
    train_parallel_env,
)
from dcbrl.streams import UniformStream

GOAL_REWARD = 10.0


class Corridors(ParallelEnv):  # type: ignore[misc]
    """Two agents, each in its own 1-D corridor, walking from cell 0 to the far end.

    "rover_a" has 6 cells (observations 10..15), "drone_b" 8 cells (observations -3..4); actions are
    Discrete(3, start=-1), the move itself (-1 left, 0 stay, +1 right). -1 per move, +10 on reaching
    the end (terminated, the agent leaves). Everyone still walking is truncated after `cap` steps.
    """

    metadata = {"name": "corridors_v0"}
    LENGTHS = {"rover_a": 6, "drone_b": 8}
    OBS_START = {"rover_a": 10, "drone_b": -3}

    def __init__(self, cap: int = 25, lengths: dict[str, int] | None = None) -> None:
        self.possible_agents = ["rover_a", "drone_b"]
        self.agents: list[str] = []
        self.cap = cap
        self.LENGTHS = lengths or self.LENGTHS
        self._obs = {a: spaces.Discrete(self.LENGTHS[a], start=self.OBS_START[a])
                     for a in self.possible_agents}
        self._act = {a: spaces.Discrete(3, start=-1) for a in self.possible_agents}

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self._obs[agent]

    def action_space(self, agent: str) -> spaces.Space[Any]:
        return self._act[agent]

    def _observe(self) -> dict[str, int]:
        return {a: self.pos[a] + self.OBS_START[a] for a in self.agents}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None
              ) -> tuple[dict[str, int], dict[str, dict[str, Any]]]:
        self.agents = list(self.possible_agents)
        self.pos = dict.fromkeys(self.agents, 0)
        self.t = 0
        return self._observe(), {a: {} for a in self.agents}

    def step(self, actions: dict[str, int]) -> tuple[Any, ...]:
        self.t += 1
        rewards, terms, truncs, infos = {}, {}, {}, {}
        for a in self.agents:
            self.pos[a] = int(np.clip(self.pos[a] + int(actions[a]), 0, self.LENGTHS[a] - 1))
            arrived = self.pos[a] == self.LENGTHS[a] - 1
            rewards[a] = GOAL_REWARD if arrived else -1.0
            terms[a] = arrived
            truncs[a] = not arrived and self.t >= self.cap
            infos[a] = {"arrived": arrived}
        obs = self._observe()
        self.agents = [a for a in self.agents if not (terms[a] or truncs[a])]
        return obs, rewards, terms, truncs, infos


#: Best team return: rover 4 moves then the goal (-4 + 10), drone 6 then the goal (-6 + 10).
OPTIMUM = (GOAL_REWARD - 4) + (GOAL_REWARD - 6)


class BoxObs(Corridors):
    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return spaces.Box(0.0, 1.0, shape=(2,))


class TwoSizes(Corridors):
    def action_space(self, agent: str) -> spaces.Space[Any]:
        return spaces.Discrete(3 if agent == "rover_a" else 4)


ALGORITHMS = ["dcbrl", "ma-ql", "ma-lql", "ma-hql"]


def random_baseline(episodes: int = 300, seed: int = 0) -> tuple[float, float]:
    """Mean team return and success rate of uniformly random actions on Corridors."""
    rng = np.random.default_rng(seed)
    env = Corridors()
    returns, successes = [], []
    for _ in range(episodes):
        env.reset()
        total, arrived = 0.0, set()
        while env.agents:
            _, r, terms, _, _ = env.step({a: int(rng.integers(-1, 2)) for a in env.agents})
            total += sum(r.values())
            arrived |= {a for a, t in terms.items() if t}
        returns.append(total)
        successes.append(len(arrived) == 2)
    return float(np.mean(returns)), float(np.mean(successes))


def test_the_test_env_follows_the_parallel_api() -> None:
    parallel_api_test(Corridors(), num_cycles=50)


def test_space_map_follows_possible_agents_and_offsets() -> None:
    m = space_map(Corridors())
    assert m.agents == ("rover_a", "drone_b")
    assert (m.obs_start, m.action_start) == ((10, -3), (-1, -1))
    assert (m.n_obs, m.n_actions) == (8, 3)  # the larger corridor's size
    obs = m.observations({"rover_a": 12, "drone_b": -3})
    assert obs.tolist() == [[2, 0]]
    assert m.env_actions(np.array([[0, 2]]), np.array([[True, False]])) == {"rover_a": -1}


@pytest.mark.parametrize("algorithm", ALGORITHMS)
def test_each_learner_learns_the_corridors(algorithm: str) -> None:
    random_return, random_success = random_baseline()
    assert random_success < 0.15 and random_return < -30  # a random team mostly fails
    learner, history = train_parallel_env(Corridors(), algorithm, episodes=200, seed=3)
    assert len(history) == 200
    late = history[-50:]
    assert np.mean([e["success"] for e in late]) > 0.8
    assert np.mean([e["return"] for e in late]) > random_return + 40
    greedy = play_episode(Corridors(), learner)
    assert greedy["success"]
    assert greedy["return"] == OPTIMUM  # straight down both corridors
    assert greedy["steps"] == 5 + 7 and greedy["cycles"] == 7


def test_play_episode_does_not_change_the_learner() -> None:
    learner, _ = train_parallel_env(Corridors(), "dcbrl", episodes=30, seed=1)
    before = {k: v.copy() for k, v in learner.state().items()}
    play_episode(Corridors(), learner, greedy=False, rng=np.random.default_rng(0))
    play_episode(Corridors(), learner)
    for k, v in learner.state().items():
        np.testing.assert_array_equal(v, before[k])
    # exploring with epsilon 0 and p_cb 1 is the greedy policy, draw for draw
    team: Any = learner
    team.kernel_params = team.kernel_params._replace(epsilon=0.0, epsilon_min=0.0, p_cb=1.0)
    assert (play_episode(Corridors(), learner, greedy=False, rng=np.random.default_rng(5))
            == play_episode(Corridors(), learner, rng=np.random.default_rng(5)))


def test_the_channel_carries_the_shared_q_values() -> None:
    """drop=1 loses every message: the same tables as not sharing; drop=0 differs."""
    shared, h = train_parallel_env(Corridors(), "ma-ql", episodes=20, seed=0)
    lost, h_lost = train_parallel_env(
        Corridors(), "ma-ql", episodes=20, seed=0, channel=ChannelConfig(drop=1.0)
    )
    alone, h_alone = train_parallel_env(
        Corridors(), "ma-ql", {"share": False}, episodes=20, seed=0
    )
    np.testing.assert_array_equal(lost.state()["q"], alone.state()["q"])
    assert not np.array_equal(shared.state()["q"], alone.state()["q"])
    assert all(e["messages"] == e["steps"] for e in h)  # one message per agent and step
    assert all(e["bytes"] == 9 * e["messages"] for e in h)
    assert all(e["messages"] == 0 for e in h_alone)
    # a foreign env has no positions: range is ignored; a delay changes what arrives when
    ranged, _ = train_parallel_env(
        Corridors(), "ma-ql", episodes=20, seed=0, channel=ChannelConfig(range=0)
    )
    np.testing.assert_array_equal(ranged.state()["q"], shared.state()["q"])
    delayed, _ = train_parallel_env(
        Corridors(), "ma-ql", episodes=20, seed=0, channel=ChannelConfig(delay=2)
    )
    assert not np.array_equal(delayed.state()["q"], shared.state()["q"])
    assert not np.array_equal(delayed.state()["q"], alone.state()["q"])


class Spy:
    """Wraps a learner, always moves right (learner action 2 -> env +1) and records calls."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.message = inner.message
        self.learned: list[tuple[np.ndarray, ...]] = []
        self.ended: list[tuple[np.ndarray, ...]] = []

    def act(self, obs: np.ndarray, acting: np.ndarray, allowed: Any = None, keys: Any = None
            ) -> np.ndarray:
        self.inner.act(obs, acting, allowed, keys)
        return np.full_like(obs, 2)

    def learn(self, *args: np.ndarray | None) -> Any:
        self.learned.append(tuple(a.copy() for a in args if a is not None))
        return self.inner.learn(*args)

    def receive(self, delivery: Any) -> None:
        self.inner.receive(delivery)

    def end_episodes(self, worlds: np.ndarray, success: np.ndarray, returns: np.ndarray,
                     *rest: Any) -> None:
        self.ended.append((worlds.copy(), success.copy(), returns.copy()))
        self.inner.end_episodes(worlds, success, returns, *rest)

    def __getattr__(self, name: str) -> Any:
        return getattr(self.inner, name)


def test_leaving_agents_stop_acting_terminated_is_absorbing_truncated_is_not(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import dcbrl.integration.driver as driver

    spies: list[Spy] = []
    real = driver.make_learner  # type: ignore[attr-defined]

    def make_spy(*args: Any) -> Spy:
        spies.append(Spy(real(*args)))
        return spies[-1]

    monkeypatch.setattr(driver, "make_learner", make_spy)
    env = Corridors(cap=3, lengths={"rover_a": 2, "drone_b": 8})
    _, history = train_parallel_env(env, "ma-ql", episodes=1, seed=0)
    spy = spies[0]
    obs = [s[0].tolist() for s in spy.learned]
    acting = [s[5].tolist() for s in spy.learned]
    absorbing = [s[4].tolist() for s in spy.learned]
    rewards = [s[2].tolist() for s in spy.learned]
    assert obs == [[[0, 0]], [[1, 1]], [[1, 2]]]  # rover's s' kept after it left
    assert acting == [[[True, True]], [[False, True]], [[False, True]]]
    assert absorbing == [[[True, False]], [[False, False]], [[False, False]]]  # drone truncated
    assert rewards == [[[GOAL_REWARD, -1.0]], [[0.0, -1.0]], [[0.0, -1.0]]]
    (worlds, success, returns), = spy.ended
    assert worlds.tolist() == [0] and success.tolist() == [False]
    assert returns.tolist() == [[GOAL_REWARD, -3.0]]
    assert history[0]["steps"] == 4 and history[0]["cycles"] == 3
    assert history[0]["returns"] == {"rover_a": GOAL_REWARD, "drone_b": -3.0}


def test_success_fn_decides_success() -> None:
    seen: list[dict[str, Any]] = []

    def rover_arrived(infos: dict[str, dict[str, Any]], returns: dict[str, float]) -> bool:
        seen.append(infos)
        return bool(infos["rover_a"]["arrived"])

    env = Corridors(cap=6)  # the drone (7 moves) can never arrive: default success is never
    _, history = train_parallel_env(env, "ma-ql", episodes=40, seed=0, success_fn=rover_arrived)
    assert len(seen) == 40
    assert any(e["success"] for e in history) and not all(e["success"] for e in history)
    for e, infos in zip(history, seen, strict=True):
        assert e["success"] == (e["returns"]["rover_a"] > 0) == infos["rover_a"]["arrived"]
    _, default = train_parallel_env(env, "ma-ql", episodes=40, seed=0)
    assert not any(e["success"] for e in default)


def test_max_steps_cuts_an_episode_as_truncated() -> None:
    _, history = train_parallel_env(Corridors(), "ma-hql", episodes=3, seed=0, max_steps=2)
    assert [e["cycles"] for e in history] == [2, 2, 2]
    assert not any(e["success"] for e in history)


def test_non_discrete_spaces_are_refused() -> None:
    with pytest.raises(ValueError, match="Box observations .* need DCBRL"):
        train_parallel_env(BoxObs(), "ma-ql", episodes=1)
    with pytest.raises(ValueError, match="action spaces differ in size"):
        train_parallel_env(TwoSizes(), "dcbrl", episodes=1)


def test_the_greedy_copy_breaks_ties_by_the_training_rule_with_its_own_draws() -> None:
    """All-zero Q: each agent's greedy action is `choose`'s tie rule with the copy's draws
    (the kth of the A tied maxima, k = int(u_pick * A)), and the learner is unchanged."""
    learner, _ = train_parallel_env(Corridors(), "ma-ql", episodes=0, seed=0)
    before = {k: v.copy() for k, v in learner.state().items()}
    obs = np.zeros((1, 2), dtype=np.int64)
    player = acting_copy(learner, True, [np.random.default_rng(7)])
    u = UniformStream([np.random.default_rng(7)], player.uniforms.shape).next()
    n_actions = learner.state()["q"].shape[-1]
    expected = [[int(u[0, n, 1] * n_actions) for n in range(2)]]
    assert player.act(obs, np.ones((1, 2), bool)).tolist() == expected
    assert len({tuple(player.act(obs, np.ones((1, 2), bool))[0]) for _ in range(20)}) > 1
    for name, arr in before.items():
        np.testing.assert_array_equal(learner.state()[name], arr)


@pytest.mark.parametrize("algorithm", ["dcbrl", "ma-ql"])
def test_greedy_evaluation_leaves_the_learner_unchanged(algorithm: str) -> None:
    """SPEC 6.1 on the PettingZoo side: episodes played greedily by a copy of the learner."""
    from dcbrl.envs import GridWorldParallelEnv
    from dcbrl.integration.driver import evaluate_parallel_env

    env = GridWorldParallelEnv("paper")
    learner, _ = train_parallel_env(env, algorithm, {"safety": "sensed"}, episodes=150, seed=2)
    before = {k: v.copy() for k, v in learner.state().items()}
    episodes = evaluate_parallel_env(env, learner, 4, seed=2)
    assert len(episodes) == 4 and all(e["messages"] == 0 for e in episodes)
    assert all(not e["success"] or e["steps"] >= 12 for e in episodes)  # 6 + 6: the floor
    for name, arr in before.items():
        np.testing.assert_array_equal(learner.state()[name], arr)
