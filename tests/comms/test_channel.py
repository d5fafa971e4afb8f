"""The channel (SPEC section 2): delay, drops, range, no self-delivery and cost accounting."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.comms.channel import (
    Channel,
    ChannelConfig,
    deliver_world,
    exchange_world,
    make_link,
    scope_peers,
    send_world,
)
from dcbrl.comms.messages import CASE, Q_VALUE
from dcbrl.learners.team import DCBRL, IndependentQ
from dcbrl.streams import world_generators

WIDTH = 5


def channel(n_worlds: int = 1, n_agents: int = 2, seeds: list[int] | None = None,
            **config: object) -> Channel:
    gens = world_generators(seeds if seeds is not None else list(range(n_worlds)), "channel")
    return Channel(Q_VALUE, n_agents, ChannelConfig.model_validate(config), gens, WIDTH)


def none_sending(n_worlds: int = 1, n_agents: int = 2) -> NDArray[np.bool_]:
    return np.zeros((n_worlds, n_agents), dtype=bool)


def payload_of(t: float, n_worlds: int = 1, n_agents: int = 2) -> NDArray[np.float64]:
    """A payload marking the step t it was sent at."""
    return np.full((n_worlds, n_agents, len(Q_VALUE.fields)), t)


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_a_message_arrives_exactly_delay_steps_later(delay: int) -> None:
    """Sent at step t (send, then deliver, each step): delivered at step t + delay, once."""
    ch = channel(delay=delay)
    arrivals = []
    for t in range(8):
        mask = np.array([[t == 2, False]])
        ch.send(mask, payload_of(t))
        got = ch.deliver()
        if got.received.any():
            arrivals.append((t, got.received[0].tolist(), got.payload[0, 0, 0]))
    assert arrivals == [(2 + delay, [[False, True], [False, False]], 2.0)]


@pytest.mark.parametrize("delay", [0, 1, 3])
def test_a_message_every_step_keeps_its_own_payload(delay: int) -> None:
    """With a message every step, step t delivers the one sent at t - delay."""
    ch = channel(delay=delay)
    for t in range(10):
        ch.send(np.array([[True, True]]), payload_of(t))
        got = ch.deliver()
        assert got.received.any() == (t >= delay)
        if t >= delay:
            assert got.payload[0, :, 0].tolist() == [t - delay, t - delay]
            assert got.received[0].tolist() == [[False, True], [True, False]]


def test_drops_happen_at_the_configured_rate() -> None:
    """Each receiver misses a message with probability drop, independently (20000 trials)."""
    ch = channel(n_worlds=20, n_agents=3, drop=0.3)
    got, both = 0, 0
    steps = 500
    for _ in range(steps):
        ch.send(np.ones((20, 3), dtype=bool), payload_of(0, 20, 3))
        r = ch.deliver().received
        got += int(r[:, 0, 1].sum())
        both += int((r[:, 0, 1] & r[:, 0, 2]).sum())
        assert not r[:, [0, 1, 2], [0, 1, 2]].any()
    n = steps * 20
    for count, p in ((got, 0.7), (both, 0.7 * 0.7)):  # 4 binomial std: 0.018 and 0.020
        assert abs(count / n - p) <= 4 * math.sqrt(p * (1 - p) / n)
    # every send is counted as sent whether it is dropped or not
    assert ch.messages.tolist() == [steps * 3] * 20


def test_drop_one_loses_everything_and_zero_nothing() -> None:
    """drop = 1: nothing arrives; drop = 0: every other agent gets every message."""
    for drop, expect in ((1.0, False), (0.0, True)):
        ch = channel(n_agents=3, drop=drop)
        for _ in range(50):
            ch.send(np.ones((1, 3), dtype=bool), payload_of(0, 1, 3))
            assert (ch.deliver().received[0] == (~np.eye(3, dtype=bool) & expect)).all()


def test_nothing_crosses_the_manhattan_range_at_send_time() -> None:
    """Receivers farther than `range` (Manhattan, cells) at send time get nothing."""
    ch = channel(n_agents=4, range=3, delay=2)
    # (0, 0); (2, 2): Manhattan 4 > 3 though Chebyshev 2 and Euclid 2.8 are within;
    # (1, 2): 3 from (0, 0), within; (4, 4): 8 from (0, 0)
    pos = np.array([[0, 12, 7, 24]])
    ch.send(np.array([[True, False, False, False]]), payload_of(0, 1, 4), pos)
    assert not ch.deliver().received.any()
    # at the next steps the agents are all on one cell: the range check was made at send time
    same = np.zeros((1, 4), dtype=np.int64)
    ch.send(none_sending(1, 4), payload_of(1, 1, 4), same)
    assert not ch.deliver().received.any()
    ch.send(none_sending(1, 4), payload_of(2, 1, 4), same)
    got = ch.deliver().received[0]
    assert got[0].tolist() == [False, False, True, False]
    assert not got[1:].any()
    # and the other way: in range when sent, delivered though they moved apart since
    ch = channel(n_agents=2, range=1, delay=1)
    ch.send(np.array([[True, False]]), payload_of(0), np.array([[0, 1]]))
    ch.deliver()
    ch.send(none_sending(), payload_of(1), np.array([[0, 24]]))
    assert ch.deliver().received[0].tolist() == [[False, True], [False, False]]


def test_range_is_inclusive_and_symmetric() -> None:
    """A receiver exactly `range` cells away gets the message, in both directions."""
    ch = channel(n_agents=2, range=2)
    ch.send(np.array([[True, True]]), payload_of(0), np.array([[6, 8]]))  # (1, 1), (1, 3)
    assert ch.deliver().received[0].tolist() == [[False, True], [True, False]]
    ch.send(np.array([[True, True]]), payload_of(0), np.array([[6, 9]]))  # 3 apart
    assert not ch.deliver().received.any()


def test_no_self_delivery() -> None:
    """A sender never receives its own broadcast, with or without faults."""
    for config in ({}, {"delay": 1}, {"range": 10}, {"drop": 0.5}):
        ch = channel(n_worlds=3, n_agents=4, **config)
        for _ in range(20):
            ch.send(np.ones((3, 4), dtype=bool), payload_of(0, 3, 4), np.zeros((3, 4), np.int64))
            r = ch.deliver().received
            assert not np.diagonal(r, axis1=1, axis2=2).any()


def test_message_and_byte_counts_add_up() -> None:
    """A broadcast counts once with its kind's size, however many agents receive it."""
    ch = channel(n_worlds=2, n_agents=3)
    ch.send(np.array([[True, True, False], [False, False, True]]), payload_of(0, 2, 3))
    ch.deliver()
    ch.send(np.array([[True, False, False], [False, False, False]]), payload_of(1, 2, 3))
    ch.deliver()
    assert ch.messages.tolist() == [3, 1]
    assert ch.bytes.tolist() == [3 * Q_VALUE.size_bytes, 1 * Q_VALUE.size_bytes]
    assert ch.delivered.tolist() == [6, 2]  # each message reached the 2 other agents
    case = Channel(CASE, 2, ChannelConfig(), world_generators([0], "channel"), WIDTH)
    case.send(np.array([[True, True]]), np.zeros((1, 2, len(CASE.fields))))
    assert (case.messages.tolist(), case.bytes.tolist()) == ([2], [2 * CASE.size_bytes])


