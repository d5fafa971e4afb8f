"""The CBR phases as the kernels run them: the per-case rules (RETRIEVE, REUSE, REVISE, RETAIN,
removal), receiving into TCB_others, and the end of the cycle (`cbr.cycle.end_episode`) on one
world's stores [N, O]."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import pytest

from dcbrl.cbr.case_base import (
    INSERTION_MAX,
    CaseBase,
    CaseStores,
    Touched,
    empty_stores,
    size,
    touch,
    touched_slots,
)
from dcbrl.cbr.cycle import TrustRules, end_episode
from dcbrl.cbr.reputation import OWN, TrustGate, empty_trust
from dcbrl.cbr.retain import adopt_case, forget_case
from dcbrl.cbr.retrieve import retrieve_case
from dcbrl.cbr.reuse import reuse_case
from dcbrl.cbr.share import collect_world
from dcbrl.comms.messages import CASE

RULES = TrustRules(trust_up=0.1, trust_down=0.2, trust_min=0.3, tv0=0.5)
NO_DEFENCE = TrustGate(False, 0.3)  # sender_trust "none"


def stores(n: int, o: int, cb: Sequence[tuple[int, int, int, float, float]] = ()
           ) -> CaseStores:
    """One world's stores of n agents and o observations (with their touched list), the CB
    holding (agent, obs, a, tv, er)."""
    s = empty_stores((n, o))
    for k, obs, act, tv, er in cb:
        s.cb.present[k, obs] = True
        s.cb.action[k, obs] = act
        s.cb.tv[k, obs] = tv
        s.cb.er[k, obs] = er
    return s


def agent(cb: CaseBase, k: int) -> CaseBase:
    return CaseBase(cb.present[k], cb.action[k], cb.tv[k], cb.er[k])


def end(s: CaseStores, outcome: np.ndarray, returns: np.ndarray, rules: TrustRules = RULES
        ) -> int:
    """`end_episode` on stores whose flags (used, TCB, TCB_others) the test set by hand: each
    flagged slot is listed as touched first, as every write of the step does (`touch`); a fresh
    sender trust (every case OWN) and no defence."""
    for n, o in np.argwhere(s.used | s.tcb.present | s.others.present):
        touch(s.touched, int(n), int(o))
    n_agents, n_slots = s.cb.present.shape
    return end_episode(s, outcome, returns, rules, empty_trust((), n_agents, n_slots),
                       NO_DEFENCE)


def test_retrieve_is_an_exact_match_on_the_observation() -> None:
    """RETRIEVE finds the agent's own case for exactly o, nothing for other o or other agents."""
    s = stores(2, 5, ((0, 3, 2, 0.5, 10.0),))
    assert retrieve_case(s.cb.present, 0, 3)
    assert not retrieve_case(s.cb.present, 1, 3)
    assert not retrieve_case(s.cb.present, 0, 2)


def test_reuse_marks_used_and_builds_the_case_message() -> None:
    """REUSE marks the case used, returns its action and writes <o, a, tv, er> in CASE's order."""
    s = stores(2, 5, ((0, 3, 2, 0.7, 42.0),))
    message = np.zeros((2, len(CASE.fields)))
    assert reuse_case(s.cb, s.used, 0, 3, message) == 2
    assert np.argwhere(s.used).tolist() == [[0, 3]]
    assert CASE.fields == ("observation", "action", "tv", "er")
    assert message[0].tolist() == pytest.approx([3, 2, 0.7, 42.0])
    assert message[1].tolist() == [0, 0, 0, 0]


