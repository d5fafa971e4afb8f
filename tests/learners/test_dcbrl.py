"""The DCBRL life cycle (SPEC section 4), driven step by step on small arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import FORGED
from dcbrl.learners import make_params
from dcbrl.learners.base import N_UNIFORMS, Outgoing
from dcbrl.learners.params import DCBRLParams
from dcbrl.learners.team import DCBRL
from dcbrl.streams import UniformStream, world_generators

N_OBS, A = 6, 4
TRY_CB, SOLVER = 0.0, 0.99  # the CB draw u[..., 2]: below p_cb = 0.9 tries the CB


class FixedStream(UniformStream):
    """Uniforms [B, N, 4] with no exploration, first tied action, and the CB draws set per call."""

    def __init__(self, shape: tuple[int, int]) -> None:
        self.shape = shape
        self.cb = np.full(shape, TRY_CB)

    def next(self) -> NDArray[np.float64]:
        u = np.full((*self.shape, N_UNIFORMS), 0.99)
        u[..., 1] = 0.0
        u[..., 2] = self.cb
        return u


def make(n_worlds: int = 1, n_agents: int = 2, **params: object) -> tuple[DCBRL, FixedStream]:
    p = make_params("dcbrl", dict(params))
    assert isinstance(p, DCBRLParams)
    d = DCBRL(p, n_agents, N_OBS, A, world_generators(list(range(n_worlds)), "learner"))
    stream = FixedStream((n_worlds, n_agents))
    d.uniforms = stream
    return d, stream


def step(d: DCBRL, stream: FixedStream, obs: list[list[int]], cb: float | list[list[float]],
         acting: list[list[bool]] | None = None, next_obs: list[list[int]] | None = None,
         reward: float = -1.0) -> tuple[NDArray[np.int64], Outgoing]:
    """One act + learn for all agents (non-absorbing, reward -1 unless given)."""
    o = np.array(obs, dtype=np.int64)
    act = np.ones(o.shape, dtype=bool) if acting is None else np.array(acting)
    stream.cb = np.broadcast_to(np.asarray(cb, dtype=np.float64), o.shape)
    actions = d.act(o, act)
    nxt = o if next_obs is None else np.array(next_obs, dtype=np.int64)
    out = d.learn(o, actions, np.full(o.shape, reward), nxt, np.zeros(o.shape, dtype=bool), act)
    return actions, out


def end(d: DCBRL, success: bool | list[bool], returns: list[list[float]],
        worlds: list[int] | None = None) -> None:
    w = np.arange(len(returns)) if worlds is None else np.array(worlds)
    s = np.broadcast_to(np.asarray(success, dtype=bool), w.shape).copy()
    d.end_episodes(w, s, np.array(returns, dtype=np.float64))


def store(d: DCBRL, agent: int, o: int, action: int, tv: float, er: float, world: int = 0) -> None:
    """Put a case <o, action, tv, er> into an agent's CB."""
    d.cb.present[world, agent, o] = True
    d.cb.action[world, agent, o] = action
    d.cb.tv[world, agent, o] = tv
    d.cb.er[world, agent, o] = er


def deliver(n_agents: int, sends: list[tuple[int, int, tuple[float, float, float, float]]],
            n_worlds: int = 1) -> Delivery:
    """World-0 deliveries (sender, receiver, <o, a, tv, er>)."""
    received = np.zeros((n_worlds, n_agents, n_agents), dtype=bool)
    payload = np.zeros((n_worlds, n_agents, 4))
    for s, r, case in sends:
        received[0, s, r] = True
        payload[0, s] = case
    return Delivery(received, payload)


# ---- a new case and RETAIN ----------------------------------------------------------------------


