"""The CBR phases as functions on case arrays [W, N, O]: RETRIEVE, REUSE, REVISE, RETAIN, share."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dcbrl.cbr.case_base import Cases
from dcbrl.cbr.retain import adopt, forget, merge_shared, retain
from dcbrl.cbr.retrieve import retrieve
from dcbrl.cbr.reuse import reuse
from dcbrl.cbr.revise import revise
from dcbrl.cbr.share import collect
from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import CASE


def cases(w: int, n: int, o: int, entries: list[tuple[int, int, int, int, float, float]]
          ) -> Cases:
    """A store holding (world, agent, obs, action, tv, er) entries."""
    c = Cases.empty(w, n, o)
    for b, k, obs, act, tv, er in entries:
        c.present[b, k, obs] = True
        c.action[b, k, obs] = act
        c.tv[b, k, obs] = tv
        c.er[b, k, obs] = er
    return c


def test_retrieve_is_an_exact_match_on_the_observation() -> None:
    """RETRIEVE finds the agent's own case for exactly o, nothing for other o or other agents."""
    cb = cases(2, 2, 5, [(0, 0, 3, 2, 0.5, 10.0), (1, 1, 1, 3, 0.5, 10.0)])
    found, action = retrieve(cb, np.array([[3, 3], [1, 1]]))
    assert found.tolist() == [[True, False], [False, True]]
    assert action[0, 0] == 2 and action[1, 1] == 3
    found, _ = retrieve(cb, np.array([[2, 4], [0, 2]]))
    assert not found.any()


def test_reuse_marks_used_and_builds_the_case_message() -> None:
    """REUSE marks only the reusing agents' cases and returns <o, a, tv, er> in CASE's order."""
    cb = cases(1, 2, 5, [(0, 0, 3, 2, 0.7, 42.0), (0, 1, 4, 1, 0.6, 12.0)])
    used = np.zeros((1, 2, 5), dtype=bool)
    payload = reuse(cb, used, np.array([[3, 4]]), np.array([[True, False]]))
    assert np.argwhere(used).tolist() == [[0, 0, 3]]
    assert CASE.fields == ("observation", "action", "tv", "er")
    assert payload.shape == (1, 2, len(CASE.fields))
    assert payload[0, 0].tolist() == pytest.approx([3, 2, 0.7, 42.0])


def test_revise_moves_trust_of_used_cases_by_outcome_and_clips() -> None:
    """Success: tv + 0.1 (at most 1), er = return; failure: tv - 0.2 (at least 0), er kept."""
    cb = cases(2, 1, 4, [
        (0, 0, 0, 0, 0.5, 10.0), (0, 0, 1, 0, 0.95, 10.0), (0, 0, 2, 0, 0.5, 10.0),
        (1, 0, 0, 0, 0.5, 10.0), (1, 0, 1, 0, 0.1, 10.0),
    ])
    used = np.zeros((2, 1, 4), dtype=bool)
    used[0, 0, [0, 1]] = True  # world 0's case 2 is stored but not used
    used[1, 0, [0, 1]] = True
    revise(cb, used, np.array([True, False]), np.array([[77.0], [-103.0]]), 0.1, 0.2)
    # world 0 (success): 0.5 + 0.1 = 0.6; min(1, 0.95 + 0.1) = 1; unused stays 0.5
    assert cb.tv[0, 0, :3] == pytest.approx([0.6, 1.0, 0.5])
    assert cb.er[0, 0, :3].tolist() == [77.0, 77.0, 10.0]
    # world 1 (failure): 0.5 - 0.2 = 0.3; max(0, 0.1 - 0.2) = 0; er unchanged
    assert cb.tv[1, 0, :2] == pytest.approx([0.3, 0.0])
    assert cb.er[1, 0, :2].tolist() == [10.0, 10.0]


def test_retain_stores_tcb_cases_only_after_success() -> None:
    """RETAIN: on success TCB cases get er = their agent's return, tv 0.5; on failure none."""
    cb = Cases.empty(2, 2, 3)
    tcb = cases(2, 2, 3, [(0, 0, 1, 2, 0.5, math.nan), (0, 1, 2, 3, 0.5, math.nan),
                          (1, 0, 1, 1, 0.5, math.nan)])
    retain(cb, tcb, np.array([True, False]), np.array([[95.0, 90.0], [50.0, 50.0]]))
    assert np.argwhere(cb.present).tolist() == [[0, 0, 1], [0, 1, 2]]
    assert (cb.action[0, 0, 1], cb.er[0, 0, 1], cb.tv[0, 0, 1]) == (2, 95.0, 0.5)
    assert (cb.action[0, 1, 2], cb.er[0, 1, 2], cb.tv[0, 1, 2]) == (3, 90.0, 0.5)