@pytest.mark.parametrize(("er", "replaced"), [(49.0, False), (50.0, False), (51.0, True)])
def test_adopt_replaces_only_a_case_of_lower_er(er: float, replaced: bool) -> None:
    """A candidate replaces the stored case for its o only when its er is strictly higher; an
    empty slot always takes it; the adopted case gets tv0."""
    s = stores(1, 3, ((0, 1, 2, 0.9, 50.0),))
    cb = agent(s.cb, 0)
    assert adopt_case(cb, 0, 1, -5.0, 0.35) == 1  # an empty slot: the CB grows
    assert (cb.action[0], cb.tv[0], cb.er[0]) == (1, 0.35, -5.0)
    assert adopt_case(cb, 1, 3, er, 0.5) == 0  # a replacement does not grow the CB
    got = (cb.action[1], cb.tv[1], cb.er[1])
    assert got == ((3, 0.5, er) if replaced else (2, 0.9, 50.0))


def test_forget_removes_only_cases_strictly_below_trust_min() -> None:
    """tv < trust_min is deleted; tv = trust_min (also after float drift) stays."""
    drifted = 0.5 + 0.1 + 0.1 - 0.2 - 0.2  # 0.29999999999999993, exactly 0.3 on paper
    s = stores(1, 4, [(0, 0, 0, 0.3, 1.0), (0, 1, 0, drifted, 1.0), (0, 2, 0, 0.29, 1.0),
                      (0, 3, 0, 0.0, 1.0)])
    cb = agent(s.cb, 0)
    assert [forget_case(cb, o, 0.3) for o in range(4)] == [0, 0, 1, 1]
    assert cb.present.tolist() == [True, True, False, False]


# ---- the end of the cycle: SPEC 4 steps 5-8 ------------------------------------------------------
def outcome(n_agents: int, success: bool) -> np.ndarray:
    """Every agent's outcome the team's (outcome "team")."""
    return np.full(n_agents, success)


def test_revise_moves_trust_of_used_cases_by_outcome_and_clips() -> None:
    """Success: tv + 0.1 (at most 1), er = return; failure: tv - 0.2 (at least 0), er kept."""
    won = stores(1, 4, [(0, 0, 0, 0.5, 10.0), (0, 1, 0, 0.95, 10.0), (0, 2, 0, 0.5, 10.0)])
    won.used[0, [0, 1]] = True  # case 2 is stored but not used
    assert end(won, outcome(1, True), np.array([77.0]), RULES) == 0
    assert won.cb.tv[0, :3] == pytest.approx([0.6, 1.0, 0.5])
    assert won.cb.er[0, :3].tolist() == [77.0, 77.0, 10.0]
    lost = stores(1, 4, [(0, 0, 0, 0.6, 10.0), (0, 1, 0, 0.1, 10.0)])
    lost.used[0, [0, 1]] = True
    # 0.6 - 0.2 = 0.4 stays; max(0, 0.1 - 0.2) = 0 < trust_min: removed; er unchanged
    assert end(lost, outcome(1, False), np.array([-103.0]), RULES) == -1
    assert lost.cb.tv[0, :2] == pytest.approx([0.4, 0.0])
    assert lost.cb.present[0, :2].tolist() == [True, False]
    assert lost.cb.er[0, 0] == 10.0


def test_retain_stores_tcb_cases_only_after_success() -> None:
    """RETAIN: on success the TCB cases get er = their agent's return and tv0; on failure none."""
    for success, grown in ((True, 2), (False, 0)):
        s = stores(2, 3)
        s.tcb.present[0, 1], s.tcb.action[0, 1] = True, 2
        s.tcb.present[1, 2], s.tcb.action[1, 2] = True, 3
        assert end(s, outcome(2, success), np.array([95.0, 90.0]), RULES) == grown
        assert size(CaseBase(*(x[None] for x in s.cb))).tolist() == [grown]
        if success:
            assert (s.cb.action[0, 1], s.cb.er[0, 1], s.cb.tv[0, 1]) == (2, 95.0, 0.5)
            assert (s.cb.action[1, 2], s.cb.er[1, 2], s.cb.tv[1, 2]) == (3, 90.0, 0.5)
        assert not (s.tcb.present.any() or s.used.any() or s.others.present.any())


