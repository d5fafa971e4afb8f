"""Fault models (SPEC 6.4): what each faulty sender puts on the link, and what it leaves alone."""

from __future__ import annotations

import numpy as np
import pytest

from dcbrl.comms.config import ChannelConfig
from dcbrl.comms.faults import (
    INFLATE,
    KINDS,
    corrupt_world,
    fault_table,
    opposite,
    silence_hazards,
)
from dcbrl.comms.messages import FORGED
from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import make_params


def _messages() -> tuple[np.ndarray, np.ndarray]:
    """Four senders' cases <o, a, tv, er>: agent 3 does not send."""
    send = np.array([True, True, True, False])
    message = np.array([[5.0, 0, 0.5, 80.0], [6.0, 2, 0.5, 90.0], [7.0, 4, 0.5, 70.0],
                        [8.0, 1, 0.5, 60.0]])
    return send, message


def test_a_silent_agent_sends_no_hazard_and_the_others_do() -> None:
    """SPEC 6.3 "learned": silent from its start episode; the other kinds report hazards."""
    table = fault_table(4, [((0,), "silent", 0), ((1,), "inverted", 0), ((2,), "silent", 10)])
    for episode, expect in ((0, [False, True, True, True]), (10, [False, True, False, True])):
        hazard_send = np.ones(4, np.bool_)
        silence_hazards(table, episode, hazard_send)
        assert hazard_send.tolist() == expect


def test_opposite_moves() -> None:
    assert [opposite(a) for a in range(5)] == [1, 0, 3, 2, 4]


@pytest.mark.parametrize("cases", [True, False])
def test_each_kind_sends_what_it_should(cases: bool) -> None:
    rng = np.random.default_rng(7)
    for kind in KINDS[1:]:
        send, message = _messages()
        if not cases:
            message = message[:, :3].copy()  # Q-entries (o, a, Q)
        before = message.copy()
        table = fault_table(4, [((0, 1, 3), kind, 0)])
        corrupt_world(table, 0, cases, send, message, 4, rng)
        # agent 2 is honest: unchanged; agent 3 sends nothing: unchanged
        assert send[2] and not send[3]
        np.testing.assert_array_equal(message[2:], before[2:])
        if kind == "silent":
            assert not send[0] and not send[1]
            continue
        assert send[0] and send[1]
        np.testing.assert_array_equal(message[:, 0], before[:, 0])  # the observation stays
        if kind == "inverted":
            assert message[0, 1] == 1.0 and message[1, 1] == 3.0  # up -> down, left -> right
        if kind == "inflated":
            f = 3 if cases else 2
            np.testing.assert_array_equal(message[:2, f], before[:2, f] + INFLATE)
            np.testing.assert_array_equal(message[:2, 1], before[:2, 1])
        if kind == "random-cases":
            assert set(message[:2, 1]) <= {0.0, 1.0, 2.0, 3.0}


def test_random_cases_draws_from_its_stream() -> None:
    send, message = _messages()
    corrupt_world(fault_table(4, [((0, 1), "random-cases", 0)]), 0, True, send, message, 4,
                  np.random.default_rng(3))
    expected = np.random.default_rng(3).random(2)
    assert list(message[:2, 1]) == [float(int(u * 4)) for u in expected]


def test_a_sleeper_is_honest_before_its_start() -> None:
    send, message = _messages()
    before = message.copy()
    table = fault_table(4, [((0,), "silent", 10), ((1,), "inverted", 10)])
    corrupt_world(table, 9, True, send, message, 4, np.random.default_rng(0))
    assert send[0] and send[1]
    np.testing.assert_array_equal(message, before)
    corrupt_world(table, 10, True, send, message, 4, np.random.default_rng(0))
    assert not send[0] and message[1, 1] == 3.0


@pytest.fixture(scope="module")
def paper():
    return load_scenario("paper")


def _state(result):
    return result.learner.state()


@pytest.mark.parametrize("algorithm", ["dcbrl", "ma-ql"])
def test_a_faulty_agent_learns_as_an_honest_one(paper, algorithm: str) -> None:
    """With every message lost (drop = 1), an agent's own Q and CB are the same honest or lying."""
    lost = ChannelConfig(drop=1.0)
    params = make_params(algorithm, {})
    honest = train(paper, algorithm, params, [0, 1], 300, lost)
    for kind in KINDS[1:]:
        lying = train(paper, algorithm, params, [0, 1], 300, lost, faults=[((0, 1), kind, 0)])
        for name, arr in _state(honest).items():
            np.testing.assert_array_equal(_state(lying)[name], arr, err_msg=f"{kind}: {name}")
        np.testing.assert_array_equal(lying.records.success, honest.records.success)
        if kind == "silent":
            assert lying.records.messages.sum() == 0 < honest.records.messages.sum()
        else:
            np.testing.assert_array_equal(lying.records.messages, honest.records.messages)


