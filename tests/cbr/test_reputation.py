"""The beta sender reputation (SPEC 6.4), worked by hand on small case stores."""

from __future__ import annotations

import numpy as np
import pytest

from dcbrl.cbr.case_base import CaseStores, empty_stores, touch
from dcbrl.cbr.cycle import TrustRules, end_episode
from dcbrl.cbr.reputation import (
    CONFIDENCE,
    OWN,
    SenderTrust,
    TrustGate,
    below_probability,
    clear_greedy,
    contradicts,
    distrusted,
    empty_trust,
    finder_of,
    forget_trust,
    gate_finders,
    gate_world,
    judge_cases,
    median_reputation,
    merge_trust,
    reputation,
)
from dcbrl.cbr.retain import adopt_case
from dcbrl.cbr.share import collect_world
from dcbrl.learners.base import world

RULES = TrustRules(0.1, 0.2, 0.3, 0.5)
BETA = TrustGate(True, 0.3)
BOUND = TrustGate(True, 0.3, bound=True, case_min=0.3)
AGREE = BOUND._replace(agree=True)
NONE = TrustGate(False, 0.3)
WON, LOST = np.array([True, True]), np.array([False, False])  # both agents' outcome


def _world(n: int = 2, o: int = 3) -> tuple[CaseStores, SenderTrust]:
    """One world's case stores (with their touched list) and sender trust, as a learner's."""
    return world(empty_stores((1, n, o)), 0), world(empty_trust((1,), n, o), 0)


def end(s: CaseStores, outcome: np.ndarray, returns: np.ndarray, rules: TrustRules,
        t: SenderTrust, gate: TrustGate) -> int:
    """`end_episode` on stores whose flags (used, TCB, TCB_others) the test set by hand: each
    flagged slot is listed as touched first, as every write of the step does (`touch`)."""
    for n, o in np.argwhere(s.used | s.tcb.present | s.others.present):
        touch(s.touched, int(n), int(o))
    return end_episode(s, outcome, returns, rules, t, gate)


def test_reputation_is_r_plus_one_over_r_plus_s_plus_two() -> None:
    _, t = _world()
    assert reputation(t, 0, 1) == 0.5
    t.up[0, 1], t.down[0, 1] = 2.0, 0.0
    assert reputation(t, 0, 1) == 0.75
    t.up[0, 1], t.down[0, 1] = 1.0, 4.0
    assert reputation(t, 0, 1) == 2.0 / 7.0


def test_revise_credits_the_sender_of_the_used_case() -> None:
    s, t = _world()
    s.cb.present[0, 1], s.cb.action[0, 1], s.cb.er[0, 1] = True, 2, 50.0
    t.origin[0, 1] = 1  # agent 0's case for o = 1 came from agent 1
    s.used[0, 1] = True
    end(s, WON, np.array([60.0, 60.0]), RULES, t, NONE)
    assert (t.up[0, 1], t.down[0, 1]) == (1.0, 0.0)
    s.used[0, 1] = True
    end(s, LOST, np.array([-100.0, -100.0]), RULES, t, NONE)
    assert (t.up[0, 1], t.down[0, 1]) == (1.0, 1.0)
    assert t.up.sum() + t.down.sum() == 2.0  # nobody else credited
    assert t.episodes[0] == 2


def test_revise_credits_each_agents_own_outcome() -> None:
    """outcome = "own": the per-agent outcome end_episode gets is the one counted for r or s."""
    s, t = _world()
    for n in (0, 1):
        s.cb.present[n, 1], s.cb.er[n, 1] = True, 50.0
        t.origin[n, 1] = 1 - n  # each agent's case came from the other
        s.used[n, 1] = True
    end(s, np.array([True, False]), np.array([60.0, -100.0]),
                RULES._replace(own_outcome=True), t, NONE)
    assert (t.up[0, 1], t.down[0, 1]) == (1.0, 0.0)  # agent 0 reached its target
    assert (t.up[1, 0], t.down[1, 0]) == (0.0, 1.0)  # agent 1 did not


