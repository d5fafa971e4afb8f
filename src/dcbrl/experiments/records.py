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
    hits: NDArray[np.int32] = _column(np.int32, "obstacle hits (moves into an obstacle)")
    interventions: NDArray[np.int32] = _column(
        np.int32, "action choices the safety mask changed (SPEC 6.3)")

    @classmethod
    def empty(cls, n_worlds: int, n_episodes: int) -> EpisodeRecords:
        return cls(*(np.zeros((n_worlds, n_episodes), dtype=d) for d in COLUMNS.values()))

    def world(self, b: int) -> dict[str, NDArray[np.generic]]:
        return {name: getattr(self, name)[b] for name in COLUMNS}


#: The episode columns in order, with the dtype each is recorded in.
COLUMNS: dict[str, np.dtype[Any]] = {f.name: f.metadata["dtype"] for f in fields(EpisodeRecords)}


@dataclass(frozen=True)
class EvalSchedule:
    """Greedy evaluation (SPEC 6.1): every `every` training episodes the team plays `episodes`
    evaluation episodes (epsilon = 0, p_cb = 1, nothing learned). Defaults [ours, SPEC 6.1]."""

    every: int = 100
    episodes: int = 5

    def count(self, n_episodes: int) -> int:
        """Evaluation episodes in a run of `n_episodes` training episodes (after episodes
        every, 2 * every, ..., n_episodes rounded down to a multiple of every)."""
        return (n_episodes // self.every) * self.episodes if self.every > 0 else 0


@dataclass
class EvalRecords:
    """Greedy evaluation episodes [B, K] (SPEC 6.1), K = EvalSchedule.count(E): row k is the
    (k % episodes)-th evaluation episode played after `episode` training episodes. The fields,
    in order, are the columns of the store's `evaluations` table."""

    episode: NDArray[np.int32] = _column(np.int32, "training episodes played before it")
    phase: NDArray[np.int32] = _column(np.int32, "0-based obstacle phase it was played in")
    success: NDArray[np.bool_] = _column(np.bool_, "1 if every agent reached its target")
    team_return: NDArray[np.float64] = _column(np.float64, "sum over agents of the rewards")
    steps: NDArray[np.int64] = _column(np.int64, "sum over agents of the steps each acted")

    @classmethod
    def empty(cls, n_worlds: int, n_evaluations: int) -> EvalRecords:
        return cls(*(np.zeros((n_worlds, n_evaluations), dtype=d) for d in EVAL_COLUMNS.values()))

    def world(self, b: int) -> dict[str, NDArray[np.generic]]:
        return {name: getattr(self, name)[b] for name in EVAL_COLUMNS}


#: The evaluation columns in order, with the dtype each is recorded in.
EVAL_COLUMNS: dict[str, np.dtype[Any]] = {f.name: f.metadata["dtype"] for f in fields(EvalRecords)}
