"""The per-episode records of training, one array [B, E] per metric (SPEC section 5).

Plain NumPy, no compiled code: the store, the report and the figures read this schema without
importing the kernels.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import NDArray


@dataclass
class EpisodeRecords:
    """Per-episode metrics [B, E] (SPEC section 5); `steps` sums over agents the steps each took."""

    phase: NDArray[np.int8]
    success: NDArray[np.bool_]
    team_return: NDArray[np.float64]
    steps: NDArray[np.int32]
    messages: NDArray[np.int64]
    bytes: NDArray[np.int64]
    cb_size: NDArray[np.int32]

    @classmethod
    def empty(cls, n_worlds: int, n_episodes: int) -> EpisodeRecords:
        dtypes = [np.int8, np.bool_, np.float64, np.int32, np.int64, np.int64, np.int32]
        return cls(*(np.zeros((n_worlds, n_episodes), dtype=d) for d in dtypes))

    def world(self, b: int) -> dict[str, NDArray[np.generic]]:
        return {f.name: getattr(self, f.name)[b] for f in fields(self)}