def test_failure_merges_nothing_unless_merge_always() -> None:
    """merge_shared (SPEC 4 step 7) gates the received case before the reputation is asked."""
    for rules, grown in ((RULES, 0), (RULES._replace(merge_always=True), 1)):
        s, t = _world()
        s.others.present[0, 0], s.others.er[0, 0] = True, 40.0
        t.others_from[0, 0] = 1
        assert end(s, LOST, np.array([-1.0, -1.0]), rules, t, BETA) == grown
        assert t.origin[0, 0] == (1 if grown else OWN)


def test_own_cases_credit_nobody_and_retain_marks_own() -> None:
    s, t = _world()
    s.tcb.present[1, 2], s.tcb.action[1, 2] = True, 3
    t.origin[1, 2] = 0  # a stale origin is overwritten by RETAIN
    end(s, WON, np.array([70.0, 70.0]), RULES, t, NONE)
    assert s.cb.present[1, 2] and t.origin[1, 2] == OWN
    s.used[1, 2] = True
    end(s, LOST, np.array([-100.0, -100.0]), RULES, t, NONE)
    assert t.up.sum() + t.down.sum() == 0.0


def test_merge_records_origin_and_beta_sets_tv0_and_gates() -> None:
    for gate, expect_tv in ((NONE, 0.5), (BETA, 0.75)):
        s, t = _world()
        t.up[0, 1] = 2.0  # reputation of 1 at 0: 3 / 4
        s.others.present[0, 0], s.others.action[0, 0], s.others.er[0, 0] = True, 1, 40.0
        t.others_from[0, 0] = 1
        assert end(s, WON, np.array([-1.0, -1.0]), RULES, t, gate) == 1
        assert t.origin[0, 0] == 1 and s.cb.tv[0, 0] == expect_tv
    s, t = _world()
    t.down[0, 1] = 3.0  # reputation 1 / 5 = 0.2 < 0.3
    s.others.present[0, 0], s.others.er[0, 0] = True, 40.0
    t.others_from[0, 0] = 1
    assert end(s, WON, np.array([-1.0, -1.0]), RULES, t, BETA) == 0
    assert not s.cb.present[0, 0]
    assert t.distrusted_at[0, 1] == 1 and t.distrusted_at[1, 0] == -1


def test_gate_drops_distrusted_senders_and_collect_names_the_sender() -> None:
    s, t = _world(3, 4)
    t.down[2, 0] = 3.0  # receiver 2 distrusts sender 0
    received = np.ones((3, 3), np.bool_)
    np.fill_diagonal(received, False)
    payload = np.array([[1.0, 0, 0.5, 10.0], [1.0, 1, 0.5, 5.0], [2.0, 2, 0.5, 7.0]])
    none = received.copy()
    gate_world(t, NONE, none)
    np.testing.assert_array_equal(none, received)
    gate_world(t, BETA, received)
    assert not received[0, 2] and received[0, 1] and received[1, 2]
    collect_world(s.others, received, payload, t.others_from, s.touched, t.others_finder, BETA)
    assert t.others_from[1, 1] == 0  # agent 1 keeps sender 0's case for o = 1 (higher er)
    assert t.others_from[2, 1] == 1  # agent 2 refused sender 0: sender 1's case
    assert s.others.action[2, 1] == 1
    assert t.others_from[0, 2] == 2 and t.others_from[0, 1] == 1