def test_message_sizes() -> None:
    """A case <o, a, tv, er> is 4 + 1 + 4 + 4 = 13 bytes; a Q entry (s, a, Q) is 4 + 1 + 4 = 9."""
    assert (CASE.size_bytes, len(CASE.fields)) == (13, 4)
    assert (Q_VALUE.size_bytes, len(Q_VALUE.fields)) == (9, 3)
    assert DCBRL.message is CASE
    assert IndependentQ.message is Q_VALUE


def test_reset_counts_zeroes_only_the_given_worlds() -> None:
    """reset_counts clears the message, byte and delivery counts of the chosen worlds only."""
    ch = channel(n_worlds=3)
    ch.send(np.ones((3, 2), dtype=bool), payload_of(0, 3))
    ch.deliver()
    ch.reset_counts(np.array([False, True, False]))
    assert ch.messages.tolist() == [2, 0, 2]
    assert ch.bytes.tolist() == [18, 0, 18]
    assert ch.delivered.tolist() == [2, 0, 2]


def test_drops_of_a_world_do_not_depend_on_the_other_worlds() -> None:
    """World seed 7's drop pattern is the same alone and batched with seed 3."""
    def pattern(seeds: list[int]) -> NDArray[np.bool_]:
        ch = channel(seeds=seeds, drop=0.5, delay=1)
        out = []
        for t in range(40):
            ch.send(np.ones((len(seeds), 2), dtype=bool), payload_of(t, len(seeds)))
            out.append(ch.deliver().received[seeds.index(7)])
        return np.array(out)

    alone = pattern([7])
    assert 0 < alone.sum() < 80
    assert (pattern([3, 7]) == alone).all()
    assert (pattern([7, 3]) == alone).all()


