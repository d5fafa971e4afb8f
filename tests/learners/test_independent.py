"""MA-QL, MA-HQL and MA-LQL as learner teams: which entries they update, send and blend."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.comms.channel import Delivery
from dcbrl.learners import make_learner, make_params
from dcbrl.learners.base import N_UNIFORMS
from dcbrl.learners.team import IndependentQ, LenientQ
from dcbrl.streams import UniformStream, world_generators

B, N, N_OBS, A = 2, 2, 5, 4


class FixedStream(UniformStream):
    """A stand-in for a learner's uniform stream: returns the arrays given, in order."""

    def __init__(self, draws: list[NDArray[np.float64]]) -> None:
        self.draws = list(draws)

    def next(self) -> NDArray[np.float64]:
        return self.draws.pop(0)


def team(algorithm: str, n_worlds: int = B, n_agents: int = N, n_obs: int = N_OBS,
         **params: object) -> IndependentQ:
    learner = make_learner(algorithm, make_params(algorithm, dict(params)), n_agents, n_obs, A,
                           world_generators(list(range(n_worlds)), "learner"))
    assert isinstance(learner, IndependentQ)
    return learner


def draws(n_worlds: int = B, n_agents: int = N, **cols: float) -> NDArray[np.float64]:
    """Uniforms [B, N, 4]: explore, pick, cb, lenient; all 0.99 (no exploration) unless given."""
    u = np.full((n_worlds, n_agents, N_UNIFORMS), 0.99)
    for i, name in enumerate(("explore", "pick", "cb", "lenient")):
        if name in cols:
            u[..., i] = cols[name]
    return u


OBS = np.array([[1, 2], [3, 4]])
ACTIONS = np.array([[2, 1], [3, 0]])
NEXT = np.array([[3, 0], [0, 0]])
REWARDS = np.array([[-1.0, -1.0], [-1.0, 100.0]])
ABSORBING = np.array([[False, False], [False, True]])
ACTING = np.array([[True, False], [False, True]])


def test_ma_ql_updates_only_acting_agents_and_broadcasts_the_new_entry() -> None:
    """Only acting agents' (o, a) entries change; each sends (o, a, new Q) when sharing."""
    ql = team("ma-ql")
    ql.q[0, 0, 1, 2] = 2.0
    ql.q[0, 0, 3] = [10.0, 0.0, -5.0, 1.0]
    ql.q[1, 1, 0] = [50.0, 50.0, 50.0, 50.0]
    before = ql.q.copy()
    ql.act(OBS, ACTING)
    out = ql.learn(OBS, ACTIONS, REWARDS, NEXT, ABSORBING, ACTING)
    # world 0 agent 0: target -1 + 0.95 * 10 = 8.5 -> 2 + 0.1 * 6.5 = 2.65
    assert ql.q[0, 0, 1, 2] == pytest.approx(2.65)
    # world 1 agent 1: absorbing, target 100 (the 50s of s' ignored) -> 0 + 0.1 * 100 = 10
    assert ql.q[1, 1, 4, 0] == pytest.approx(10.0)
    changed = sorted(map(tuple, np.argwhere(ql.q != before).tolist()))
    assert changed == [(0, 0, 1, 2), (1, 1, 4, 0)]
    assert out.mask.tolist() == ACTING.tolist()
    assert out.payload[0, 0] == pytest.approx([1, 2, 2.65])
    assert out.payload[1, 1] == pytest.approx([4, 0, 10.0])


def test_no_broadcast_without_sharing() -> None:
    """share = False: the table still learns, nothing is sent."""
    ql = team("ma-ql", share=False)
    ql.act(OBS, ACTING)
    out = ql.learn(OBS, ACTIONS, REWARDS, NEXT, ABSORBING, ACTING)
    assert not out.mask.any()
    assert ql.q[1, 1, 4, 0] == pytest.approx(10.0)


def test_ma_hql_applies_alpha_up_and_beta_down() -> None:
    """MA-HQL: a positive TD error at rate alpha, a negative one at rate beta."""
    hql = team("ma-hql")
    hql.q[0, 0, 1, 2] = 2.0
    hql.q[0, 0, 3, 0] = 10.0
    hql.q[0, 1, 2, 1] = 5.0
    acting = np.array([[True, True], [False, False]])
    hql.act(OBS, acting)
    hql.learn(OBS, ACTIONS, REWARDS, NEXT, ABSORBING, acting)
    # agent 0: target 8.5, delta +6.5 -> 2 + 0.1 * 6.5 = 2.65
    assert hql.q[0, 0, 1, 2] == pytest.approx(2.65)
    # agent 1: s' = 0 with Q 0, target -1, delta -6 -> 5 + 0.01 * (-6) = 4.94
    assert hql.q[0, 1, 2, 1] == pytest.approx(4.94)