def test_below_probability_is_the_beta_cdf_worked_by_hand() -> None:
    """Beta(1, 1) is uniform; Beta(1, b): 1 - (1 - x)^b; Beta(a, 1): x^a; Beta(2, 2): 3x^2 - 2x^3.
    """
    assert below_probability(0.0, 0.0, 0.3) == pytest.approx(0.3)
    assert below_probability(0.0, 4.0, 0.3) == pytest.approx(1 - 0.7 ** 5)
    assert below_probability(3.0, 0.0, 0.3) == pytest.approx(0.3 ** 4)
    assert below_probability(1.0, 1.0, 0.3) == pytest.approx(3 * 0.09 - 2 * 0.027)
    assert below_probability(2.0, 5.0, 0.0) == 0.0 and below_probability(2.0, 5.0, 1.0) == 1.0
    # large counts: no underflow, and the mass concentrates around the mean 0.2
    assert below_probability(199.0, 799.0, 0.3) > 0.999
    assert below_probability(399.0, 599.0, 0.3) < 1e-6


def test_the_mean_never_reaches_the_confidence_the_bound_rule_asks() -> None:
    """`distrusted` skips the posterior for a mean at or above the threshold: P(rate < mean)
    stays below 0.7 for every Beta(r + 1, s + 1) (its supremum is 1 - 1/e, at r = 0)."""
    worst = max(below_probability(float(r), float(s), (r + 1) / (r + s + 2))
                for r in range(0, 60, 3) for s in range(0, 60, 3))
    assert 0.6 < worst < 0.7 < CONFIDENCE


def test_the_bound_rules_shortcuts_agree_with_the_posterior_sum() -> None:
    """`distrusted` under "beta-bound" skips the sum by the mean and by Cantelli's bound; over a
    grid of counts (small and large) it decides exactly as the sum does."""
    _, t = _world()
    for up in (0, 1, 2, 5, 9, 30, 100, 400, 3000):
        for down in (0, 1, 2, 4, 7, 8, 20, 50, 300, 1000, 9000):
            t.up[0, 1], t.down[0, 1] = float(up), float(down)
            exact = below_probability(float(up), float(down), 0.3) >= CONFIDENCE
            assert distrusted(t, BOUND, 0, 1) is exact, (up, down)


def test_the_mean_rule_judges_on_two_failures_the_bound_rule_on_eight() -> None:
    """No success: the mean 1 / (s + 2) < 0.3 from s = 2; P(rate < 0.3) = 1 - 0.7^(s + 1) >= 0.95
    from s = 8 (0.942 at s = 7)."""
    _, t = _world()
    for s, mean_rule, bound_rule in ((1, False, False), (2, True, False), (7, True, False),
                                     (8, True, True)):
        t.down[0, 1] = float(s)
        assert distrusted(t, BETA, 0, 1) is mean_rule
        assert distrusted(t, BOUND, 0, 1) is bound_rule
    t.up[0, 1], t.down[0, 1] = 3.0, 30.0  # mean 4 / 35 = 0.11 and P(rate < 0.3) > 0.99
    assert distrusted(t, BOUND, 0, 1)
    t.up[0, 1], t.down[0, 1] = 6.0, 20.0  # mean 7 / 28 = 0.25 < 0.3, but P(rate < 0.3) = 0.74
    assert distrusted(t, BETA, 0, 1) and not distrusted(t, BOUND, 0, 1)
    # scipy.stats.beta.cdf(0.3, 7, 21) = 0.74367 (an independent reference)
    assert below_probability(6.0, 20.0, 0.3) == pytest.approx(0.74367, abs=1e-4)


def test_the_bound_rule_gates_and_records_by_its_own_judgement() -> None:
    """Under "beta-bound" a sender at 0 successes and 3 failures (mean 0.2) is still adopted, at
    tv0 = its mean raised to the removal threshold trust_min (0.3: else step 8 would remove the
    case it just merged); distrusted_at follows the same rule."""
    s, t = _world()
    t.down[0, 1] = 3.0
    s.others.present[0, 0], s.others.er[0, 0] = True, 40.0
    t.others_from[0, 0] = 1
    assert end(s, WON, np.array([-1.0, -1.0]), RULES, t, BOUND) == 1
    assert s.cb.tv[0, 0] == pytest.approx(0.3) and t.distrusted_at[0, 1] == -1
    t.down[0, 1] = 9.0
    s.others.present[0, 2], s.others.er[0, 2] = True, 40.0
    t.others_from[0, 2] = 1
    assert end(s, WON, np.array([-1.0, -1.0]), RULES, t, BOUND) == 0  # refused
    assert t.distrusted_at[0, 1] == 2


