"""The per-episode records of training, one array [B, E] per metric (SPEC section 5).

Plain NumPy, no compiled code. This dataclass is the one episode schema: its fields, in order,
are the columns of the store's `episodes` table, what the report reads and what the figures plot;
each field's dtype (in its metadata) holds the whole range of its values.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray


def _column(dtype: type[np.generic], doc: str) -> Any:
    return field(metadata={"dtype": np.dtype(dtype), "doc": doc})


@dataclass
class EpisodeRecords:
    """Per-episode metrics [B, E] (SPEC section 5); `steps` sums over agents the steps each took."""

    phase: NDArray[np.int32] = _column(np.int32, "0-based obstacle phase of the episode")
    success: NDArray[np.bool_] = _column(np.bool_, "1 if every agent reached its target")
    team_return: NDArray[np.float64] = _column(np.float64, "sum over agents of the rewards")
    steps: NDArray[np.int64] = _column(np.int64, "sum over agents of the steps each acted")
    messages: NDArray[np.int64] = _column(np.int64, "messages sent (a broadcast counts once)")
    bytes: NDArray[np.int64] = _column(np.int64, "bytes of those messages")
    cb_size: NDArray[np.int32] = _column(np.int32, "cases in the team's case bases at the end")

    @classmethod
    def empty(cls, n_worlds: int, n_episodes: int) -> EpisodeRecords:
        return cls(*(np.zeros((n_worlds, n_episodes), dtype=d) for d in COLUMNS.values()))

    def world(self, b: int) -> dict[str, NDArray[np.generic]]:
        return {name: getattr(self, name)[b] for name in COLUMNS}


#: The episode columns in order, with the dtype each is recorded in.
COLUMNS: dict[str, np.dtype[Any]] = {f.name: f.metadata["dtype"] for f in fields(EpisodeRecords)}
