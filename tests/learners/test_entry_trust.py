"""The baselines' sender reputation on Q-entries (SPEC 6.4, `reputation.judge_entries`), by hand."""

from __future__ import annotations

import numpy as np

from dcbrl.cbr.reputation import TrustGate, empty_trust, judge_entries
from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params
from dcbrl.learners.base import Algorithm, learn_params
from dcbrl.learners.params import ALGORITHMS

BETA = TrustGate(True, 0.3, tolerance=1.0)


def _trust(n: int):
    t = empty_trust((1,), n, 0)
    return type(t)(*(x[0] for x in t))


def test_each_delivery_agrees_or_disagrees_with_the_receivers_own_q() -> None:
    q = np.zeros((3, 2, 4))
    q[2, 1, 3] = 10.0  # receiver 2's own Q[o=1, a=3]
    received = np.zeros((3, 3), np.bool_)
    received[0, 2] = received[1, 2] = True
    payload = np.array([[1.0, 3.0, 10.5], [1.0, 3.0, 12.0], [0.0, 0.0, 0.0]])
    t = _trust(3)
    judge_entries(t, BETA, q, received, payload, 0)
    assert (t.up[2, 0], t.down[2, 0]) == (1.0, 0.0)  # |10.5 - 10| <= 1: agrees
    assert (t.up[2, 1], t.down[2, 1]) == (0.0, 1.0)  # |12 - 10| > 1: disagrees
    assert received[0, 2] and received[1, 2]  # one disagreement: mean 1/3 >= 0.3
    judge_entries(t, BETA, q, received, payload, 4)  # a second: mean 1/4 < 0.3, dropped
    assert received[0, 2] and not received[1, 2]
    assert t.distrusted_at[2, 1] == 5 and t.distrusted_at[2, 0] == -1
    off = TrustGate(False, 0.3)
    again = np.ones((3, 3), np.bool_)
    judge_entries(t, off, q, again, payload, 5)  # no defence: nothing counted, nothing dropped
    assert again.all() and t.down[2, 1] == 2.0


def test_the_parameters_reach_the_kernel_gate() -> None:
    given = ALGORITHMS["ma-ql"](sender_trust="beta-bound", sender_trust_min=0.4,
                                sender_trust_tolerance=2.5)
    p = learn_params(Algorithm.Q, given)
    assert p.gate == TrustGate(True, 0.4, True, 0.0, 2.5)
    assert not learn_params(Algorithm.Q, ALGORITHMS["ma-ql"]()).gate.beta


def test_an_inflated_liar_is_distrusted_and_the_defence_is_deterministic() -> None:
    """On the paper's map, agent 0 sends Q + 1000: agent 1 soon holds it below the threshold
    and blends nothing more from it, so its table stays within the rewards' range."""
    paper = load_scenario("paper")
    params = make_params("ma-ql", {"sender_trust": "beta"})
    faults = [((0,), "inflated", 0)]
    a = train(paper, "ma-ql", params, [0, 1], 200, faults=faults)
    b = train(paper, "ma-ql", params, [0, 1], 200, faults=faults)
    at = a.learner.team.trust.distrusted_at
    assert (at[:, 1, 0] >= 1).all() and (at[:, 1, 0] <= 5).all()
    assert np.abs(a.learner.team.q[:, 1]).max() < 1000
    np.testing.assert_array_equal(a.records.success, b.records.success)
    np.testing.assert_array_equal(a.learner.team.q, b.learner.team.q)
    undefended = train(paper, "ma-ql", make_params("ma-ql", {}), [0, 1], 200, faults=faults)
    assert np.abs(undefended.learner.team.q[:, 1]).max() > 100