def test_beta_agree_judges_each_received_case_by_the_receivers_own_q() -> None:
    """Receiver 1's Q[o=2] = [5, 3.5, 0, -3]: best action 0 by more than 1, so a case with action
    0 agrees and one with 1 or 3 disagrees; at o = 1 ([5, 4.5, 0, 0]: no clear preference) and at
    o = 0 (flat) a case is no evidence."""
    _, t = _world(3, 3)
    q = np.zeros((3, 3, 4))
    q[1, 2] = [5.0, 3.5, 0.0, -3.0]
    q[1, 1] = [5.0, 4.5, 0.0, 0.0]
    received = np.zeros((3, 3), np.bool_)
    received[0, 1] = received[2, 1] = True
    for a0, a2, up, down in ((0, 3, 1.0, 1.0), (0, 1, 2.0, 2.0)):
        payload = np.array([[2.0, a0, 0.5, 9.0], [0.0, 0, 0.5, 0.0], [2.0, a2, 0.5, 9.0]])
        judge_cases(t, AGREE, q, received, payload)
        assert (t.up[1, 0], t.down[1, 2]) == (up, down) and t.down[1, 0] == t.up[1, 2] == 0
    for o in (0.0, 1.0):
        unclear = np.array([[o, 3, 0.5, 9.0], [0.0, 0, 0.5, 0.0], [o, 0, 0.5, 9.0]])
        judge_cases(t, AGREE, q, received, unclear)
    assert t.up.sum() + t.down.sum() == 4.0
    judge_cases(t, BOUND, q, received, payload)  # the other rules take no such evidence
    assert t.up.sum() + t.down.sum() == 4.0
    assert received[0, 1] and received[2, 1]  # judging drops nothing; gate_world does


def test_beta_median_judges_a_sender_against_the_receivers_other_senders() -> None:
    """8 agents; receiver 0's reputations of senders 1..7: three liars at 0.2 (lots of
    evidence), four honest at 0.9. The median (0.9) times 0.75 = 0.675 is the threshold: the
    liars are distrusted, the honest are not; a fixed 0.3 would distrust the liars too, but an
    honest majority all at 0.25 stays trusted under the median rule while 0.3 distrusts it."""
    _, t = _world(n=8)
    median = BOUND._replace(relative=True, ratio=0.75)
    for s, (up, down) in zip(range(1, 8), [(19, 79)] * 3 + [(89, 9)] * 4, strict=True):
        t.up[0, s], t.down[0, s] = float(up), float(down)
    assert median_reputation(t, 0) == pytest.approx(90 / 100)
    assert [distrusted(t, median, 0, s) for s in range(1, 8)] == [True] * 3 + [False] * 4
    for s in range(4, 8):  # the honest senders, early: all at 0.25
        t.up[0, s], t.down[0, s] = 99.0, 299.0
    assert median_reputation(t, 0) == pytest.approx(100 / 400)
    assert not any(distrusted(t, median, 0, s) for s in range(4, 8))
    assert all(distrusted(t, BOUND, 0, s) for s in range(4, 8))


def test_forgetting_fades_every_count() -> None:
    """forget = 0.5: every count halves after an episode; forget = 1 changes nothing."""
    _, t = _world()
    t.up[0, 1], t.down[1, 0] = 8.0, 6.0
    forget_trust(t, BOUND)
    assert (t.up[0, 1], t.down[1, 0]) == (8.0, 6.0)
    forget_trust(t, BOUND._replace(forget=0.5))
    assert (t.up[0, 1], t.down[1, 0]) == (4.0, 3.0)


