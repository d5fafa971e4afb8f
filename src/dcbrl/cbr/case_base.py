"""Case bases as arrays: one slot per (world, agent, observation), since retrieval is exact [ours].

A case is c = <o, a, tv, er> [paper]: the observation is the slot's index, the action, the trust
value tv and the episode reward er (NaN while none). Three stores per agent [paper]: the case base
CB, the temporary case base TCB (cases made this episode) and TCB_others (cases received this
episode). `used` marks the CB cases reused this episode, for REVISE.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray

#: tv of a new case, and of a received one when merged [paper: tv = 0.5].
INITIAL_TRUST = 0.5


@dataclass
class Cases:
    """A store of cases [B, N, O]: which slots hold a case, and its a, tv and er."""

    present: NDArray[np.bool_]
    action: NDArray[np.int64]
    tv: NDArray[np.float64]
    er: NDArray[np.float64]

    @classmethod
    def empty(cls, n_worlds: int, n_agents: int, n_obs: int) -> Cases:
        shape = (n_worlds, n_agents, n_obs)
        return cls(
            present=np.zeros(shape, dtype=bool),
            action=np.zeros(shape, dtype=np.int64),
            tv=np.full(shape, INITIAL_TRUST),
            er=np.full(shape, np.nan),
        )

    def take(self, worlds: NDArray[np.int64]) -> Cases:
        """A copy of the given worlds' stores (for end-of-episode work on those worlds only)."""
        return Cases(*(getattr(self, f.name)[worlds] for f in fields(self)))

    def put(self, worlds: NDArray[np.int64], part: Cases) -> None:
        """Write back the stores of `take`."""
        for f in fields(self):
            getattr(self, f.name)[worlds] = getattr(part, f.name)

    def clear(self, worlds: NDArray[np.int64]) -> None:
        """Empty the stores of the given worlds (TCB and TCB_others at an episode's end)."""
        self.present[worlds] = False
        self.tv[worlds] = INITIAL_TRUST
        self.er[worlds] = np.nan

    def size(self) -> NDArray[np.int64]:
        """[B] cases held over the team."""
        size: NDArray[np.int64] = self.present.sum(axis=(1, 2)).astype(np.int64)
        return size
