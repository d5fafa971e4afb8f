"""DCBRL with similarity retrieval in the compiled step (SPEC 6.5): continuous keys through the
step-by-step API, the theta gate, the capacity, vector case messages, and the vector path at
theta = 0 on features against the one-slot-per-observation path (the same records)."""

from __future__ import annotations

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import CASE, vector_case
from dcbrl.envs.keys import KeySpace
from dcbrl.envs.scenario import load_scenario
from dcbrl.errors import InputError
from dcbrl.experiments.loop import train
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import make_params
from dcbrl.learners.base import N_UNIFORMS
from dcbrl.learners.params import DCBRLParams
from dcbrl.learners.team import DCBRL
from dcbrl.streams import UniformStream, world_generators

N_OBS, A, D = 5, 4, 2
BOX = KeySpace(np.zeros(D), np.full(D, 10.0))  # range weights 0.1 per unit


class FixedStream(UniformStream):
    """No exploration, the first tied action, and the CB tried (u[..., 2] = 0 < p_cb)."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape

    def next(self) -> NDArray[np.float64]:
        u = np.full((*self.shape, N_UNIFORMS), 0.99)
        u[..., 1] = 0.0
        u[..., 2] = 0.0
        return u


def make(n_agents: int = 2, **params: object) -> DCBRL:
    p = make_params("dcbrl", dict(params))
    assert isinstance(p, DCBRLParams)
    d = DCBRL(p, n_agents, N_OBS, A, world_generators([0], "learner"), BOX)
    d.uniforms = FixedStream((1, n_agents))
    return d


def play(d: DCBRL, keys: list[list[float]], obs: list[int] | None = None) -> NDArray[np.int64]:
    """One act + learn of world 0's agents at the keys [N][D] (Q rows `obs`, default 0)."""
    n = len(keys)
    o = np.array([obs or [0] * n], dtype=np.int64)
    acting = np.ones((1, n), bool)
    actions = d.act(o, acting, keys=np.array([keys], np.float32))
    d.learn(o, actions, np.full((1, n), -1.0), o, np.zeros((1, n), bool), acting)
    return actions


def end(d: DCBRL, success: bool, returns: list[float]) -> None:
    d.end_episodes(np.array([0]), np.array([success]), np.array([returns]))


def keys_of(d: DCBRL, agent: int = 0) -> list[list[float]]:
    vs = d.vectors
    present = np.flatnonzero(vs.present[0, agent])
    return sorted(vs.keys[0, agent][:, present].T.tolist())


def test_a_continuous_case_is_retained_and_reused_within_theta() -> None:
    """The solver's case at (1, 1) is retained after a success; a query 0.4 away (weighted:
    0.04) reuses it with theta = 0.05, one 1.0 away (0.1) does not; the reused case is revised."""
    d = make(theta=0.05)
    assert d.kernel_params.similar and d.message == vector_case(D, False)
    assert d.message.size_bytes == 4 * D + 9
    d.q[0, 0, 0, 3] = 1.0  # the solver's greedy action is 3
    play(d, [[1.0, 1.0], [5.0, 5.0]])
    assert not d.vectors.present.any()  # nothing stored before the episode's end
    end(d, True, [50.0, 40.0])
    assert keys_of(d, 0) == [[1.0, 1.0]] and keys_of(d, 1) == [[5.0, 5.0]]
    d.q[0, 0, 0, :] = 0.0  # the solver would now choose action 0
    assert play(d, [[1.4, 1.0], [6.0, 5.0]])[0, 0] == 3
    assert d._buf.reused[0].tolist() == [True, False]
    end(d, True, [70.0, 60.0])
    vs = d.vectors
    slot = int(np.flatnonzero(vs.present[0, 0])[0])
    assert vs.tv[0, 0, slot] == pytest.approx(0.6) and vs.er[0, 0, slot] == 70.0
    assert vs.uses[0, 0, slot] == 1
    # agent 1's query was 0.1 away (> theta): its solver case is a new case
    assert keys_of(d, 1) == [[5.0, 5.0], [6.0, 5.0]]


def test_a_case_within_theta_replaces_the_nearest_only_with_a_higher_er() -> None:
    """RETAIN within theta of a stored case: no new case; the stored one is replaced (key too)
    only when the candidate's er is higher."""
    d = make(n_agents=1, theta=0.5, p_cb=0.0)  # p_cb 0: the solver acts every step
    play(d, [[1.0, 1.0]])
    end(d, True, [50.0])
    play(d, [[2.0, 1.0]])  # 0.1 away
    end(d, True, [40.0])
    assert keys_of(d) == [[1.0, 1.0]]
    play(d, [[2.0, 1.0]])
    end(d, True, [60.0])
    assert keys_of(d) == [[2.0, 1.0]]
    assert d.vectors.er[0, 0][d.vectors.present[0, 0]].tolist() == [60.0]


def test_capacity_forgets_the_lowest_trust_case() -> None:
    """cb_capacity = 2: a third case replaces the case of lowest tv."""
    d = make(n_agents=1, theta=0.0, cb_capacity=2, p_cb=0.0)
    for x in (1.0, 3.0):
        play(d, [[x, 0.0]])
        end(d, True, [50.0])
    vs = d.vectors
    vs.tv[0, 0, np.flatnonzero(vs.present[0, 0] & (vs.keys[0, 0, 0] == 3.0))] = 0.4
    play(d, [[7.0, 0.0]])
    end(d, True, [50.0])
    assert keys_of(d) == [[1.0, 0.0], [7.0, 0.0]]
    assert d.case_base_size().tolist() == [2]