def test_ma_lql_uses_the_lenient_draw_and_decays_only_the_updated_pair() -> None:
    """MA-LQL: a negative delta is skipped when u < 1 - exp(-K T); T(s, a) decays per update."""
    lql = team("ma-lql")
    assert isinstance(lql, LenientQ)
    lql.q[0, 0, 1, 2] = 5.0
    lql.q[0, 1, 2, 1] = 5.0
    acting = np.array([[True, True], [False, False]])
    # leniency at T = 1, K = 2: 0.8647; agent 0 draws 0.5 (ignored), agent 1 0.9 (applied)
    u = draws(lenient=0.99)
    u[0, 0, 3], u[0, 1, 3] = 0.5, 0.9
    lql.uniforms = FixedStream([u, draws(lenient=0.0)])
    next_obs = np.array([[0, 0], [0, 0]])
    lql.act(OBS, acting)
    lql.learn(OBS, ACTIONS, REWARDS, next_obs, ABSORBING, acting)
    # agent 0: target -1, delta -6 ignored -> 5;  agent 1: 5 + 0.1 * (-6) = 4.4
    assert lql.q[0, 0, 1, 2] == pytest.approx(5.0)
    assert lql.q[0, 1, 2, 1] == pytest.approx(4.4)
    t = lql.temperature
    assert t[0, 0, 1, 2] == pytest.approx(0.995)
    assert t[0, 1, 2, 1] == pytest.approx(0.995)
    assert np.count_nonzero(t != 1.0) == 2
    # a second update of agent 0's pair: T = 0.995^2; a non-acting agent's pair does not decay
    only_0 = np.array([[True, False], [False, False]])
    lql.act(OBS, only_0)
    lql.learn(OBS, ACTIONS, REWARDS, next_obs, ABSORBING, only_0)
    assert t[0, 0, 1, 2] == pytest.approx(0.995**2)
    assert t[0, 1, 2, 1] == pytest.approx(0.995)
    assert np.count_nonzero(t != 1.0) == 2
    # its draw 0.0 < leniency 1 - exp(-2 * 0.995) = 0.863: the negative delta is ignored again
    assert lql.q[0, 0, 1, 2] == pytest.approx(5.0)


def test_ma_lql_ignores_negative_updates_at_the_leniency_rate() -> None:
    """20000 fresh negative updates at T0 = 1, K = 2 are ignored about 86.5 % of the time."""
    n_agents, steps = 1000, 10
    lql = team("ma-lql", n_agents=n_agents, n_obs=steps)
    acting = np.ones((B, n_agents), dtype=bool)
    for s in range(steps):  # a new pair (o = s, a = 0) each step, so every update is at T = 1
        obs = np.full((B, n_agents), s)
        lql.act(obs, acting)
        lql.learn(obs, np.zeros_like(obs), np.full((B, n_agents), -1.0), obs, acting, acting)
    q = lql.q[..., 0]
    assert set(np.unique(q)) == {0.0, -0.1}
    n = B * n_agents * steps
    p = 1 - math.exp(-2.0)
    # binomial std sqrt(0.8647 * 0.1353 / 20000) = 0.0024; allow 4 std
    assert abs(np.count_nonzero(q == 0.0) / n - p) <= 4 * math.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize(("mode", "expected"), [("convex", 13.0), ("as-printed", 9.0)])
def test_receive_blends_with_the_configured_consensus(mode: str, expected: float) -> None:
    """A received (o, a, Q) is blended into the receiver's entry by the team's consensus mode."""
    ql = team("ma-ql", consensus=mode)
    ql.q[1, 0, 3, 2] = 10.0
    received = np.zeros((B, N, N), dtype=bool)
    received[1, 1, 0] = True
    payload = np.zeros((B, N, 3))
    payload[1, 1] = (3, 2, 20.0)
    ql.receive(Delivery(received, payload))
    # convex 0.7 * 10 + 0.3 * 20 = 13; as-printed 0.3 * 10 + 0.3 * 20 = 9
    assert ql.q[1, 0, 3, 2] == pytest.approx(expected)
    assert np.count_nonzero(ql.q) == 1


def test_act_is_epsilon_greedy_per_agent() -> None:
    """With epsilon = 0 each agent takes its own row's argmax."""
    ql = team("ma-ql", epsilon=0.0)
    ql.q[0, 0, 1] = [0, 0, 0, 1]
    ql.q[0, 1, 2] = [0, 2, 0, 1]
    ql.q[1, 0, 3] = [-1, -1, 0, -1]
    ql.q[1, 1, 4] = [3, 0, 0, 0]
    assert ql.act(OBS, ACTING).tolist() == [[3, 1], [2, 0]]


def test_act_explores_at_rate_epsilon() -> None:
    """Off the unique greedy action epsilon * 3/4 of the time, over 20000 draws."""
    n_agents = 1000
    ql = team("ma-ql", n_agents=n_agents)
    ql.q[..., 1] = 1.0
    obs = np.zeros((B, n_agents), dtype=np.int64)
    acting = np.ones((B, n_agents), dtype=bool)
    off = sum(int((ql.act(obs, acting) != 1).sum()) for _ in range(10))
    n, p = 10 * B * n_agents, 0.1 * 3 / 4
    assert abs(off / n - p) <= 4 * math.sqrt(p * (1 - p) / n)


@pytest.mark.parametrize("how", ["deepcopy", "pickle"])
def test_a_copied_team_acts_and_learns_on_its_own_state(how: str) -> None:
    """A team's per-world views are remade by a copy (greedy evaluation deep-copies the
    learner): the copy acts on its own tables and returns the actions it chose, and leaves the
    original's alone."""
    import copy
    import pickle

    ql = team("ma-ql", epsilon=0.0)
    ql.q[0, 0, 1] = [0, 0, 0, 1]
    ql.act(OBS, ACTING)
    twin = copy.deepcopy(ql) if how == "deepcopy" else pickle.loads(pickle.dumps(ql))
    twin.q[0, 0, 1] = [0, 5, 0, 0]
    twin.q[1, 1, 4] = [0, 0, 7, 0]
    assert twin.act(OBS, ACTING)[0, 0] == 1 and twin.act(OBS, ACTING)[1, 1] == 2
    assert ql.act(OBS, ACTING)[0, 0] == 3
    before = ql.q.copy()
    twin.learn(OBS, twin.act(OBS, ACTING), REWARDS, NEXT, ABSORBING, ACTING)
    np.testing.assert_array_equal(ql.q, before)
    assert not np.array_equal(twin.q, before)
