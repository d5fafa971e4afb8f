"""The channel between the agents of each world: delay, loss and range, with cost accounting.

Every agent sends at most one message per step (a broadcast, counted once with its size however
many agents receive it). A message sent at step t with delay d is delivered at the end of step
t + d (d = 0: the same step, before the next action). Each receiver gets it independently with
probability 1 - drop, and only if it is within `range` cells (Manhattan distance, at send time)
[ours: SPEC section 2]. Messages in flight when an episode ends arrive before that episode's
end-of-episode work (`Channel.flush`; the training loop does the same).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline
from dcbrl.comms.config import ChannelConfig
from dcbrl.comms.messages import MessageKind
from dcbrl.streams import UniformStream


@dataclass(frozen=True)
class Delivery:
    """Messages due now: ``received[b, s, r]`` is True when receiver r got sender s's message."""

    received: NDArray[np.bool_]  # [B, N_sender, N_receiver]
    payload: NDArray[np.float64]  # [B, N_sender, F]


class Link(NamedTuple):
    """One world's channel as the kernels read it: the faults, the message size, and the ring
    of messages in flight ([delay + 1, N, ...]: what is due at each step modulo delay + 1)."""

    delay: int  #: steps between sending and delivery [ours]
    drop: float  #: probability a receiver misses a message [ours]
    max_range: int  #: max Manhattan distance in cells, -1 for none [ours]
    width: int  #: the grid's width (positions are cell indices row * width + col)
    message_bytes: int  #: size of one message on the link (`MessageKind.size_bytes`)
    ring_received: NDArray[np.bool_]  #: [delay + 1, N_sender, N_receiver]
    ring_payload: NDArray[np.float64]  #: [delay + 1, N_sender, F]
    #: [N_sender, N_receiver] who may send to whom: the sharing scope (SPEC 2), never oneself
    peers: NDArray[np.bool_]


def scope_peers(targets: NDArray[np.int64] | None, n_agents: int) -> NDArray[np.bool_]:
    """The sharing scope [N_sender, N_receiver] (SPEC 2): with `targets` [N] (share_scope
    "same-target" and per-agent targets) the agents pursuing the same target cell, else every
    other agent (share_scope "all", team targets, a foreign env, hazards)."""
    if targets is None:
        peers = np.ones((n_agents, n_agents), np.bool_)
    else:
        peers = targets[:, None] == targets[None, :]
    np.fill_diagonal(peers, False)
    return peers


def make_link(config: ChannelConfig, kind: MessageKind, n_agents: int, width: int | None,
              peers: NDArray[np.bool_] | None = None) -> Link:
    """An empty link for one world; without a width (a foreign env) `range` is ignored; without
    `peers` (`scope_peers`) every agent may reach every other."""
    slots = config.delay + 1
    max_range = -1 if config.range is None or width is None else config.range
    return Link(config.delay, config.drop, max_range, width or 1, kind.size_bytes,
                np.zeros((slots, n_agents, n_agents), np.bool_),
                np.zeros((slots, n_agents, len(kind.fields))),
                scope_peers(None, n_agents) if peers is None else peers)