def test_flush_delivers_what_is_in_flight_in_due_order() -> None:
    """SPEC 2: at an episode's end the messages still in flight arrive (before the end-of-episode
    work); afterwards the slots are empty and the next steps deliver nothing stale."""
    ch = channel(delay=2)
    sender = np.array([[True, False]])
    ch.send(sender, payload_of(0.0))
    assert not ch.deliver().received.any()  # step 0: due at step 2
    ch.send(sender, payload_of(1.0))
    assert not ch.deliver().received.any()  # step 1: due at step 3
    flushed = ch.flush()
    assert len(flushed) == 2
    assert [bool(d.received[0, 0, 1]) for d in flushed] == [True, True]
    assert [float(d.payload[0, 0, 0]) for d in flushed] == [0.0, 1.0]
    assert not ch.deliver().received.any() and not ch.deliver().received.any()


@pytest.mark.parametrize("delay", [0, 1, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_exchange_world_delivers_what_send_and_deliver_do(delay: int, seed: int) -> None:
    """The training loop's `exchange_world` (without delay straight into the inbox, no ring)
    delivers at each step what `send_world` then `deliver_world` deliver, counts the same
    messages and never says nothing was delivered when something was, over random senders,
    drops, ranges and sharing scopes."""
    rng = np.random.default_rng(seed)
    n, fields = 4, len(Q_VALUE.fields)
    peers = scope_peers(rng.integers(0, 2, n), n)
    config = ChannelConfig(delay=delay, drop=0.3, range=int(rng.integers(1, 5)))
    looped, stepped = (make_link(config, Q_VALUE, n, WIDTH, peers) for _ in range(2))
    inbox, inbox_payload = np.zeros((1, n, n), bool), np.zeros((1, n, fields))
    received, payload = np.zeros((1, n, n), bool), np.zeros((1, n, fields))
    for t in range(12):
        mask = rng.random(n) < 0.6
        message = rng.random((n, fields))
        pos = rng.integers(0, WIDTH * WIDTH, n)
        u_drop = rng.random((n, n))
        sent, heard_now = exchange_world(looped, t, mask, message, pos, u_drop, inbox,
                                         inbox_payload)
        expected, _ = send_world(stepped, t + delay, mask, message, pos, u_drop)
        delivered = deliver_world(stepped, t, received, payload, 0)
        assert sent == expected
        assert delivered == int(received.sum())
        assert heard_now or not received.any()  # never says nothing came when something did
        if delay > 0:
            assert heard_now == (delivered > 0)
        assert np.array_equal(inbox, received)
        heard = received[0].any(axis=1)  # a payload is read only where it was delivered
        assert np.array_equal(inbox_payload[0][heard], payload[0][heard])