def test_new_case_goes_into_the_tcb_with_trust_half_and_no_er() -> None:
    """No case for o: the solver acts and <o, a> enters the TCB (not the CB)."""
    d, s = make()
    d.q[0, 0, 1] = [0, 0, 5, 0]  # the solver's greedy action for agent 0 at o = 1: 2
    actions, out = step(d, s, [[1, 4]], TRY_CB)
    assert actions.tolist() == [[2, 0]]
    assert d.tcb.present[0, 0, 1] and d.tcb.present[0, 1, 4]
    assert d.tcb.present.sum() == 2
    assert d.tcb.action[0, 0, 1] == 2
    assert d.case_base_size().tolist() == [0]
    assert not out.mask.any()
    # a later solver step at the same o replaces this episode's TCB case
    d.q[0, 0, 1] = [0, 0, 5, 9]
    step(d, s, [[1, 4]], TRY_CB)
    assert d.tcb.action[0, 0, 1] == 3
    assert d.tcb.present.sum() == 2


def test_non_acting_agents_make_no_case() -> None:
    """An agent that does not act (at its target) leaves no case in the TCB."""
    d, s = make()
    step(d, s, [[1, 4]], TRY_CB, acting=[[True, False]])
    assert d.tcb.present[0, 0].sum() == 1
    assert not d.tcb.present[0, 1].any()


def test_tcb_is_retained_after_a_success_with_er_the_agents_return() -> None:
    """Success: each TCB case goes into the CB with er = the agent's return and tv 0.5."""
    d, s = make()
    step(d, s, [[1, 4]], TRY_CB)
    step(d, s, [[2, 5]], TRY_CB)
    end(d, True, [[95.0, 90.0]])
    assert d.cb.present[0, 0].tolist() == [False, True, True, False, False, False]
    assert d.cb.present[0, 1].tolist() == [False, False, False, False, True, True]
    assert d.cb.er[0, 0, [1, 2]].tolist() == [95.0, 95.0]
    assert d.cb.er[0, 1, [4, 5]].tolist() == [90.0, 90.0]
    assert d.cb.tv[d.cb.present].tolist() == [0.5] * 4
    assert d.case_base_size().tolist() == [4]
    assert not d.tcb.present.any()


def test_tcb_is_discarded_after_a_failure() -> None:
    """Failure: nothing is retained, and the TCB does not carry over to the next episode."""
    d, s = make()
    step(d, s, [[1, 4]], TRY_CB)
    end(d, False, [[-101.0, -1.0]])
    assert d.case_base_size().tolist() == [0]
    assert not d.tcb.present.any()
    end(d, True, [[100.0, 100.0]])  # a success without new cases
    assert d.case_base_size().tolist() == [0]


@pytest.mark.parametrize(("ret", "replaced"), [(40.0, False), (50.0, False), (60.0, True)])
def test_retained_case_replaces_a_stored_one_only_when_its_er_is_higher(
    ret: float, replaced: bool
) -> None:
    """A TCB case for an o the CB holds replaces that case only if its er is strictly higher."""
    d, s = make()
    store(d, 0, 1, action=2, tv=0.8, er=50.0)
    d.q[0, 0, 1] = [0, 0, 0, 7]  # the solver picks 3
    actions, _ = step(d, s, [[1, 4]], SOLVER)  # the draw chose the solver over the stored case
    assert actions[0, 0] == 3
    end(d, True, [[ret, 90.0]])
    assert d.cb.present[0, 0, 1]
    if replaced:
        assert (d.cb.action[0, 0, 1], d.cb.tv[0, 0, 1], d.cb.er[0, 0, 1]) == (3, 0.5, ret)
    else:  # untouched: not used this episode, so not revised either
        assert (d.cb.action[0, 0, 1], d.cb.tv[0, 0, 1], d.cb.er[0, 0, 1]) == (2, 0.8, 50.0)


# ---- REUSE, REVISE and removal ------------------------------------------------------------------


def test_reuse_acts_on_the_stored_action_and_success_raises_trust() -> None:
    """A reused case: its action is taken; on success tv += 0.1 and er = the episode's return."""
    d, s = make()
    store(d, 0, 1, action=2, tv=0.5, er=50.0)
    d.q[0, 0, 1] = [9, 0, 0, 0]  # the solver would pick 0
    actions, _ = step(d, s, [[1, 4]], TRY_CB)
    assert actions[0, 0] == 2
    assert not d.tcb.present[0, 0].any()  # a reused step makes no new case
    end(d, True, [[80.0, 90.0]])
    assert d.cb.tv[0, 0, 1] == pytest.approx(0.6)
    assert d.cb.er[0, 0, 1] == 80.0


