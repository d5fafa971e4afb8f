"""The baselines' sender reputation on Q-entries (SPEC 6.4, `reputation.judge_entries`), by hand."""

from __future__ import annotations

import numpy as np
import pytest

from dcbrl.cbr.reputation import TrustGate, empty_trust, judge_entries
from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params
from dcbrl.learners.base import Algorithm, learn_params
from dcbrl.learners.params import ALGORITHMS, value_range, with_value_range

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


def test_beta_filter_judges_each_entry_on_its_own() -> None:
    """Receiver 2's Q[o=1] = [0, 0, 0, 10] (clear best 3), Q[o=0] flat; values allowed in
    [-120, 100]. Sender 0's (1, 3, 9.5) agrees and is blended; sender 1's (1, 0, 9.8) would
    make action 0 as good as 3: refused, against it; at the flat row o = 0 an entry in range is
    blended without evidence, and one of 900 is refused and counts against its sender."""
    gate = TrustGate(True, 0.3, True, 0.0, 1.0, False, True, 0.75, 1.0, True, -120.0, 100.0)
    q = np.zeros((3, 2, 4))
    q[2, 1, 3] = 10.0
    received = np.zeros((3, 3), np.bool_)
    received[0, 2] = received[1, 2] = True
    t = _trust(3)
    judge_entries(t, gate, q, received, np.array([[1.0, 3.0, 9.5], [1.0, 0.0, 9.8],
                                                  [0.0, 0.0, 0.0]]), 0)
    assert received[0, 2] and not received[1, 2]
    assert (t.up[2, 0], t.down[2, 0], t.up[2, 1], t.down[2, 1]) == (1.0, 0.0, 0.0, 1.0)
    received[0, 2] = received[1, 2] = True
    judge_entries(t, gate, q, received, np.array([[0.0, 2.0, 50.0], [0.0, 1.0, 900.0],
                                                  [0.0, 0.0, 0.0]]), 0)
    assert received[0, 2] and not received[1, 2]
    assert (t.up[2, 0], t.down[2, 0], t.up[2, 1], t.down[2, 1]) == (1.0, 0.0, 0.0, 2.0)


def test_the_value_range_is_what_the_rewards_allow() -> None:
    """Defaults (obstacle -100, target 100, step -1) at gamma 0.95: a return is at least 20
    steps' worth of -1 (1 / (1 - gamma)) then -100, at most 100; a positive step reward lifts
    the top. beta-filter baselines get it from the scenario unless given; others never."""
    paper = load_scenario("paper")
    assert value_range(paper.rewards, 0.95) == pytest.approx((-120.0, 100.0))
    up = paper.rewards.model_copy(update={"step": 2.0})
    assert value_range(up, 0.5) == pytest.approx((-100.0, 104.0))
    filt = make_params("ma-ql", {"sender_trust": "beta-filter"})
    assert with_value_range(filt, paper.rewards).sender_trust_values == pytest.approx(
        (-120.0, 100.0))
    given = make_params("ma-ql", {"sender_trust": "beta-filter", "sender_trust_values": [-5, 5]})
    assert with_value_range(given, paper.rewards).sender_trust_values == (-5.0, 5.0)
    assert with_value_range(filt, None).sender_trust_values is None
    for other in (make_params("ma-ql", {"sender_trust": "beta-median"}), make_params("dcbrl")):
        assert with_value_range(other, paper.rewards) == other
    gate = learn_params(Algorithm.Q, with_value_range(filt, paper.rewards)).gate
    assert gate.filter and gate.relative
    assert (gate.value_lo, gate.value_hi) == pytest.approx((-120.0, 100.0))
    assert learn_params(Algorithm.DCBRL, make_params("dcbrl", {"sender_trust": "beta-filter"})
                        ).gate.filter


def test_sender_trust_values_must_be_an_ordered_pair() -> None:
    from pydantic import ValidationError

    for bad in ([5, -5], [0, 1e300], [1], "wide"):
        with pytest.raises(ValidationError, match="sender_trust_values"):
            make_params("ma-ql", {"sender_trust_values": bad})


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


def _held_from_distrusted(run) -> tuple[int, int]:
    """(cases merged from a sender the holder now distrusts, cases merged from any sender)."""
    from dcbrl.cbr.reputation import distrusted

    team, gate = run.learner.team, run.learner.kernel_params.gate
    bad = merged = 0
    for b in range(team.q.shape[0]):
        trust = type(team.trust)(*(x[b] for x in team.trust))
        for r in range(team.q.shape[1]):
            for o in np.flatnonzero(team.cases.cb.present[b, r]):
                s = int(trust.origin[r, o])
                merged += s >= 0
                bad += s >= 0 and distrusted(trust, gate, r, s)
    return bad, merged


def test_beta_filter_refuses_every_inflated_entry_and_keeps_no_case_of_the_distrusted() -> None:
    """The compiled loop under beta-filter: on the paper's map an inflated liar's Q + 1000 is
    outside [-120, 100], so the receiver's table never leaves the rewards' range (beta lets the
    first ones in, see above); on the faults study's 8-agent map with an inverted DCBRL liar,
    no agent ends holding a case merged from a sender it distrusts, where beta-median (the same
    judgement, no purge) leaves some (forget 1: the judgement the last purge made)."""
    from dcbrl.experiments.studies.faults import paper_8

    paper = load_scenario("paper")
    ql = train(paper, "ma-ql", make_params("ma-ql", {"sender_trust": "beta-filter"}), [0, 1],
               200, faults=[((0,), "inflated", 0)])
    q = ql.learner.team.q[:, 1]
    assert q.min() >= -120.0 and q.max() <= 100.0
    # each refused entry counts against the liar; with one sender the median threshold (0.75
    # times its own reputation) never distrusts it: the filter alone keeps the table clean
    assert (ql.learner.team.trust.down[:, 1, 0] > 0).all()
    held = {}
    for defence in ("beta-median", "beta-filter"):
        params = make_params("dcbrl", {"sender_trust": defence, "merge_shared": "always"})
        held[defence] = _held_from_distrusted(
            train(paper_8(300), "dcbrl", params, [0, 1], 300, faults=[((0,), "inverted", 0)]))
    assert held["beta-filter"][0] == 0 and held["beta-filter"][1] > 0
    assert held["beta-median"][0] > 0, held