@pytest.mark.parametrize(("er", "replaced"), [(49.0, False), (50.0, False), (51.0, True)])
def test_adopt_replaces_only_a_case_of_lower_er(er: float, replaced: bool) -> None:
    """A candidate replaces the stored case for its o only when its er is strictly higher."""
    cb = cases(1, 1, 3, [(0, 0, 1, 2, 0.9, 50.0)])
    adopt(cb, cases(1, 1, 3, [(0, 0, 1, 3, 0.2, er), (0, 0, 0, 1, 0.2, -5.0)]))
    assert cb.present[0, 0].tolist() == [True, True, False]  # an empty slot always takes it
    assert (cb.action[0, 0, 0], cb.tv[0, 0, 0], cb.er[0, 0, 0]) == (1, 0.5, -5.0)
    got = (cb.action[0, 0, 1], cb.tv[0, 0, 1], cb.er[0, 0, 1])
    assert got == ((3, 0.5, er) if replaced else (2, 0.9, 50.0))


def test_merge_shared_resets_trust_to_initial() -> None:
    """Received cases enter with tv 0.5 whatever trust the sender had (or tv0 if given)."""
    cb = Cases.empty(1, 1, 3)
    others = cases(1, 1, 3, [(0, 0, 2, 1, 1.0, 60.0)])
    merge_shared(cb, others)
    assert (cb.action[0, 0, 2], cb.tv[0, 0, 2], cb.er[0, 0, 2]) == (1, 0.5, 60.0)
    cb = Cases.empty(1, 1, 3)
    merge_shared(cb, others, tv0=0.35)
    assert cb.tv[0, 0, 2] == 0.35


def test_forget_removes_only_cases_strictly_below_trust_min() -> None:
    """tv < trust_min is deleted; tv = trust_min (also after float drift) stays."""
    drifted = 0.5 + 0.1 + 0.1 - 0.2 - 0.2  # 0.29999999999999993, exactly 0.3 on paper
    cb = cases(1, 1, 4, [(0, 0, 0, 0, 0.3, 1.0), (0, 0, 1, 0, drifted, 1.0),
                         (0, 0, 2, 0, 0.29, 1.0), (0, 0, 3, 0, 0.0, 1.0)])
    forget(cb, 0.3)
    assert cb.present[0, 0].tolist() == [True, True, False, False]


def _delivery(n: int, sends: list[tuple[int, int, int, int, float]], w: int = 1) -> Delivery:
    """(world, sender, receiver, a, er) cases, all for o = 2."""
    received = np.zeros((w, n, n), dtype=bool)
    payload = np.zeros((w, n, 4))
    for b, s, r, act, er in sends:
        received[b, s, r] = True
        payload[b, s] = (2, act, 0.5, er)
    return Delivery(received, payload)


def test_collect_keeps_the_higher_er_per_observation() -> None:
    """Two cases for one o (same step or not): TCB_others keeps the one with the higher er."""
    others = Cases.empty(1, 3, 4)
    collect(others, _delivery(3, [(0, 1, 0, 1, 40.0), (0, 2, 0, 3, 70.0)]))
    assert (others.action[0, 0, 2], others.er[0, 0, 2]) == (3, 70.0)
    collect(others, _delivery(3, [(0, 1, 0, 2, 60.0)]))  # lower than held: ignored
    assert (others.action[0, 0, 2], others.er[0, 0, 2]) == (3, 70.0)
    collect(others, _delivery(3, [(0, 1, 0, 2, 80.0)]))  # higher: replaces
    assert (others.action[0, 0, 2], others.er[0, 0, 2]) == (2, 80.0)
    assert np.argwhere(others.present).tolist() == [[0, 0, 2]]


def test_collect_ties_keep_the_held_case_then_the_lowest_sender() -> None:
    """Equal er: the case already held stays; in one step, the lower sender index wins."""
    others = Cases.empty(1, 3, 4)
    collect(others, _delivery(3, [(0, 2, 0, 3, 50.0), (0, 1, 0, 1, 50.0)]))
    assert others.action[0, 0, 2] == 1
    collect(others, _delivery(3, [(0, 2, 0, 3, 50.0)]))
    assert others.action[0, 0, 2] == 1


def test_collect_keeps_receivers_and_worlds_apart() -> None:
    """A case goes to each receiver that got it, in its own world only."""
    others = Cases.empty(2, 3, 4)
    collect(others, _delivery(3, [(0, 0, 1, 1, 10.0), (0, 0, 2, 1, 10.0), (1, 2, 0, 3, 5.0)],
                              w=2))
    assert np.argwhere(others.present).tolist() == [[0, 1, 2], [0, 2, 2], [1, 0, 2]]
    assert others.action[1, 0, 2] == 3


def test_take_put_clear_and_size() -> None:
    """Stores of chosen worlds are copied out, written back, emptied; size counts the team."""
    c = cases(3, 2, 4, [(0, 0, 1, 2, 0.8, 5.0), (1, 1, 3, 1, 0.6, 7.0), (1, 0, 0, 0, 0.5, 1.0)])
    assert c.size().tolist() == [1, 2, 0]
    part = c.take(np.array([1]))
    part.tv[0, 1, 3] = 0.9
    assert c.tv[1, 1, 3] == 0.6  # a copy
    c.put(np.array([1]), part)
    assert c.tv[1, 1, 3] == 0.9
    c.clear(np.array([0]))
    assert c.size().tolist() == [0, 2, 0]