def test_failure_lowers_trust_and_keeps_er() -> None:
    """On failure a used case loses trust_down = 0.2 and keeps its er; tv 0.3 is not removed."""
    d, s = make()
    store(d, 0, 1, action=2, tv=0.5, er=50.0)
    step(d, s, [[1, 4]], TRY_CB)
    end(d, False, [[-101.0, -1.0]])
    assert d.cb.present[0, 0, 1]
    assert d.cb.tv[0, 0, 1] == pytest.approx(0.3)
    assert d.cb.er[0, 0, 1] == 50.0


def test_unused_cases_are_not_revised() -> None:
    """A stored case not reused this episode keeps its tv and er, success or failure."""
    d, s = make()
    store(d, 0, 3, action=1, tv=0.7, er=20.0)
    step(d, s, [[1, 4]], TRY_CB)
    end(d, False, [[-101.0, -1.0]])
    assert (d.cb.tv[0, 0, 3], d.cb.er[0, 0, 3]) == (0.7, 20.0)
    end(d, True, [[100.0, 100.0]])
    assert (d.cb.tv[0, 0, 3], d.cb.er[0, 0, 3]) == (0.7, 20.0)


def test_trust_is_clipped_to_the_unit_interval() -> None:
    """tv + 0.1 stops at 1; tv - 0.2 stops at 0 (seen with trust_min = 0, nothing removed)."""
    d, s = make(trust_min=0.0)
    store(d, 0, 1, action=2, tv=0.95, er=50.0)
    store(d, 1, 4, action=1, tv=0.1, er=50.0)
    step(d, s, [[1, 4]], TRY_CB)
    end(d, True, [[80.0, 80.0]])
    assert d.cb.tv[0, 0, 1] == 1.0
    assert d.cb.tv[0, 1, 4] == pytest.approx(0.2)
    step(d, s, [[1, 4]], TRY_CB)
    end(d, False, [[-1.0, -1.0]])
    step(d, s, [[1, 4]], TRY_CB)
    end(d, False, [[-1.0, -1.0]])
    assert d.cb.present[0, 1, 4]
    assert d.cb.tv[0, 1, 4] == 0.0  # 0.2 - 0.2 = 0, then max(0, 0 - 0.2) = 0
    assert d.cb.tv[0, 0, 1] == pytest.approx(0.6)


def test_cases_below_trust_min_are_removed() -> None:
    """tv 0.4 after a failure is 0.2 < 0.3: the case is deleted and no longer retrieved."""
    d, s = make()
    store(d, 0, 1, action=2, tv=0.4, er=50.0)
    step(d, s, [[1, 4]], TRY_CB)
    end(d, False, [[-101.0, -1.0]])
    assert not d.cb.present[0, 0, 1]
    d.q[0, 0, 1] = [0, 9, 0, 0]
    actions, out = step(d, s, [[1, 4]], TRY_CB)
    assert actions[0, 0] == 1  # the solver, since the case is gone
    assert not out.mask.any()


def test_a_case_at_exactly_trust_min_is_kept_whatever_the_path() -> None:
    """Success, success, failure, failure: 0.5 + 0.1 + 0.1 - 0.2 - 0.2 = 0.3, not below 0.3."""
    d, s = make()
    store(d, 0, 1, action=2, tv=0.5, er=50.0)
    for success in (True, True, False, False):
        step(d, s, [[1, 4]], [[TRY_CB, SOLVER]])
        end(d, success, [[80.0, -1.0]])
    assert d.cb.present[0, 0, 1]
    assert d.cb.tv[0, 0, 1] == pytest.approx(0.3)


def test_used_marks_last_one_episode() -> None:
    """A case reused in one episode is not revised again at the end of the next one."""
    d, s = make()
    store(d, 0, 1, action=2, tv=0.5, er=50.0)
    step(d, s, [[1, 4]], TRY_CB)
    end(d, True, [[80.0, 80.0]])
    step(d, s, [[1, 4]], TRY_CB, acting=[[False, True]])
    end(d, False, [[0.0, -1.0]])
    assert d.cb.tv[0, 0, 1] == pytest.approx(0.6)