def test_failure_retains_nothing_and_received_cases_carry_their_vector() -> None:
    """A failed episode retains no TCB case; a delivered case (payload <o, a, tv, er, key>)
    enters TCB_others and, after a success, the CB with its key."""
    d = make(theta=0.1)
    play(d, [[1.0, 1.0], [2.0, 2.0]])
    end(d, False, [-100.0, -100.0])
    assert not d.vectors.present.any()
    received = np.zeros((1, 2, 2), bool)
    received[0, 0, 1] = True
    payload = np.zeros((1, 2, len(d.message.fields)))
    payload[0, 0] = (-1, 2, 0.5, 80.0, 4.0, 9.0)
    d.receive(Delivery(received, payload))
    assert d.vectors.others_n[0].tolist() == [0, 1]
    end(d, True, [10.0, 10.0])
    assert keys_of(d, 1) == [[4.0, 9.0]]
    slot = int(np.flatnonzero(d.vectors.present[0, 1])[0])
    assert d.vectors.action[0, 1, slot] == 2 and d.team.trust.origin[0, 1, slot] == 0


def test_a_reused_case_is_sent_with_its_key() -> None:
    d = make(theta=0.5)
    play(d, [[3.0, 4.0], [0.0, 0.0]])
    end(d, True, [50.0, 50.0])
    o = np.zeros((1, 2), np.int64)
    acting = np.ones((1, 2), bool)
    actions = d.act(o, acting, keys=np.array([[[3.5, 4.0], [9.0, 9.0]]], np.float32))
    out = d.learn(o, actions, np.full((1, 2), -1.0), o, np.zeros((1, 2), bool), acting)
    assert out.mask[0].tolist() == [True, False]
    assert out.payload[0, 0].tolist() == pytest.approx([-1, 0, 0.5, 50.0, 3.0, 4.0])


def test_theta_and_capacity_need_vector_observations() -> None:
    p = make_params("dcbrl", {"theta": 0.5})
    with pytest.raises(InputError, match="vector observations"):
        DCBRL(p, 2, N_OBS, A, world_generators([0], "learner"))
    p = make_params("dcbrl", {"feature_weights": [1.0, 2.0, 3.0]})
    with pytest.raises(InputError, match="3 values, but the observation has 2"):
        DCBRL(p, 2, N_OBS, A, world_generators([0], "learner"), BOX)
    assert not DCBRL(make_params("dcbrl"), 2, N_OBS, A, world_generators([0], "learner"),
                     KeySpace(np.zeros(D), np.ones(D), np.array([2, 2]))).kernel_params.similar
    assert CASE.size_bytes == vector_case(11, True).size_bytes


def test_features_theta_zero_vector_path_equals_the_slot_path() -> None:
    """On features with theta = 0 the vector cases (forced by a capacity never reached) give the
    records of the one-slot-per-observation path: RETRIEVE, RETAIN, the merge and the messages
    are the same rules."""
    base = load_scenario("lander-32")
    sc = base.model_copy(update={"options": base.options.model_copy(
        update={"observation": "features"})})
    own, schedule = {"outcome": "own"}, EvalSchedule(every=150, episodes=2)
    slot_path = train(sc, "dcbrl", make_params("dcbrl", own), [0, 1], episodes=600,
                      evaluation=schedule)
    vector_path = train(sc, "dcbrl", make_params("dcbrl", {**own, "cb_capacity": 5000}), [0, 1],
                        episodes=600, evaluation=schedule)
    assert vector_path.learner.kernel_params.similar
    assert not slot_path.learner.kernel_params.similar
    for name in ("success", "team_return", "steps", "messages", "bytes", "cb_size"):
        np.testing.assert_array_equal(getattr(slot_path.records, name),
                                      getattr(vector_path.records, name), err_msg=name)
    assert slot_path.records.cb_size[:, -1].min() > 0
    assert slot_path.records.messages.sum() > 0
    assert slot_path.evaluations is not None and vector_path.evaluations is not None
    np.testing.assert_array_equal(slot_path.evaluations.success, vector_path.evaluations.success)
    np.testing.assert_array_equal(slot_path.evaluations.steps, vector_path.evaluations.steps)


@pytest.mark.parametrize("algorithm", ["dcbrl", "ma-ql"])
def test_share_scope_defaults_to_all_on_vector_observations(algorithm: str) -> None:
    """SPEC 6.5: with feature (vector) observations the default share_scope is "all"; a scope
    the user set stays; cells keep "same-target"."""
    base = load_scenario("lander-32")
    sc = base.model_copy(update={"options": base.options.model_copy(
        update={"observation": "features"})})
    default = train(sc, algorithm, make_params(algorithm), [0], episodes=5).learner
    assert default.params.share_scope == "all"
    scoped = make_params(algorithm, {"share_scope": "same-target"})
    assert train(sc, algorithm, scoped, [0], episodes=5).learner.params.share_scope == (
        "same-target")
    cells = train(base, algorithm, make_params(algorithm), [0], episodes=5).learner
    assert cells.params.share_scope == "same-target"
