"""The channel between the agents of each world: delay, loss and range, with cost accounting.

Every agent sends at most one message per step (a broadcast, counted once with its size however
many agents receive it). A message sent at step t with delay d is delivered at the end of step
t + d (d = 0: the same step, before the next action). Each receiver gets it independently with
probability 1 - drop, and only if it is within `range` cells (Manhattan distance, at send time)
[ours: SPEC section 2]. Messages in flight when an episode ends still arrive.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from dcbrl.comms.messages import MessageKind
from dcbrl.streams import UniformStream


class ChannelConfig(BaseModel):
    """Channel faults [ours, SPEC section 2]; the paper's experiment uses none of them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    delay: int = Field(0, ge=0, description="steps between sending and delivery [ours]")
    drop: float = Field(0.0, ge=0.0, le=1.0, description="probability a receiver misses it [ours]")
    range: int | None = Field(None, ge=0, description="max Manhattan distance in cells [ours]")


@dataclass(frozen=True)
class Delivery:
    """Messages due now: ``received[b, s, r]`` is True when receiver r got sender s's message."""

    received: NDArray[np.bool_]  # [B, N_sender, N_receiver]
    payload: NDArray[np.float64]  # [B, N_sender, F]

    @property
    def any(self) -> bool:
        return bool(self.received.any())


class Channel:
    """Delivery among the N agents of each of B worlds, with per-episode message and byte counts."""

    def __init__(
        self,
        kind: MessageKind,
        n_agents: int,
        config: ChannelConfig,
        generators: Sequence[np.random.Generator],
        width: int | None = None,
    ) -> None:
        b = len(generators)
        self.kind = kind
        self.config = config
        self.width = width
        self.n_agents = n_agents
        slots = config.delay + 1
        self._received = np.zeros((slots, b, n_agents, n_agents), dtype=bool)
        self._payload = np.zeros((slots, b, n_agents, len(kind.fields)), dtype=np.float64)
        self._t = 0
        self._others = ~np.eye(n_agents, dtype=bool)
        self._drops = UniformStream(generators, (n_agents, n_agents)) if config.drop > 0 else None
        self.messages = np.zeros(b, dtype=np.int64)
        self.bytes = np.zeros(b, dtype=np.int64)
        self.delivered = np.zeros(b, dtype=np.int64)

    def send(
        self,
        mask: NDArray[np.bool_],
        payload: NDArray[np.float64],
        positions: NDArray[np.int64] | None = None,
    ) -> None:
        """Broadcast payload [B, N, F] from the senders in mask [B, N]; due after `delay` steps."""
        received = mask[:, :, None] & self._others
        if self.config.range is not None and positions is not None and self.width is not None:
            r, c = np.divmod(positions, self.width)
            dist = np.abs(r[:, :, None] - r[:, None, :]) + np.abs(c[:, :, None] - c[:, None, :])
            received &= dist <= self.config.range
        if self._drops is not None:
            received &= self._drops.next() >= self.config.drop
        slot = (self._t + self.config.delay) % len(self._received)
        self._received[slot] = received
        self._payload[slot] = payload
        sent = mask.sum(axis=1)
        self.messages += sent
        self.bytes += sent * self.kind.size_bytes
        self.delivered += received.sum(axis=(1, 2))

    def deliver(self) -> Delivery:
        """The messages due at this step; advances the channel's clock by one step."""
        slot = self._t % len(self._received)
        out = Delivery(self._received[slot].copy(), self._payload[slot].copy())
        self._received[slot] = False
        self._t += 1
        return out

    def reset_counts(self, worlds: NDArray[np.bool_]) -> None:
        """Zero the per-episode counters of the given worlds (their episode just ended)."""
        self.messages[worlds] = 0
        self.bytes[worlds] = 0
        self.delivered[worlds] = 0