def test_faults_change_what_arrives_and_are_deterministic(paper) -> None:
    params = make_params("dcbrl", {})
    faults = [((1,), "random-cases", 100)]
    a = train(paper, "dcbrl", params, [4, 5], 600, faults=faults)
    b = train(paper, "dcbrl", params, [4, 5], 600, faults=faults)
    for name, arr in _state(a).items():
        np.testing.assert_array_equal(_state(b)[name], arr)
    np.testing.assert_array_equal(a.records.success, b.records.success)
    honest = train(paper, "dcbrl", params, [4, 5], 600)
    # the sleeper is honest for its first 100 episodes: the records agree until then
    np.testing.assert_array_equal(a.records.success[:, :100], honest.records.success[:, :100])
    # and its lies reach its teammate's case base
    assert any(not np.array_equal(_state(a)[k], _state(honest)[k]) for k in _state(a))


@pytest.mark.parametrize("algorithm", ["dcbrl", "ma-ql"])
def test_greedy_evaluation_leaves_a_faulty_run_unchanged(paper, algorithm: str) -> None:
    """Evaluation episodes (SPEC 6.1) send nothing, so they draw nothing from the "faults"
    stream: training with faults gives the same records and team with evaluation on or off."""
    params = make_params(algorithm, {"sender_trust": "beta"} if algorithm == "dcbrl" else {})
    faults = [((0,), "random-cases", 0), ((1,), "inverted", 50)]
    off = train(paper, algorithm, params, [2, 3], 250, faults=faults)
    on = train(paper, algorithm, params, [2, 3], 250, faults=faults,
               evaluation=EvalSchedule(every=50, episodes=3))
    assert on.evaluations is not None and on.evaluations.success.shape == (2, 15)
    for name in ("success", "team_return", "steps", "messages", "cb_size"):
        np.testing.assert_array_equal(getattr(on.records, name), getattr(off.records, name))
    for name, arr in _state(off).items():
        np.testing.assert_array_equal(_state(on)[name], arr)
    for on_arr, off_arr in zip(on.learner.team.trust, off.learner.team.trust, strict=True):
        np.testing.assert_array_equal(on_arr, off_arr)  # the reputations too


def test_silent_agents_send_no_hazards_in_training(paper) -> None:
    """Safety "learned" (SPEC 6.3): hazards are messages too, so a silent team sends none."""
    params = make_params("ma-ql", {"safety": "learned", "share": False})
    honest = train(paper, "ma-ql", params, [0], 200)
    silent = train(paper, "ma-ql", params, [0], 200, faults=[((0, 1), "silent", 0)])
    assert honest.records.messages.sum() > 0 and silent.records.hits.sum() > 0
    assert silent.records.messages.sum() == 0
    # each agent still masks the hazards it hit itself
    assert (silent.learner.team.hazard >= 0).any()


def test_beta_bound_runs_are_deterministic(paper) -> None:
    params = make_params("dcbrl", {"sender_trust": "beta-bound"})
    faults = [((0,), "inverted", 0)]
    a = train(paper, "dcbrl", params, [1, 2], 300, faults=faults)
    b = train(paper, "dcbrl", params, [1, 2], 300, faults=faults)
    np.testing.assert_array_equal(a.records.success, b.records.success)
    for x, y in zip(a.learner.team.trust, b.learner.team.trust, strict=True):
        np.testing.assert_array_equal(x, y)


def _finder_messages() -> tuple[np.ndarray, np.ndarray]:
    """`_messages` as "beta-finder" cases: a fifth field, the finder (here agent 2 for all)."""
    send, message = _messages()
    return send, np.hstack([message, np.full((4, 1), 2.0)])


def test_a_liar_names_itself_as_the_finder_by_default() -> None:
    """SPEC 6.4 "beta-finder": liars 0 and 1 name themselves in the finder field (its last);
    the honest agent 2 and the silent 3 leave it; without the field nothing else changes."""
    send, message = _finder_messages()
    table = fault_table(4, [((0,), "inverted", 0), ((1,), "inflated", 0), ((3,), "silent", 0)],
                        finder_field=4)
    corrupt_world(table, 0, True, send, message, 4, np.random.default_rng(0))
    assert list(message[:, 4]) == [0.0, 1.0, 2.0, 2.0]
    send, plain = _messages()
    before = plain.copy()
    corrupt_world(fault_table(4, [((2,), "inflated", 0)]), 0, True, send, plain, 4,
                  np.random.default_rng(0))
    np.testing.assert_array_equal(plain[:2], before[:2])  # no finder field: o, a, tv, er only


