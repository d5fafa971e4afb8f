"""The update rules of SPEC section 3, each against values worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.comms.channel import Delivery
from dcbrl.learners import consensus, hysteretic, lenient, make_learner, make_params, qlearning
from dcbrl.learners.base import Learner
from dcbrl.learners.tabular import choose
from dcbrl.streams import world_generators


def a(*values: float) -> np.ndarray:
    return np.array(values, dtype=np.float64)


def within_binomial(count: int, n: int, p: float, sigmas: float = 4.0) -> bool:
    """|count/n - p| within `sigmas` binomial standard deviations sqrt(p(1-p)/n)."""
    return abs(count / n - p) <= sigmas * math.sqrt(p * (1 - p) / n)


# ---- Q-learning ---------------------------------------------------------------------------------


def test_qlearning_positive_td_error() -> None:
    """Q += alpha * (r + gamma * max Q(s') - Q) with a positive TD error."""
    # target = -1 + 0.95 * 10 = 8.5; delta = 8.5 - 2 = 6.5; Q = 2 + 0.1 * 6.5 = 2.65
    target = qlearning.td_target(a(-1.0), a(10.0), np.array([False]), 0.95)
    assert target == pytest.approx([8.5])
    assert qlearning.update(a(2.0), target, 0.1) == pytest.approx([2.65])


def test_qlearning_negative_td_error() -> None:
    """A negative TD error lowers Q by alpha of it."""
    # target = -1 + 0.95 * 2 = 0.9; delta = 0.9 - 5 = -4.1; Q = 5 - 0.41 = 4.59
    target = qlearning.td_target(a(-1.0), a(2.0), np.array([False]), 0.95)
    assert target == pytest.approx([0.9])
    assert qlearning.update(a(5.0), target, 0.1) == pytest.approx([4.59])


def test_qlearning_terminal_transition_drops_the_max_term() -> None:
    """At an absorbing transition the target is r alone (max_a' Q(s', a') counts as 0)."""
    # absorbing: target = 100 (not 100 + 0.95 * 50); Q = 10 + 0.1 * (100 - 10) = 19
    # not absorbing: target = 100 + 47.5 = 147.5
    target = qlearning.td_target(a(100.0, 100.0), a(50.0, 50.0), np.array([True, False]), 0.95)
    assert target == pytest.approx([100.0, 147.5])
    assert qlearning.update(a(10.0, 10.0), target, 0.1) == pytest.approx([19.0, 23.75])
    # obstacle: target = -100; Q = 3 + 0.1 * (-103) = -7.3
    target = qlearning.td_target(a(-100.0), a(40.0), np.array([True]), 0.95)
    assert qlearning.update(a(3.0), target, 0.1) == pytest.approx([-7.3])


# ---- hysteretic ---------------------------------------------------------------------------------


def test_hysteretic_uses_alpha_for_non_negative_and_beta_for_negative_delta() -> None:
    """delta >= 0 moves Q by alpha * delta, delta < 0 by beta * delta (beta < alpha)."""
    q = a(1.0, 1.0, 1.0)
    target = a(11.0, -9.0, 1.0)
    # delta = +10: 1 + 0.1 * 10 = 2;  delta = -10: 1 + 0.01 * (-10) = 0.9;  delta = 0: 1
    assert hysteretic.update(q, target, 0.1, 0.01) == pytest.approx([2.0, 0.9, 1.0])
    # the rates are not swapped: beta = 0.5 only on the negative side: 1 - 5 = -4
    assert hysteretic.update(q, target, 0.1, 0.5) == pytest.approx([2.0, -4.0, 1.0])


# ---- lenient ------------------------------------------------------------------------------------


def test_leniency_is_one_minus_exp_of_minus_k_t() -> None:
    """l = 1 - exp(-K * T)."""
    # K = 2, T = 1: 1 - e^-2 = 0.8646647...; T = 0.25: 1 - e^-0.5 = 0.3934693...
    assert lenient.leniency(a(1.0, 0.25, 0.0), 2.0) == pytest.approx(
        [0.8646647167633873, 0.3934693402873666, 0.0]
    )


def test_lenient_update_ignores_negative_delta_only_below_the_leniency() -> None:
    """A negative delta is skipped when u < l, applied when u >= l; a positive one always."""
    t = a(1.0, 1.0, 1.0, 1.0)  # l = 0.8647 with K = 2
    q = a(5.0, 5.0, 5.0, 5.0)
    target = a(1.0, 1.0, 9.0, 9.0)  # deltas -4, -4, +4, +4
    u = a(0.5, 0.9, 0.0, 0.99)
    # ignored (0.5 < l): 5;  applied: 5 - 0.4 = 4.6;  positive: 5 + 0.4 = 5.4 whatever u
    assert lenient.update(q, target, 0.1, t, 2.0, u) == pytest.approx([5.0, 4.6, 5.4, 5.4])


def test_lenient_decay_multiplies_by_nu() -> None:
    """T <- nu * T."""
    assert lenient.decay(a(1.0, 0.5), 0.995) == pytest.approx([0.995, 0.4975])


def test_lenient_ignore_probability_statistically() -> None:
    """Over 20000 negative updates at T = 1, K = 1 the ignored share is 1 - e^-1 = 0.632."""
    rng = np.random.default_rng(12345)
    n = 20_000
    u = rng.random(n)
    new = lenient.update(np.zeros(n), np.full(n, -1.0), 0.1, np.ones(n), 1.0, u)
    ignored = int((new == 0.0).sum())
    assert set(np.unique(new)) <= {0.0, -0.1}
    # binomial std sqrt(0.632 * 0.368 / 20000) = 0.0034; 4 std = 0.0136
    assert within_binomial(ignored, n, 1 - math.exp(-1.0))
    # the wrong way round (ignoring with probability exp(-KT) = 0.368) is far outside
    assert not within_binomial(ignored, n, math.exp(-1.0))


# ---- consensus ----------------------------------------------------------------------------------


def test_consensus_blend_convex_and_as_printed() -> None:
    """convex: 0.7 * self + 0.3 * shared; as-printed: (1 - 0.7) * self + 0.3 * shared."""
    # convex: 0.7 * 10 + 0.3 * 20 = 13;  as-printed: 0.3 * 10 + 0.3 * 20 = 9
    assert consensus.blend(a(10.0), a(20.0), 0.7, 0.3, "convex") == pytest.approx([13.0])
    assert consensus.blend(a(10.0), a(20.0), 0.7, 0.3, "as-printed") == pytest.approx([9.0])
    # convex keeps a shared value equal to one's own: 0.7 * 5 + 0.3 * 5 = 5
    assert consensus.blend(a(5.0), a(5.0), 0.7, 0.3) == pytest.approx([5.0])


def _delivery(n_worlds: int, n_agents: int, sends: list[tuple[int, int, list[int], float, float,
                                                              float]]) -> Delivery:
    """sends: (world, sender, receivers, o, a, q)."""
    received = np.zeros((n_worlds, n_agents, n_agents), dtype=bool)
    payload = np.zeros((n_worlds, n_agents, 3))
    for b, s, receivers, o, act, q in sends:
        received[b, s, receivers] = True
        payload[b, s] = (o, act, q)
    return Delivery(received, payload)


def _team(n_worlds: int, n_agents: int, mode: consensus.Mode) -> Learner:
    """An MA-QL team (alpha1 0.7, alpha2 0.3) over 5 observations and 4 actions; its `receive`
    runs the per-world blend of the training kernel."""
    params = make_params("ma-ql", {"alpha1": 0.7, "alpha2": 0.3, "consensus": mode})
    return make_learner("ma-ql", params, n_agents, 5, 4,
                        world_generators(list(range(n_worlds)), "learner"))


@pytest.mark.parametrize(
    ("mode", "expected_r2", "expected_r0"),
    # receiver 2: own 4, senders 0 and 1 send 10 and 20 -> mean 15
    #   convex 0.7 * 4 + 0.3 * 15 = 7.3; as-printed 0.3 * 4 + 0.3 * 15 = 5.7
    #   (blending 10 then 20 one after the other would give 0.7 * 5.8 + 6 = 10.06)
    # receiver 0: own 6, gets sender 1's 20 only -> 0.7 * 6 + 6 = 10.2; 0.3 * 6 + 6 = 7.8
    [("convex", 7.3, 10.2), ("as-printed", 5.7, 7.8)],
)
def test_blend_shared_blends_the_mean_of_simultaneous_messages_once(
    mode: consensus.Mode, expected_r2: float, expected_r0: float
) -> None:
    """Values for one entry arriving in the same step are averaged, then blended once."""
    team = _team(2, 3, mode)
    q = team.team.q
    q[0, 2, 2, 1] = 4.0
    q[0, 0, 2, 1] = 6.0
    q[0, 1, 2, 1] = 20.0
    q[1, 2, 2, 1] = 4.0
    before = q.copy()
    team.receive(_delivery(2, 3, [(0, 0, [2], 2, 1, 10.0), (0, 1, [0, 2], 2, 1, 20.0)]))
    assert q[0, 2, 2, 1] == pytest.approx(expected_r2)
    assert q[0, 0, 2, 1] == pytest.approx(expected_r0)
    changed = np.argwhere(q != before)
    assert sorted(map(tuple, changed.tolist())) == [(0, 0, 2, 1), (0, 2, 2, 1)]


def test_blend_shared_keeps_entries_and_worlds_apart() -> None:
    """Messages for different entries, receivers or worlds are never averaged together."""
    team = _team(2, 2, "convex")
    team.receive(_delivery(2, 2, [(0, 0, [1], 3, 0, 10.0), (0, 1, [0], 3, 2, 20.0),
                                  (1, 0, [1], 3, 0, 30.0)]))
    q = team.team.q
    # each from Q = 0: 0.3 * 10 = 3, 0.3 * 20 = 6, 0.3 * 30 = 9
    assert q[0, 1, 3, 0] == pytest.approx(3.0)
    assert q[0, 0, 3, 2] == pytest.approx(6.0)
    assert q[1, 1, 3, 0] == pytest.approx(9.0)
    assert np.count_nonzero(q) == 3


# ---- epsilon-greedy -----------------------------------------------------------------------------


def epsilon_greedy(q_rows: NDArray[np.float64], epsilon: float, u_explore: NDArray[np.float64],
                   u_pick: NDArray[np.float64]) -> NDArray[np.int64]:
    """The kernels' `choose` for every row of q_rows [..., A] with the matching draws [...]."""
    out = np.empty(q_rows.shape[:-1], dtype=np.int64)
    rows = np.ascontiguousarray(q_rows).reshape(1, -1, q_rows.shape[-1])
    explore, pick = np.ravel(u_explore), np.ravel(u_pick)
    for i, idx in enumerate(np.ndindex(*out.shape)):
        out[idx] = choose(rows, 0, i, epsilon, float(explore[i]), float(pick[i]))
    return out


def test_epsilon_greedy_is_greedy_without_exploration() -> None:
    """u_explore >= epsilon picks the unique maximum."""
    rows = np.array([[[0.0, 3.0, 1.0, -2.0], [5.0, 1.0, 1.0, 4.0]]])
    u = np.array([[0.5, 0.99]])
    assert epsilon_greedy(rows, 0.1, u, u).tolist() == [[1, 0]]


def test_epsilon_greedy_exploration_rate() -> None:
    """With probability epsilon a uniform action: off the greedy one 0.1 * 3/4 of the time."""
    rng = np.random.default_rng(7)
    n = 20_000
    rows = np.tile([0.0, 0.0, 1.0, 0.0], (1, n, 1))
    actions = epsilon_greedy(rows, 0.1, rng.random((1, n)), rng.random((1, n)))
    off = int((actions != 2).sum())
    # p = 0.075, std sqrt(0.075 * 0.925 / 20000) = 0.0019
    assert within_binomial(off, n, 0.1 * 3 / 4)
    # the random action is uniform over all four actions
    counts = np.bincount(actions[actions != 2], minlength=4)
    for k in (0, 1, 3):
        assert within_binomial(int(counts[k]), off, 1 / 3)


def test_epsilon_greedy_breaks_ties_uniformly() -> None:
    """Greedy ties are split evenly among the tied actions and never pick a non-maximum."""
    rng = np.random.default_rng(11)
    n = 20_000
    rows = np.tile([2.0, -1.0, 2.0, 2.0], (1, n, 1))
    actions = epsilon_greedy(rows, 0.0, rng.random((1, n)), rng.random((1, n)))
    counts = np.bincount(actions.ravel(), minlength=4)
    assert counts[1] == 0
    for k in (0, 2, 3):
        assert within_binomial(int(counts[k]), n, 1 / 3)
    zeros = epsilon_greedy(np.zeros((1, n, 4)), 0.0, rng.random((1, n)), rng.random((1, n)))
    for k in range(4):
        assert within_binomial(int((zeros == k).sum()), n, 1 / 4)
