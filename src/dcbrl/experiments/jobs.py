"""A job: one variant's chunk of seeds, trained in one process; what any backend's worker runs.

Jobs and their results are plain data (dicts and arrays) so that they travel to worker
processes or Ray tasks and back; nothing in them is read from a user's file.
"""

from __future__ import annotations

import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcbrl.comms.config import ChannelConfig
from dcbrl.envs.resolve import parse_any_scenario
from dcbrl.experiments.faults import Triple, sender_table
from dcbrl.experiments.loop import TrainResult, train
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import make_params


@dataclass(frozen=True)
class Job:
    """Train `algorithm` with `params` on `scenario` for each of `seeds` (one run each)."""

    job_id: int
    algorithm: str
    params: dict[str, Any]
    channel: dict[str, Any]
    variant: str
    seeds: tuple[int, ...]
    run_ids: tuple[str, ...]
    scenario: dict[str, Any]
    episodes: int
    keep_state: tuple[int, ...] = ()  # seeds whose trained team is returned for saving
    evaluation: tuple[int, int] | None = None  # greedy evaluation (every, episodes), SPEC 6.1
    faults: tuple[Triple, ...] = ()  # (agents, kind, start[, finder]) [SPEC 6.4]

    def describe(self) -> str:
        return (f"{self.algorithm} params={self.params} channel={self.channel} "
                f"seeds={list(self.seeds)}")


@dataclass
class JobResult:
    job: Job
    records: list[dict[str, NDArray[np.generic]]] = field(default_factory=list)
    #: per seed, its greedy evaluation episodes (`EvalRecords.world`); empty without evaluation
    evaluations: list[dict[str, NDArray[np.generic]]] = field(default_factory=list)
    teams: dict[int, dict[str, NDArray[np.generic]]] = field(default_factory=dict)
    #: per seed, its final sender reputation (`dcbrl.experiments.faults.sender_table`, SPEC 6.4)
    senders: list[dict[str, NDArray[np.generic]]] = field(default_factory=list)
    wall_seconds: float = 0.0
    error: str | None = None


def train_job(job: Job, progress: Callable[[int], None] | None = None,
              on_compile: Callable[[], None] | None = None) -> TrainResult:
    """`train` of the job's seeds with its scenario, parameters, channel, evaluation and
    faults; `on_compile` as in `train` (said before the kernel compiles)."""
    return train(
        parse_any_scenario(job.scenario, "job scenario"),
        job.algorithm,
        make_params(job.algorithm, job.params),
        list(job.seeds),
        job.episodes,
        ChannelConfig.model_validate(job.channel),
        progress,
        evaluation=None if job.evaluation is None else EvalSchedule(*job.evaluation),
        faults=job.faults,
        on_compile=on_compile,
    )


def run_job(job: Job, progress: Callable[[int], None] | None = None) -> JobResult:
    """Train the job's seeds (`train`); an exception is returned as `error`, not raised."""
    start = time.perf_counter()
    pending = [0, time.monotonic()]

    def tick(n: int) -> None:
        pending[0] += n
        if progress is not None and time.monotonic() - pending[1] > 0.3:
            progress(int(pending[0]))
            pending[0], pending[1] = 0, time.monotonic()

    try:
        result = train_job(job, tick)
    except Exception:
        wall = time.perf_counter() - start
        return JobResult(job, error=traceback.format_exc(), wall_seconds=wall)
    if progress is not None and pending[0]:
        progress(int(pending[0]))
    state = result.learner.state()
    teams = {
        seed: {k: np.ascontiguousarray(v[b]) for k, v in state.items()}
        for b, seed in enumerate(job.seeds)
        if seed in job.keep_state
    }
    records = [result.records.world(b) for b in range(len(job.seeds))]
    evals = result.evaluations
    evaluations = [] if evals is None else [evals.world(b) for b in range(len(job.seeds))]
    senders = [sender_table(result.learner.team, b) for b in range(len(job.seeds))]
    return JobResult(job, records, evaluations, teams, senders, time.perf_counter() - start)