FILTER = AGREE._replace(relative=True, filter=True)


def test_contradicts_is_a_change_of_the_receivers_clear_greedy_action() -> None:
    """Receiver 0's Q[o=0] = [5, 3.5, 0, -3] (clear best 0 at tolerance 1): an entry raising a
    non-best action to within 1 of 5, or lowering the best to within 1 of 3.5, contradicts it;
    one that leaves action 0 best by more than 1 does not; a flat row has nothing to contradict."""
    q = np.zeros((1, 2, 4))
    q[0, 0] = [5.0, 3.5, 0.0, -3.0]
    cases = [(1, 4.5, True), (1, 3.9, False), (3, 100.0, True), (0, 4.0, True),
             (0, 4.6, False), (0, 50.0, False), (2, -50.0, False)]
    for a, value, expect in cases:
        best = clear_greedy(q, 0, 0, 1.0)
        assert contradicts(q, 0, 0, a, value, best, 1.0) is expect, (a, value)
    flat = clear_greedy(q, 0, 1, 1.0)
    assert not any(contradicts(q, 0, 1, a, v, flat, 1.0) for a in range(4) for v in (-9.0, 9.0))


def test_beta_filter_refuses_each_case_against_the_clear_preference() -> None:
    """As beta-agree's test: the case of action 3 at o = 2 counts against sender 2 and, under
    beta-filter, is not collected (whoever sent it); action 0 agrees and is kept; a case where
    the receiver has no clear preference is kept and is no evidence."""
    _, t = _world(3, 3)
    q = np.zeros((3, 3, 4))
    q[1, 2] = [5.0, 3.5, 0.0, -3.0]
    payload = np.array([[2.0, 0, 0.5, 9.0], [0.0, 0, 0.5, 0.0], [2.0, 3, 0.5, 9.0]])
    for gate, kept in ((AGREE, True), (FILTER, False)):
        received = np.zeros((3, 3), np.bool_)
        received[0, 1] = received[2, 1] = True
        judge_cases(t, gate, q, received, payload)
        assert received[0, 1] and bool(received[2, 1]) == kept
    flat = np.array([[0.0, 3, 0.5, 9.0], [0.0, 0, 0.5, 0.0], [0.0, 1, 0.5, 9.0]])
    received = np.zeros((3, 3), np.bool_)
    received[0, 1] = received[2, 1] = True
    judge_cases(t, FILTER, q, received, flat)
    assert received[0, 1] and received[2, 1]
    assert (t.up[1, 0], t.down[1, 2]) == (2.0, 2.0)


def test_beta_filter_removes_the_cases_merged_from_a_distrusted_sender() -> None:
    """Agent 0 holds cases from sender 1 (o = 0, 2), sender 2 (o = 1) and its own (o = 3);
    once it distrusts sender 1 (20 disagreements, no agreement), the episode's end removes
    sender 1's cases and keeps the others; beta-median (no filter) removes nothing."""
    for gate, removed in ((FILTER._replace(filter=False), 0), (FILTER, 2)):
        s, t = _world(3, 4)
        cb = type(s.cb)(*(x[0] for x in s.cb))
        for o, sender in ((0, 1), (1, 2), (2, 1), (3, OWN)):
            adopt_case(cb, o, 1, 10.0, 0.5)
            t.origin[0, o] = sender
        t.down[0, 1], t.up[0, 2] = 20.0, 20.0
        assert end(s, LOST[:1].repeat(3), np.zeros(3), RULES, t, gate) == -removed
        assert list(s.cb.present[0]) == ([True] * 4 if not removed else [False, True, False,
                                                                         True])
        assert t.distrusted_at[0, 1] == 1 and t.distrusted_at[0, 2] == -1


# ---- beta-finder: a case carries its finder ------------------------------------------------------
FINDER = FILTER._replace(finder=True)
BOTH = FINDER._replace(charge_relayer=True)
PURGE = FINDER._replace(charge_finder=False, charge_relayer=True)