# ---- sharing ------------------------------------------------------------------------------------


def test_a_case_is_broadcast_only_when_reused_from_the_cb() -> None:
    """learn()'s Outgoing marks the agents that reused a case, with payload <o, a, tv, er>."""
    d, s = make()
    store(d, 0, 1, action=2, tv=0.7, er=50.0)
    store(d, 1, 3, action=1, tv=0.6, er=40.0)
    _, out = step(d, s, [[1, 4]], TRY_CB)  # agent 1 has no case for 4: solver, no broadcast
    assert out.mask.tolist() == [[True, False]]
    assert out.payload[0, 0].tolist() == pytest.approx([1, 2, 0.7, 50.0])
    _, out = step(d, s, [[1, 3]], [[SOLVER, TRY_CB]])  # agent 0 drew the solver
    assert out.mask.tolist() == [[False, True]]
    assert out.payload[0, 1].tolist() == pytest.approx([3, 1, 0.6, 40.0])
    _, out = step(d, s, [[1, 3]], TRY_CB, acting=[[False, True]])  # agent 0 not acting
    assert out.mask.tolist() == [[False, True]]


def test_no_broadcast_when_case_sharing_is_off() -> None:
    """share_cases = False: reused cases are not sent."""
    d, s = make(share_cases=False)
    store(d, 0, 1, action=2, tv=0.7, er=50.0)
    actions, out = step(d, s, [[1, 4]], TRY_CB)
    assert actions[0, 0] == 2
    assert not out.mask.any()


@pytest.mark.parametrize(("success", "merge_shared"),
                         [(True, "on-success"), (True, "always"), (False, "always")])
def test_a_received_case_is_merged_at_the_episode_end_with_trust_half(
        success: bool, merge_shared: str) -> None:
    """A received case waits in TCB_others; at the end it enters the CB with tv 0.5 (after a
    success, or always with merge_shared = "always")."""
    d, s = make(merge_shared=merge_shared)
    d.receive(deliver(2, [(1, 0, (2, 1, 0.9, 70.0))]))
    assert d.case_base_size().tolist() == [0]
    step(d, s, [[2, 4]], TRY_CB, acting=[[True, False]])  # not yet retrievable: solver
    assert d.tcb.present[0, 0, 2]
    end(d, success, [[-5.0, 0.0]])
    assert (d.cb.action[0, 0, 2], d.cb.tv[0, 0, 2], d.cb.er[0, 0, 2]) == (1, 0.5, 70.0)
    assert not d.cb.present[0, 1].any()  # the sender does not get its own case back
    assert not d.others.present.any()


def test_a_received_case_is_discarded_after_a_failure() -> None:
    """merge_shared = "on-success" (SPEC 4 step 7): after a team failure TCB_others is dropped."""
    d, s = make()
    d.receive(deliver(2, [(1, 0, (2, 1, 0.9, 70.0))]))
    end(d, False, [[-5.0, 0.0]])
    assert d.case_base_size().tolist() == [0]
    assert not d.others.present.any()


@pytest.mark.parametrize(("stored_er", "replaced"), [(80.0, False), (70.0, False), (60.0, True)])
def test_a_received_case_replaces_a_stored_one_only_if_better(
    stored_er: float, replaced: bool
) -> None:
    """The received case replaces the receiver's case for o only when its er is higher."""
    d, s = make()
    store(d, 0, 2, action=3, tv=0.8, er=stored_er)
    d.receive(deliver(2, [(1, 0, (2, 1, 0.9, 70.0))]))
    end(d, True, [[-1.0, -1.0]])  # a success: the merge happens
    got = (d.cb.action[0, 0, 2], d.cb.tv[0, 0, 2], d.cb.er[0, 0, 2])
    assert got == ((1, 0.5, 70.0) if replaced else (3, 0.8, stored_er))