def test_received_cases_are_merged_with_tv0_after_a_success_only() -> None:
    """Step 7 (merge_shared = "on-success"): TCB_others cases enter the CB with tv0 and the
    sender's er after a success; after a failure they are discarded, like the TCB."""
    for success, grown in ((True, 1), (False, 0)):
        s = stores(1, 3)
        s.others.present[0, 2], s.others.action[0, 2], s.others.er[0, 2] = True, 1, 60.0
        assert end(s, outcome(1, success), np.array([-100.0]),
                           RULES._replace(tv0=0.35)) == grown
        if success:
            assert (s.cb.action[0, 2], s.cb.tv[0, 2], s.cb.er[0, 2]) == (1, 0.35, 60.0)
        assert not s.others.present.any()


def test_merge_always_merges_received_cases_after_a_failure_too() -> None:
    """merge_shared = "always" (the earlier rule): TCB_others is merged whatever the outcome."""
    s = stores(1, 3)
    s.others.present[0, 2], s.others.action[0, 2], s.others.er[0, 2] = True, 1, 60.0
    rules = RULES._replace(tv0=0.35, merge_always=True)
    assert end(s, outcome(1, False), np.array([-100.0]), rules) == 1
    assert (s.cb.action[0, 2], s.cb.tv[0, 2], s.cb.er[0, 2]) == (1, 0.35, 60.0)


def test_each_agent_learns_from_its_own_outcome() -> None:
    """The outcome is per agent (outcome "own", SPEC 6.6): agent 0 succeeded and retains its
    TCB case, agent 1 failed and retains nothing."""
    s = stores(2, 3)
    s.tcb.present[:, 1], s.tcb.action[:, 1] = True, 2
    assert end(s, np.array([True, False]), np.array([95.0, -5.0]), RULES) == 1
    assert s.cb.present[:, 1].tolist() == [True, False]


def test_a_used_case_revised_and_replaced_in_one_episode() -> None:
    """Steps in order on one slot: REVISE the used case, then a retained case of higher er
    replaces it with tv0."""
    s = stores(1, 2, ((0, 1, 0, 0.4, 10.0),))
    s.used[0, 1] = True
    s.tcb.present[0, 1], s.tcb.action[0, 1] = True, 3
    end(s, outcome(1, True), np.array([50.0]), RULES)
    # REVISE set er = 50 (tv 0.5); the TCB case's er 50 is not higher: the revised case stays
    assert (s.cb.action[0, 1], s.cb.er[0, 1]) == (0, 50.0)
    assert s.cb.tv[0, 1] == pytest.approx(0.5)


# ---- receiving -----------------------------------------------------------------------------------
def _deliver(s: CaseStores, n: int, sends: list[tuple[int, int, int, float]]) -> None:
    """(sender, receiver, a, er) cases, all for o = 2, into the receivers' TCB_others."""
    received = np.zeros((n, n), dtype=bool)
    payload = np.zeros((n, 4))
    for snd, r, act, er in sends:
        received[snd, r] = True
        payload[snd] = (2, act, 0.5, er)
    sender = np.full(s.others.present.shape, OWN, np.int16)  # (`reputation.SenderTrust`)
    collect_world(s.others, received, payload, sender, s.touched, sender.copy(),
                  TrustGate(False, 0.3))


def test_collect_keeps_the_higher_er_per_observation() -> None:
    """Two cases for one o (same step or not): TCB_others keeps the one with the higher er."""
    s = stores(3, 4)
    _deliver(s, 3, [(1, 0, 1, 40.0), (2, 0, 3, 70.0)])
    assert (s.others.action[0, 2], s.others.er[0, 2]) == (3, 70.0)
    _deliver(s, 3, [(1, 0, 2, 60.0)])  # lower than held: ignored
    assert (s.others.action[0, 2], s.others.er[0, 2]) == (3, 70.0)
    _deliver(s, 3, [(1, 0, 2, 80.0)])  # higher: replaces
    assert (s.others.action[0, 2], s.others.er[0, 2]) == (2, 80.0)
    assert np.argwhere(s.others.present).tolist() == [[0, 2]]