def test_beta_finder_keeps_the_finder_through_a_relay() -> None:
    """Sender 2 relays to agent 1 a case for o = 1 that agent 0 found (finder field 0, the
    message's last): TCB_others and, once merged, the CB remember finder 0 and sender 2, and
    agent 1 sends it on naming 0; its own case names itself. Without the finder field (beta-
    filter's 4-field cases) the finder recorded is the sender."""
    s, t = _world(3, 3)
    received = np.zeros((3, 3), np.bool_)
    received[2, 1] = True
    payload = np.array([[0.0, 0, 0.5, 0.0, 0], [0.0, 0, 0.5, 0.0, 1], [1.0, 3, 0.5, 9.0, 0]])
    collect_world(s.others, received, payload, t.others_from, s.touched, t.others_finder, FINDER)
    assert (t.others_from[1, 1], t.others_finder[1, 1]) == (2, 0)
    end(s, np.zeros(3, np.bool_), np.zeros(3), RULES._replace(merge_always=True), t, FINDER)
    assert s.cb.present[1, 1] and s.cb.action[1, 1] == 3
    assert (t.origin[1, 1], t.finder[1, 1]) == (2, 0)
    assert finder_of(t, 1, 1) == 0 and finder_of(t, 1, 0) == 1  # o = 0: no merged case
    s2, t2 = _world(3, 3)
    collect_world(s2.others, received, payload[:, :4].copy(), t2.others_from, s2.touched,
                  t2.others_finder, FILTER)
    assert (t2.others_from[1, 1], t2.others_finder[1, 1]) == (2, 2)


def test_beta_finder_charges_the_finder_not_the_relayer() -> None:
    """A case contradicting receiver 1's clear preference, relayed by 2 and naming finder 0,
    counts against 0 (beta-finder), against 0 and 2 (beta-finder-both), against 2 (beta-filter,
    beta-finder-purge, and beta-finder when the finder field names the receiver itself or no
    agent)."""
    q = np.zeros((3, 3, 4))
    q[1, 2] = [5.0, 3.5, 0.0, -3.0]
    cases = ((FINDER, 0, (1.0, 0.0)), (BOTH, 0, (1.0, 1.0)), (FILTER, 0, (0.0, 1.0)),
             (PURGE, 0, (0.0, 1.0)),
             (FINDER, 1, (0.0, 1.0)), (FINDER, 7, (0.0, 1.0)), (FINDER, -1, (0.0, 1.0)))
    for gate, named, (against_0, against_2) in cases:
        _, t = _world(3, 3)
        payload = np.zeros((3, 5))
        payload[2] = (2, 3, 0.5, 9.0, named)
        received = np.zeros((3, 3), np.bool_)
        received[2, 1] = True
        judge_cases(t, gate, q, received, payload if gate.finder else payload[:, :4].copy())
        assert not received[2, 1]  # refused whoever is charged
        assert (t.down[1, 0], t.down[1, 2]) == (against_0, against_2), (gate, named)


def test_beta_finder_credits_revise_to_the_finder() -> None:
    """Agent 1 uses a case merged from sender 2 and found by 0: the success counts for 0."""
    for gate, credited in ((FINDER, 0), (FILTER, 2), (PURGE, 2)):
        s, t = _world(3, 3)
        s.cb.present[1, 1], s.cb.er[1, 1] = True, 50.0
        t.origin[1, 1], t.finder[1, 1] = 2, 0
        s.used[1, 1] = True
        end(s, np.ones(3, np.bool_), np.full(3, 60.0), RULES, t, gate)
        assert t.up[1, credited] == 1.0 and t.up.sum() == 1.0