def test_a_framing_liar_names_a_random_honest_teammate() -> None:
    """A fault's finder "honest": liars 0 and 1 name one of the honest agents 2, 3 (uniformly,
    from the faults stream after the kind's draw); a sleeper names the true finder before its
    start; a group without it names itself, whatever another group does."""
    named = set()
    for seed in range(40):
        send, message = _finder_messages()
        message[:, 4] = 9.0
        table = fault_table(4, [((0, 1), "random-cases", 0, "honest")], finder_field=4)
        corrupt_world(table, 0, True, send, message, 4, np.random.default_rng(seed))
        named |= set(message[:2, 4].tolist())
        assert message[2, 4] == 9.0
    assert named == {2.0, 3.0}
    send, message = _finder_messages()
    table = fault_table(4, [((0,), "inverted", 5, "honest")], finder_field=4)
    corrupt_world(table, 4, True, send, message, 4, np.random.default_rng(0))
    assert message[0, 4] == 2.0
    send, message = _finder_messages()
    table = fault_table(4, [((0,), "inverted", 0, "honest"), ((1,), "inverted", 0)],
                        finder_field=4)
    corrupt_world(table, 0, True, send, message, 4, np.random.default_rng(0))
    assert message[0, 4] in (2.0, 3.0) and message[1, 4] == 1.0
    with pytest.raises(ValueError, match="unknown finder 'other'"):
        fault_table(4, [((0,), "inverted", 0, "other")], finder_field=4)


def test_a_signed_finder_cannot_be_forged() -> None:
    """"beta-finder-signed": a liar that names an honest teammate writes a finder that fails
    verification (FORGED), one that names itself signs as itself; the framing draw is made
    either way (the same faults stream as unsigned), honest senders are untouched."""
    for seed in range(10):
        send, message = _finder_messages()
        table = fault_table(4, [((0,), "inverted", 0, "honest")], finder_field=4, signed=True)
        corrupt_world(table, 0, True, send, message, 4, np.random.default_rng(seed))
        assert message[0, 4] == FORGED and message[1:3, 4].tolist() == [2.0, 2.0]
        send, plain = _finder_messages()
        unsigned = fault_table(4, [((0,), "inverted", 0, "honest")], finder_field=4)
        rng = np.random.default_rng(seed)
        corrupt_world(unsigned, 0, True, send, plain, 4, rng)
        assert plain[0, 4] in (1.0, 2.0, 3.0)
        np.testing.assert_array_equal(plain[:, :4], message[:, :4])
    send, message = _finder_messages()
    table = fault_table(4, [((0,), "random-cases", 0)], finder_field=4, signed=True)
    corrupt_world(table, 0, True, send, message, 4, np.random.default_rng(0))
    assert message[0, 4] == 0.0


def test_framing_liars_are_dropped_when_the_finder_signs(paper) -> None:
    """"beta-finder-signed" in training: every message a framing liar corrupts fails
    verification, so the honest agent's case base holds no case merged from the liar, and the
    liar's sends still cost bytes; a liar that signs as itself does reach its teammate."""
    assert paper.n_agents == 2
    params = make_params("dcbrl", {"sender_trust": "beta-finder-signed",
                                   "merge_shared": "always"})
    liars = [((0,), "inverted", 0)]
    framing = train(paper, "dcbrl", params, [0, 1], 300, faults=[((0,), "inverted", 0, "honest")])
    origin = framing.learner.team.trust.origin  # [B, N, O]: the sender of each CB case
    assert not (origin[:, 1] == 0).any()
    owning = train(paper, "dcbrl", params, [0, 1], 300, faults=liars)
    assert (owning.learner.team.trust.origin[:, 1] == 0).any()
    # a liar that signs as itself is what beta-finder-first's self-naming liar is: the same
    # run, the signature's bytes aside
    first = train(paper, "dcbrl", make_params("dcbrl", {"sender_trust": "beta-finder-first",
                                                        "merge_shared": "always"}),
                  [0, 1], 300, faults=liars)
    for name, arr in _state(first).items():
        np.testing.assert_array_equal(_state(owning)[name], arr, err_msg=name)
    np.testing.assert_array_equal(owning.records.messages, first.records.messages)
    np.testing.assert_array_equal(owning.records.bytes * 14,
                                  first.records.bytes * 78)
    assert framing.learner.message.size_bytes == 13 + 1 + 64
    assert framing.records.messages.sum() > 0
