"""The step-by-step API of a learner team over B worlds of N agents (PettingZoo driver, replay).

`dcbrl.experiments.loop.train` does not go through it: its kernel calls the same per-world
functions directly."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from dcbrl.comms.channel import Delivery
from dcbrl.comms.messages import MessageKind
from dcbrl.learners.params import LearnerParams

F = NDArray[np.float64]
I = NDArray[np.int64]
Bool = NDArray[np.bool_]


@dataclass(frozen=True)
class Outgoing:
    """The messages a team sends this step: at most one per agent, ``payload`` [B, N, F]."""

    mask: Bool
    payload: F


class Learner(Protocol):
    """A team of N learning agents in each of B worlds; every method works on all of them."""

    message: MessageKind
    params: LearnerParams

    def act(self, obs: I, acting: Bool) -> I:
        """Actions a^p [B, N] for observations o^p [B, N]; only `acting` agents' actions count."""
        ...

    def learn(self, obs: I, actions: I, rewards: F, next_obs: I, absorbing: Bool, acting: Bool
              ) -> Outgoing:
        """Learn from the transitions (s, a, r, s', absorbing) of the acting agents."""
        ...

    def receive(self, delivery: Delivery) -> None:
        """Take in the messages the channel delivered this step."""
        ...

    def end_episodes(self, worlds: I, success: Bool, returns: F) -> None:
        """End-of-episode work for the worlds (indices) whose episode ended; returns [len, N]."""
        ...

    def case_base_size(self) -> I:
        """[B] number of stored cases over the team (0 for learners without a case base)."""
        ...

    def state(self) -> dict[str, NDArray[np.generic]]:
        """The learned arrays, by name, for saving."""
        ...

    def load_state(self, arrays: dict[str, NDArray[np.generic]]) -> None:
        """Restore arrays saved by `state` (shapes already checked)."""
        ...