def test_beta_finder_purges_a_distrusted_finders_relayed_cases() -> None:
    """Agent 0 holds cases relayed by the trusted sender 2: o = 0 found by 1, o = 1 found by
    2, and its own at o = 2. Once it distrusts 1, beta-finder removes o = 0 (whoever relayed
    it) and keeps the others; beta-filter, which knows only the relayer, removes nothing."""
    for gate, kept in ((FILTER, [True, True, True]), (FINDER, [False, True, True]),
                       (PURGE, [False, True, True])):
        s, t = _world(3, 3)
        cb = type(s.cb)(*(x[0] for x in s.cb))
        for o, sender, finder in ((0, 2, 1), (1, 2, 2), (2, OWN, OWN)):
            adopt_case(cb, o, 1, 10.0, 0.5)
            t.origin[0, o], t.finder[0, o] = sender, finder
        t.down[0, 1], t.up[0, 2] = 20.0, 20.0
        end(s, LOST[:1].repeat(3), np.zeros(3), RULES, t, gate)
        assert list(s.cb.present[0]) == kept, gate
        assert t.distrusted_at[0, 1] == 1


def test_beta_finder_refuses_a_distrusted_finders_case_on_arrival_and_merge() -> None:
    """Receiver 1 distrusts 0: a case relayed by the trusted 2 naming finder 0 is dropped on
    arrival (`gate_finders`) and, already in TCB_others, not merged (`merge_trust`); beta-filter
    lets both through."""
    _, t = _world(3, 3)
    t.down[1, 0], t.up[1, 2] = 20.0, 20.0
    payload = np.zeros((3, 5))
    payload[2] = (1, 3, 0.5, 9.0, 0)
    for gate, passes in ((FILTER, True), (FINDER, False), (PURGE, False)):
        received = np.zeros((3, 3), np.bool_)
        received[2, 1] = True
        gate_finders(t, gate, received, payload)
        assert bool(received[2, 1]) == passes
        assert (merge_trust(t, gate, 1, 2, 0.5, 0) >= 0.0) == passes
    assert merge_trust(t, FINDER, 1, 2, 0.5, 2) >= 0.0  # found by the trusted relayer: merged


FIRST = PURGE._replace(first_hand=True)


def test_beta_finder_first_judges_a_finder_on_the_cases_it_sent_as_its_own() -> None:
    """beta-finder-first: a contradicting case relayed by 2 naming finder 0 counts against the
    relayer 2 only (beta-filter's evidence); one 0 sends naming itself counts against 0 in both
    reputations. The purge follows the first-hand reputation: agent 1's case found by 0 (relayed
    by 2) goes once 1 holds 0 first-hand below the threshold, not when only 0's reputation as
    a sender is that low (a liar naming 0 as its finder cannot have 0's finds purged)."""
    q = np.zeros((3, 3, 4))
    q[1, 2] = [5.0, 3.5, 0.0, -3.0]
    _, t = _world(3, 3)
    payload = np.zeros((3, 5))
    payload[2] = (2, 3, 0.5, 9.0, 0)
    payload[0] = (2, 3, 0.5, 9.0, 0)
    for sender in (2, 0):
        received = np.zeros((3, 3), np.bool_)
        received[sender, 1] = True
        judge_cases(t, FIRST, q, received, payload)
    assert (t.down[1, 0], t.down[1, 2]) == (1.0, 1.0)
    assert (t.first_down[1, 0], t.first_down[1, 2]) == (1.0, 0.0)
    for first_down, kept in ((0.0, True), (20.0, False)):
        s, t = _world(3, 3)
        cb = type(s.cb)(*(x[0] for x in s.cb))
        adopt_case(cb, 0, 1, 10.0, 0.5)
        t.origin[1, 0], t.finder[1, 0] = 2, 0
        s.cb.present[1, 0] = True
        t.down[1, 0], t.up[1, 2], t.first_up[1, 2] = 20.0, 20.0, 20.0  # 0 distrusted as sender
        t.first_down[1, 0] = first_down
        end(s, np.zeros(3, np.bool_), np.zeros(3), RULES, t, FIRST)
        assert bool(s.cb.present[1, 0]) == kept