@pytest.mark.parametrize("order", ["same step", "low first", "high first"])
def test_of_two_received_cases_for_one_o_the_higher_er_is_kept(order: str) -> None:
    """Cases for the same o from two senders: the one with the higher er is merged."""
    d, s = make(n_agents=3)
    low, high = (1, 0, (2, 1, 0.5, 40.0)), (2, 0, (2, 3, 0.5, 70.0))
    if order == "same step":
        d.receive(deliver(3, [low, high]))
    else:
        first, second = (low, high) if order == "low first" else (high, low)
        d.receive(deliver(3, [first]))
        d.receive(deliver(3, [second]))
    end(d, True, [[-1.0, -1.0, -1.0]])
    assert (d.cb.action[0, 0, 2], d.cb.er[0, 0, 2]) == (3, 70.0)
    assert d.case_base_size().tolist() == [1]


# ---- Q updates and worlds -----------------------------------------------------------------------


@pytest.mark.parametrize(("mode", "cb_step_updates"), [("always", True), ("solver-only", False)])
def test_q_update_mode(mode: str, cb_step_updates: bool) -> None:
    """'solver-only' leaves Q untouched after CB steps; 'always' learns from every step."""
    d, s = make(q_update=mode)
    store(d, 0, 1, action=2, tv=0.5, er=50.0)
    d.q[0, :, 5] = [10.0, 0.0, 0.0, 0.0]
    step(d, s, [[1, 4]], TRY_CB, next_obs=[[5, 5]])
    # target -1 + 0.95 * 10 = 8.5: Q = 0.85 for agent 0's (1, 2) and agent 1's (4, 0)
    assert d.q[0, 1, 4, 0] == pytest.approx(0.85)
    assert d.q[0, 0, 1, 2] == pytest.approx(0.85 if cb_step_updates else 0.0)


def test_episode_end_touches_only_the_ended_worlds() -> None:
    """end_episodes on world 0 leaves world 1's TCB, CB and used marks alone."""
    d, s = make(n_worlds=2)
    store(d, 0, 1, action=2, tv=0.5, er=50.0, world=1)
    step(d, s, [[1, 4], [1, 4]], TRY_CB)
    end(d, True, [[90.0, 90.0]], worlds=[0])
    assert d.case_base_size().tolist() == [2, 1]
    assert d.tcb.present[1].sum() == 1  # world 1's agent 1 made a case; agent 0 reused
    assert d.cb.tv[1, 0, 1] == 0.5
    end(d, False, [[-1.0, -1.0]], worlds=[1])
    assert d.cb.tv[1, 0, 1] == pytest.approx(0.3)
    assert d.case_base_size().tolist() == [2, 1]


def test_tv0_sets_the_trust_of_new_and_received_cases() -> None:
    """The tv0 parameter is the trust of a new case and of a merged received one."""
    d, s = make(tv0=0.4)
    step(d, s, [[1, 4]], TRY_CB)
    d.receive(deliver(2, [(1, 0, (2, 1, 0.9, 70.0))]))
    end(d, True, [[90.0, 90.0]])
    assert d.cb.tv[0, 0, 1] == 0.4
    assert d.cb.tv[0, 0, 2] == 0.4


def test_the_cb_is_tried_with_probability_p_cb() -> None:
    """With a case for every agent's o, about p_cb = 0.9 of 20000 steps reuse it."""
    n_agents, steps = 2000, 10
    p = make_params("dcbrl", {})
    assert isinstance(p, DCBRLParams)
    d = DCBRL(p, n_agents, N_OBS, A, world_generators([5], "learner"))
    d.cb.present[0, :, 0] = True
    d.cb.action[0, :, 0] = 3
    d.q[0, :, 0] = [1.0, 0.0, 0.0, 0.0]  # the greedy solver would take 0
    obs = np.zeros((1, n_agents), dtype=np.int64)
    acting = np.ones((1, n_agents), dtype=bool)
    reused = 0
    for _ in range(steps):
        d.act(obs, acting)
        reused += int(d._buf.reused.sum())
    n = steps * n_agents
    # binomial std sqrt(0.9 * 0.1 / 20000) = 0.0021; allow 4 std
    assert abs(reused / n - 0.9) <= 4 * math.sqrt(0.9 * 0.1 / n)


