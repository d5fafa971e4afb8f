"""Issue 11's learning rules: sharing scope (SPEC 2), merge after success (SPEC 4 step 7),
exploration schedule (SPEC 6.2), outcome (SPEC 6.6), safe action selection (SPEC 6.3) and
greedy evaluation (SPEC 6.1), each against what the SPEC says must happen."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dcbrl.comms.channel import Channel, scope_peers
from dcbrl.comms.config import ChannelConfig
from dcbrl.comms.messages import HAZARD
from dcbrl.envs.scenario import Scenario, ScenarioError, load_scenario, parse_scenario
from dcbrl.experiments.loop import train
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import ALGORITHMS, make_learner, make_params
from dcbrl.learners.base import learn_params
from dcbrl.learners.step import exploration
from dcbrl.streams import world_generators

#: 7 x 7, 3 agents, 3 separate targets (no two agents share a target).
SEPARATE: dict[str, Any] = {
    "name": "separate", "width": 7, "height": 7, "max_steps": 60,
    "agents": [{"start": [0, 0], "target": [6, 0]}, {"start": [0, 3], "target": [6, 3]},
               {"start": [0, 6], "target": [6, 6]}],
    "phases": [{"episodes": 60, "obstacles": [[3, 1], [3, 3], [3, 5]]}],
}


def separate(**changes: Any) -> Scenario:
    return parse_scenario({**SEPARATE, **changes})


# ---- SPEC 2: sharing scope ----------------------------------------------------------------------
def test_scope_peers_are_the_agents_with_the_same_target_never_oneself() -> None:
    peers = scope_peers(np.array([4, 9, 4]), 3)
    assert peers.tolist() == [[False, False, True], [False, False, False], [True, False, False]]
    assert scope_peers(None, 2).tolist() == [[False, True], [True, False]]


def test_an_agent_with_no_teammate_in_scope_sends_nothing() -> None:
    """Agent 1 has no peer: its broadcast is not counted and reaches nobody."""
    link = Channel(HAZARD, 3, ChannelConfig(), world_generators([0], "channel"),
                   peers=scope_peers(np.array([4, 9, 4]), 3))
    link.send(np.array([[True, True, True]]), np.zeros((1, 3, 2)))
    got = link.deliver()
    assert link.messages.tolist() == [2]
    assert got.received[0].tolist() == [[False, False, True], [False, False, False],
                                        [True, False, False]]


@pytest.mark.parametrize("algorithm", list(ALGORITHMS))
def test_with_separate_targets_same_target_scope_sends_nothing_and_all_does(
        algorithm: str) -> None:
    """Three agents, three targets: under "same-target" nobody has a peer (0 messages); "all"
    is the earlier rule and sends. (DCBRL learns from its own outcome here, so that it has
    cases to reuse and send.)"""
    sc = separate()
    own = {"outcome": "own"} if algorithm == "dcbrl" else {}
    scoped = train(sc, algorithm, make_params(algorithm, own), [1], 300)
    everyone = train(sc, algorithm, make_params(algorithm, {**own, "share_scope": "all"}), [1],
                     300)
    assert scoped.records.messages.sum() == 0 and scoped.records.bytes.sum() == 0
    assert everyone.records.messages.sum() > 0


def test_team_targets_share_with_every_agent() -> None:
    """With targets = "team" every agent pursues every target cell: scope "all"."""
    sc = separate(options={"targets": "team"})
    a = train(sc, "ma-ql", make_params("ma-ql", {}), [2], 20)
    b = train(sc, "ma-ql", make_params("ma-ql", {"share_scope": "all"}), [2], 20)
    assert a.records.messages.sum() > 0
    np.testing.assert_array_equal(a.records.team_return, b.records.team_return)


# ---- SPEC 6.2: exploration schedule -------------------------------------------------------------
def test_epsilon_decays_to_its_floor() -> None:
    p = learn_params(ALGORITHMS_CODE["ma-ql"], make_params(
        "ma-ql", {"epsilon": 0.5, "epsilon_decay": 0.9, "epsilon_min": 0.1}))
    assert exploration(p, 0) == pytest.approx(0.5)
    assert exploration(p, 3) == pytest.approx(0.5 * 0.9**3)
    assert exploration(p, 100) == pytest.approx(0.1)
    constant = learn_params(ALGORITHMS_CODE["ma-ql"], make_params("ma-ql", {"epsilon": 0.3}))
    assert exploration(constant, 1000) == 0.3


def test_a_decayed_epsilon_explores_less() -> None:
    """With epsilon 1 decaying fast, late episodes follow the greedy policy: on the paper map
    fewer steps than with epsilon 1 constant."""
    sc = load_scenario("paper")
    fast = train(sc, "ma-ql", make_params("ma-ql", {"epsilon": 1.0, "epsilon_decay": 0.9}),
                 [0], 300)
    flat = train(sc, "ma-ql", make_params("ma-ql", {"epsilon": 1.0}), [0], 300)
    assert fast.records.success[0, -100:].mean() > flat.records.success[0, -100:].mean()


# ---- SPEC 6.6: whose outcome ------------------------------------------------------------------
def test_own_outcome_retains_the_cases_of_an_agent_that_reached_its_target() -> None:
    """Agent 0 reached its target, agent 1 did not (team failure, no hit): under "own" agent 0
    retains its TCB case, under "team" nobody does."""
    for outcome, expected in (("own", [True, False]), ("team", [False, False])):
        d = make_learner("dcbrl", make_params("dcbrl", {"outcome": outcome}), 2, 5, 4,
                         world_generators([0], "learner"))
        obs = np.array([[1, 2]])
        d.act(obs, np.ones((1, 2), bool))
        d.end_episodes(np.array([0]), np.array([False]), np.array([[95.0, -60.0]]),
                       np.array([[True, False]]), np.array([False]))
        assert d.state()["cb_present"][0, :, :].any(axis=1).tolist() == expected


# ---- SPEC 6.3: safe action selection ------------------------------------------------------------
@st.composite
def small_scenarios(draw: st.DrawFn) -> Scenario:
    w, h = draw(st.integers(3, 5)), draw(st.integers(3, 5))
    cells = [(r, c) for r in range(h) for c in range(w)]
    n = draw(st.integers(1, 3))
    picks = draw(st.lists(st.sampled_from(cells), min_size=2 * n, max_size=2 * n, unique=True))
    phases = []
    for _ in range(draw(st.integers(1, 2))):
        free = [c for c in cells if c not in picks]
        obst = draw(st.lists(st.sampled_from(free), max_size=min(4, len(free)), unique=True))
        phases.append({"episodes": 15, "obstacles": [list(c) for c in obst]})
    data = {"name": "random", "width": w, "height": h, "max_steps": 30,
            "agents": [{"start": list(picks[2 * i]), "target": list(picks[2 * i + 1])}
                       for i in range(n)], "phases": phases}
    try:
        return parse_scenario(data)
    except ScenarioError:
        assume(False)
        raise


@settings(max_examples=12, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(small_scenarios(), st.sampled_from(list(ALGORITHMS)), st.integers(0, 1000))
def test_with_sensed_safety_no_agent_ever_hits_an_obstacle(
        sc: Scenario, algorithm: str, seed: int) -> None:
    res = train(sc, algorithm, make_params(algorithm, {"safety": "sensed", "epsilon": 0.5}),
                [seed])
    assert res.records.hits.sum() == 0
    unsafe = train(sc, algorithm, make_params(algorithm, {"epsilon": 0.5}), [seed])
    assert unsafe.records.interventions.sum() == 0  # no mask, nothing changed


def test_hits_are_counted_and_only_failed_episodes_have_them() -> None:
    """Without safety the team hits obstacles; an episode with a hit is a failure, and with
    "sensed" the mask intervenes instead."""
    r = train(load_scenario("paper"), "ma-ql", make_params("ma-ql", {}), [0], 200).records
    assert r.hits.sum() > 0
    assert not (r.success & (r.hits > 0)).any()
    safe = train(load_scenario("paper"), "ma-ql", make_params("ma-ql", {"safety": "sensed"}),
                 [0], 200).records
    assert safe.hits.sum() == 0 and safe.interventions.sum() > 0


def _hit_and_share(team: Any) -> Channel:
    """Agent 0 hits at (o=3, a=1) (agent 1 moves at o=0); its new hazard goes over a HAZARD
    link to the team, which takes it in. Returns the link (its counts)."""
    both = np.ones((1, 2), bool)
    obs, actions = np.array([[3, 0]]), np.array([[1, 2]])
    team.learn(obs, actions, np.array([[-100.0, -1.0]]), obs, both, both,
               np.array([[True, False]]))
    link = Channel(HAZARD, 2, ChannelConfig(), world_generators([3], "channel"))
    new = team.hazards()
    assert new.mask.tolist() == [[True, False]]
    link.send(new.mask, new.payload)
    team.receive_hazards(link.deliver())
    return link


def test_a_learned_hazard_is_masked_shared_as_a_counted_message_and_forgotten() -> None:
    """Agent 0 hits at (o=3, a=1): from then on neither agent 0 nor, after the HAZARD message,
    agent 1 chooses action 1 at o = 3 (epsilon 1: uniform among allowed); hazard_ttl = 4
    episodes later the pair is allowed again."""
    p = make_params("ma-ql", {"safety": "learned", "hazard_ttl": 4, "epsilon": 1.0,
                              "share": False})
    team = make_learner("ma-ql", p, 2, 5, 4, world_generators([3], "learner"))
    link = _hit_and_share(team)
    assert link.messages.tolist() == [1] and link.bytes.tolist() == [HAZARD.size_bytes]
    both = np.ones((1, 2), bool)
    at3 = np.array([[3, 3]])

    def chosen(steps: int) -> set[int]:
        return {int(a) for _ in range(steps) for a in team.act(at3, both)[0]}

    assert chosen(200) == {0, 2, 3}
    assert team.interventions()[0] > 0
    for _ in range(3):
        team.end_episodes(np.array([0]), np.array([False]), np.zeros((1, 2)))
        assert 1 not in chosen(50)
    team.end_episodes(np.array([0]), np.array([False]), np.zeros((1, 2)))  # 4 episodes on
    assert 1 in chosen(200)


@pytest.mark.parametrize("algorithm", ["ma-ql", "dcbrl"])
def test_a_distrusted_senders_hazards_are_not_taken_in(algorithm: str) -> None:
    """With a defence (SPEC 6.4) a hazard is judged as the sender's cases and Q-entries are:
    agent 1 distrusts agent 0 (ten refuted deliveries, no agreement), so agent 0's hazard at
    (o=3, a=1) is not masked by agent 1; without a defence it is."""
    masked = []
    for defence in ("none", "beta-bound"):
        p = make_params(algorithm, {"safety": "learned", "sender_trust": defence,
                                    "epsilon": 1.0})
        team = make_learner(algorithm, p, 2, 5, 4, world_generators([3], "learner"))
        team.team.trust.down[0, 1, 0] = 10.0  # receiver 1 holds sender 0 a liar
        _hit_and_share(team)
        both, at3 = np.ones((1, 2), bool), np.array([[3, 3]])
        masked.append(all(team.act(at3, both)[0][1] != 1 for _ in range(200)))
    assert masked == [True, False]


def test_learned_hazards_are_counted_in_the_records() -> None:
    """Without Q sharing every message is a hazard: messages = new hazards <= hits, 5 bytes each."""
    res = train(load_scenario("paper"), "ma-ql",
                make_params("ma-ql", {"safety": "learned", "share": False}), [0, 1], 300)
    r = res.records
    assert r.messages.sum() > 0
    assert (r.messages <= r.hits).all()
    np.testing.assert_array_equal(r.bytes, r.messages * HAZARD.size_bytes)
    plain = train(load_scenario("paper"), "ma-ql", make_params("ma-ql", {"share": False}),
                  [0, 1], 300)
    assert r.hits.sum() < plain.records.hits.sum()


REOPEN: dict[str, Any] = {
    "name": "reopen", "width": 3, "height": 2, "max_steps": 20,
    "agents": [{"start": [0, 0], "target": [0, 2]}],
    "phases": [{"episodes": 300, "obstacles": [[0, 1]]}, {"episodes": 1500, "obstacles": []}],
}


@pytest.mark.parametrize("safety", ["sensed", "learned"])
def test_a_path_closed_in_one_phase_and_reopened_later_is_used_again(safety: str) -> None:
    """Phase 1 closes the 2-step path through (0, 1); phase 2 reopens it. Under either safety
    rule the greedy team at the end of phase 2 walks it (2 steps); a learned hazard that is
    never forgotten keeps it closed. (alpha and epsilon raised so that Q relearns quickly.)"""
    sc = parse_scenario(REOPEN)
    values = {"safety": safety, "hazard_ttl": 20, "alpha": 0.5, "epsilon": 0.3}
    every = EvalSchedule(every=100, episodes=1)
    res = train(sc, "ma-ql", make_params("ma-ql", values), [0, 1, 2], evaluation=every)
    assert res.evaluations is not None
    assert (res.evaluations.steps[:, 2] == 4).all()  # the detour while closed (phase 1)
    assert (res.evaluations.steps[:, -1] == 2).all()
    if safety == "learned":
        kept = train(sc, "ma-ql", make_params("ma-ql", {**values, "hazard_ttl": 10**6}),
                     [0, 1, 2], evaluation=every)
        assert kept.evaluations is not None
        assert (kept.evaluations.steps[:, -1] == 4).all()


# ---- SPEC 6.1: greedy evaluation ----------------------------------------------------------------
@pytest.mark.parametrize("algorithm", list(ALGORITHMS))
def test_evaluation_leaves_the_training_records_and_the_learner_unchanged(algorithm: str) -> None:
    sc = load_scenario("paper")
    p = make_params(algorithm, {})
    off = train(sc, algorithm, p, [0, 4], 250)
    on = train(sc, algorithm, p, [0, 4], 250, evaluation=EvalSchedule(every=50, episodes=3))
    assert off.evaluations is None and on.evaluations is not None
    for name in ("success", "team_return", "steps", "messages", "cb_size", "hits"):
        np.testing.assert_array_equal(getattr(on.records, name), getattr(off.records, name))
    for name, arr in off.learner.state().items():
        np.testing.assert_array_equal(on.learner.state()[name], arr)
    ev = on.evaluations
    assert ev.success.shape == (2, 15)
    assert ev.episode[0].tolist() == [e for e in (50, 100, 150, 200, 250) for _ in range(3)]
    assert (ev.steps > 0).all()


def test_greedy_evaluation_of_a_trained_team_succeeds() -> None:
    """After 1000 episodes on the paper map DCBRL's greedy team succeeds in most evaluations."""
    res = train(load_scenario("paper"), "dcbrl", make_params("dcbrl", {}), [0, 1], 1000,
                evaluation=EvalSchedule(every=500, episodes=5))
    assert res.evaluations is not None
    assert res.evaluations.success[:, -5:].mean() >= 0.5


ALGORITHMS_CODE = {name: make_learner(name, make_params(name, {}), 1, 1, 4,
                                      world_generators([0], "learner")).algorithm
                   for name in ALGORITHMS}