@jit_inline
def route_world(link: Link, mask: NDArray[np.bool_], payload: NDArray[np.float64],
                pos: NDArray[np.int64], u_drop: NDArray[np.float64],
                to_received: NDArray[np.bool_], to_payload: NDArray[np.float64], row: int
                ) -> tuple[int, int]:
    """One world's broadcasts into row `row` of to_received [., N_sender, N_receiver] and
    to_payload [., N_sender, F]: sender s reaches receiver r in its scope (link.peers) when
    within max_range (Manhattan) and its draw u_drop[s, r] >= drop. A sender with no peer
    sends nothing (SPEC 2: no message counted).

    Returns (messages sent, deliveries).
    """
    peers = link.peers
    n_agents, width, max_range, drop = mask.shape[0], link.width, link.max_range, link.drop
    sent, deliveries = 0, 0
    for s in range(n_agents):
        alone = True  # no peer in scope (only looked up for a sender)
        if mask[s]:
            for r in range(n_agents):
                alone &= not peers[s, r]
        sent += mask[s] and not alone
        for r in range(n_agents):
            ok = mask[s] and peers[s, r]
            if ok and max_range >= 0:
                dist = abs(pos[s] // width - pos[r] // width) + abs(pos[s] % width - pos[r] % width)
                ok = dist <= max_range
            if ok and drop > 0:
                ok = u_drop[s, r] >= drop
            to_received[row, s, r] = ok
            deliveries += ok
        for f in range(payload.shape[1]):
            to_payload[row, s, f] = payload[s, f]
    return sent, deliveries


@jit_inline
def send_world(link: Link, due: int, mask: NDArray[np.bool_], payload: NDArray[np.float64],
               pos: NDArray[np.int64], u_drop: NDArray[np.float64]) -> tuple[int, int]:
    """One world's broadcasts (`route_world`) into the ring's slot of step `due` (now + delay).

    Returns (messages sent, deliveries).
    """
    ring_received = link.ring_received
    return route_world(link, mask, payload, pos, u_drop, ring_received, link.ring_payload,
                       due % ring_received.shape[0])


@jit_inline
def deliver_world(link: Link, t: int, to_received: NDArray[np.bool_],
                  to_payload: NDArray[np.float64], row: int) -> int:
    """Move one world's messages due at step t out of the ring into row `row` of to_received
    [., N, N] and to_payload [., N, F]; returns the deliveries."""
    ring_received, ring_payload = link.ring_received, link.ring_payload
    slot = t % ring_received.shape[0]
    deliveries = 0
    for s in range(ring_received.shape[1]):
        for r in range(ring_received.shape[2]):
            to_received[row, s, r] = ring_received[slot, s, r]
            deliveries += ring_received[slot, s, r]
            ring_received[slot, s, r] = False
        for f in range(ring_payload.shape[2]):
            to_payload[row, s, f] = ring_payload[slot, s, f]
    return deliveries


@jit_inline
def exchange_world(link: Link, t: int, mask: NDArray[np.bool_], payload: NDArray[np.float64],
                   pos: NDArray[np.int64], u_drop: NDArray[np.float64],
                   inbox: NDArray[np.bool_], inbox_payload: NDArray[np.float64]
                   ) -> tuple[int, bool]:
    """One world's step on the link: this step's broadcasts sent, and what is due at step t
    delivered into inbox [1, N, N] and inbox_payload [1, N, F]. Without delay the messages are
    due now and go straight there (`route_world`: the same deliveries without the ring's copy
    in and out, an eighth of MA-QL's step, `benchmarks/micro_step.py`), else through the ring.
    Returns (messages sent, heard): heard is False only when nothing was delivered now, so that
    the training loop may skip the receivers' scans of the inbox (O(N^2) a step). Without
    delay it is whether anything was sent (a sender may still reach no one: the receivers then
    scan an empty inbox), which costs the routing nothing (`benchmarks/README.md`)."""
    if link.delay == 0:
        sent, _ = route_world(link, mask, payload, pos, u_drop, inbox, inbox_payload, 0)
        return sent, sent > 0
    sent, _ = send_world(link, t + link.delay, mask, payload, pos, u_drop)
    return sent, deliver_world(link, t, inbox, inbox_payload, 0) > 0


class Channel:
    """Delivery among the N agents of each of B worlds, with per-episode message and byte counts."""

    def __init__(
        self,
        kind: MessageKind,
        n_agents: int,
        config: ChannelConfig,
        generators: Sequence[np.random.Generator],
        width: int | None = None,
        peers: NDArray[np.bool_] | None = None,
        block: int = 0,
    ) -> None:
        """`peers` [N, N]: the sharing scope (`scope_peers`; default every other agent);
        `block`: steps of drops drawn at once (`UniformStream`; `streams.BLOCK` for two links
        drawing from the same generators in turn, as the training kernel does)."""
        b = len(generators)
        self.kind = kind
        self.config = config
        self.width = width
        self.n_agents = n_agents
        self._links = [make_link(config, kind, n_agents, width, peers) for _ in range(b)]
        self._t = 0
        self._drops = (UniformStream(generators, (n_agents, n_agents), block)
                       if config.drop > 0 else None)
        self._no_drops = np.ones((b, n_agents, n_agents))
        self.messages = np.zeros(b, dtype=np.int64)
        self.bytes = np.zeros(b, dtype=np.int64)
        self.delivered = np.zeros(b, dtype=np.int64)

    def send(
        self,
        mask: NDArray[np.bool_],
        payload: NDArray[np.float64],
        positions: NDArray[np.int64] | None = None,
    ) -> None:
        """Broadcast payload [B, N, F] from the senders in mask [B, N]; due after `delay` steps.

        Without positions (or a width) the range is not applied."""
        links = self._links
        if positions is None and self.config.range is not None:
            links = [link._replace(max_range=-1) for link in links]
        pos = positions if positions is not None else np.zeros(mask.shape, dtype=np.int64)
        u = self._drops.next() if self._drops is not None else self._no_drops
        for b in range(mask.shape[0]):
            sent, deliveries = send_world(links[b], self._t + self.config.delay, mask[b],
                                          payload[b], pos[b], u[b])
            self.messages[b] += sent
            self.bytes[b] += sent * self.kind.size_bytes
            self.delivered[b] += deliveries

    def deliver(self) -> Delivery:
        """The messages due at this step; advances the channel's clock by one step."""
        b, n, f = len(self._links), self.n_agents, len(self.kind.fields)
        out = Delivery(np.zeros((b, n, n), dtype=bool), np.zeros((b, n, f)))
        for w in range(b):
            deliver_world(self._links[w], self._t, out.received, out.payload, w)
        self._t += 1
        return out

    def flush(self) -> list[Delivery]:
        """The messages still in flight at an episode's end, one delivery per pending step in
        due order; SPEC 2: they arrive before the episode's end-of-episode work. The clock is
        not advanced (the slots emptied are the ones the next steps would read)."""
        b, n, f = len(self._links), self.n_agents, len(self.kind.fields)
        out = []
        for k in range(self.config.delay):
            d = Delivery(np.zeros((b, n, n), dtype=bool), np.zeros((b, n, f)))
            for w in range(b):
                deliver_world(self._links[w], self._t + k, d.received, d.payload, w)
            out.append(d)
        return out

    def reset_counts(self, worlds: NDArray[np.bool_]) -> None:
        """Zero the per-episode counters of the given worlds (their episode just ended)."""
        self.messages[worlds] = 0
        self.bytes[worlds] = 0
        self.delivered[worlds] = 0