def test_collect_ties_keep_the_held_case_then_the_lowest_sender() -> None:
    """Equal er: the case already held stays; in one step, the lower sender index wins."""
    s = stores(3, 4)
    _deliver(s, 3, [(2, 0, 3, 50.0), (1, 0, 1, 50.0)])
    assert s.others.action[0, 2] == 1
    _deliver(s, 3, [(2, 0, 3, 50.0)])
    assert s.others.action[0, 2] == 1


def test_collect_goes_to_each_receiver_that_got_it() -> None:
    """A case goes to each receiver that got it, never to the sender."""
    s = stores(3, 4)
    _deliver(s, 3, [(0, 1, 1, 10.0), (0, 2, 1, 10.0)])
    assert np.argwhere(s.others.present).tolist() == [[1, 2], [2, 2]]
    assert s.touched is not None  # and listed for the episode's end
    assert np.argwhere(s.touched.listed).tolist() == [[1, 2], [2, 2]]


# ---- the touched list: the episode's end visits the touched slots only ---------------------------
def test_touched_list_gives_the_full_scans_result() -> None:
    """Random episodes of marks through `touch` (used, TCB, TCB_others): end_episode over the
    touched list leaves the same CB and change as over every slot, and empties the list."""
    rng = np.random.default_rng(5)
    listed, scanned = empty_stores((3, 40)), empty_stores((3, 40))
    trusts = [empty_trust((), 3, 40) for _ in range(2)]
    for episode in range(30):
        for _ in range(25):
            n, o, kind = int(rng.integers(3)), int(rng.integers(40)), int(rng.integers(3))
            a, er = int(rng.integers(4)), float(rng.normal(50, 20))
            touch(listed.touched, n, o)
            for s in (listed, scanned):
                if kind == 0 and s.cb.present[n, o]:
                    s.used[n, o] = True
                elif kind == 1:
                    s.tcb.present[n, o], s.tcb.action[n, o] = True, a
                else:
                    s.others.present[n, o], s.others.action[n, o] = True, a
                    s.others.er[n, o] = er
        won = rng.random(3) < 0.6
        returns = rng.normal(50, 30, 3)
        for n in range(3):  # the scan: every slot listed
            for o in range(40):
                touch(scanned.touched, n, o)
        changes = [end_episode(s, won, returns, RULES, t, NO_DEFENCE)
                   for s, t in zip((listed, scanned), trusts, strict=True)]
        assert changes[0] == changes[1], episode
        for x, y in zip(listed.cb, scanned.cb, strict=True):
            np.testing.assert_array_equal(x, y)
        assert listed.touched is not None
        assert listed.touched.filled.sum() == 0 and not listed.touched.listed.any()
    assert scanned.cb.present.sum() > 5  # the episodes did build a CB


@pytest.mark.parametrize("k", [0, 1, 2, 7, INSERTION_MAX, INSERTION_MAX + 1, 150])
def test_touched_slots_come_sorted_and_the_list_emptied(k: int) -> None:
    """Whatever order the episode touched them in, agent n's slots come back in increasing
    order (by insertion up to INSERTION_MAX, then by quicksort), the list empty, the other
    agent's list untouched."""
    rng = np.random.default_rng(k)
    n_slots = 200
    touched = Touched(np.zeros((2, n_slots), np.int32), np.zeros(2, np.int64),
                      np.zeros((2, n_slots), np.bool_))
    order = rng.permutation(n_slots)[:k]
    for o in [*order, *order[: k // 2]]:  # touched again: listed once
        touch(touched, 1, int(o))
    touch(touched, 0, 5)
    out = touched_slots(touched, 1)
    assert out.dtype == np.int64 and list(out) == sorted(int(o) for o in order)
    assert touched.filled[1] == 0 and not touched.listed[1].any()
    assert touched.filled[0] == 1 and touched.listed[0, 5]