# ---- beta-finder (SPEC 6.4): the case message names the case's finder ----------------------------
@pytest.mark.parametrize("defence", ["none", "beta-filter", "beta-median"])
def test_the_case_message_is_13_bytes_without_beta_finder(defence: str) -> None:
    d, _ = make(sender_trust=defence)
    assert (d.message.size_bytes, len(d.message.fields)) == (13, 4)
    assert d._buf.message.shape[-1] == 4


def test_beta_finder_sends_the_finder_of_a_relayed_case() -> None:
    """Agent 0 merges a case for o = 2 that sender 1 relayed naming finder 2, then reuses it:
    its message (14 bytes, the finder last) names 2, not 0 or 1; its own case names 0."""
    p = make_params("dcbrl", {"sender_trust": "beta-finder", "merge_shared": "always"})
    assert isinstance(p, DCBRLParams)
    d = DCBRL(p, 3, N_OBS, A, world_generators([0], "learner"))
    stream = FixedStream((1, 3))
    d.uniforms = stream
    assert (d.message.size_bytes, d.message.fields[-1]) == (14, "finder")
    received = np.zeros((1, 3, 3), dtype=bool)
    payload = np.zeros((1, 3, 5))
    received[0, 1, 0] = True
    payload[0, 1] = (2, 1, 0.9, 70.0, 2)
    d.receive(Delivery(received, payload))
    end(d, False, [[-5.0, 0.0, 0.0]])
    assert d.cb.present[0, 0, 2]
    assert (d.team.trust.origin[0, 0, 2], d.team.trust.finder[0, 0, 2]) == (1, 2)
    store(d, 0, 3, action=0, tv=0.7, er=50.0)  # its own case
    _, out = step(d, stream, [[2, 5, 5]], [[TRY_CB, SOLVER, SOLVER]])
    assert out.mask[0, 0] and out.payload[0, 0].tolist() == pytest.approx([2, 1, 0.5, 70.0, 2])
    _, out = step(d, stream, [[3, 5, 5]], [[TRY_CB, SOLVER, SOLVER]])
    assert out.payload[0, 0].tolist() == pytest.approx([3, 0, 0.7, 50.0, 0])


@pytest.mark.parametrize("defence", ["beta-finder-first", "beta-finder-signed"])
def test_a_case_whose_finder_fails_verification_is_dropped(defence: str) -> None:
    """"beta-finder-signed" (78 bytes: the finder and its 64-byte signature): a delivered case
    whose finder field holds FORGED is dropped by the receiver, and counted against its sender,
    and one with a valid finder is taken; unsigned (beta-finder-first, 14 bytes) the same field
    names no agent, and the sender stands for it (the case is taken)."""
    p = make_params("dcbrl", {"sender_trust": defence, "merge_shared": "always"})
    assert isinstance(p, DCBRLParams)
    d = DCBRL(p, 3, N_OBS, A, world_generators([0], "learner"))
    d.uniforms = FixedStream((1, 3))
    signed = defence == "beta-finder-signed"
    assert d.message.size_bytes == (78 if signed else 14)
    received = np.zeros((1, 3, 3), dtype=bool)
    payload = np.zeros((1, 3, 5))
    received[0, 1, 0] = received[0, 2, 0] = True
    payload[0, 1] = (2, 1, 0.9, 70.0, FORGED)
    payload[0, 2] = (3, 0, 0.9, 60.0, 2)
    d.receive(Delivery(received, payload))
    # the forgery is evidence against its sender 1, first-hand too; nothing against 2
    trust = d.team.trust
    assert (trust.down[0, 0, 1], trust.first_down[0, 0, 1]) == ((1.0, 1.0) if signed else (0, 0))
    assert trust.down[0, 0, 2] == 0.0
    end(d, False, [[-5.0, 0.0, 0.0]])
    assert d.cb.present[0, 0, 3] and d.team.trust.finder[0, 0, 3] == 2
    assert d.cb.present[0, 0, 2] == (not signed)
    if not signed:
        assert d.team.trust.origin[0, 0, 2] == 1
