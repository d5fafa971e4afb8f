"""Run an experiment into a results folder: plan -> backend -> store -> report, resuming.

`run_experiment` is the one path the CLI's `run` and `reproduce` and every study take. The
folder is checked first (writable, not being written by another dcbrl, `teams/` a folder, the
store dcbrl's own, of this experiment, writable and not locked), so nothing is trained that could
not be stored; runs already stored are skipped; the rest are split into jobs of (variant, chunk
of seeds) and given to the backend. Each finished job is written in one transaction by this
process, then the report is rebuilt; the folder's writer lock (`lock.writer_lock`) is held from
the check to the report.
"""

from __future__ import annotations

import contextlib
import functools
import importlib
import json
import subprocess
import sys
import tempfile
import threading
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from tqdm import tqdm

from dcbrl.experiments.backends import Backend, InProcessBackend, chunks, make_backend
from dcbrl.experiments.config import ConfigError, ExperimentConfig, Plan, Run, plan
from dcbrl.experiments.faults import fault_triples
from dcbrl.experiments.jobs import Job, JobResult
from dcbrl.experiments.lock import writer_lock
from dcbrl.experiments.store import ResultsStore, RunRow, dump_json
from dcbrl.experiments.teams import team_saver
from dcbrl.experiments.warmup import prepare_jobs
from dcbrl.learners.io import package_version
from dcbrl.limits import check_path_text


@dataclass(frozen=True)
class Execution:
    """Where and how the jobs run (the CLI's execution options), independent of the experiment."""

    backend: str = "local"
    workers: int | None = None
    address: str | None = None
    chunk: int | None = None
    show_progress: bool = True


@dataclass
class RunSummary:
    total_runs: int
    skipped: int
    stored: int = 0
    failures: list[str] = field(default_factory=list)


@dataclass
class Outcome:
    """What `run_experiment` did in `out`: the runs stored or skipped, and the files written."""

    out: Path
    summary: RunSummary
    written: list[Path]

    def describe(self) -> list[str]:
        s = self.summary
        return [f"{s.stored} runs stored, {s.skipped} already in {self.out}, "
                f"{len(s.failures)} failed jobs", *(f"  failed: {line}" for line in s.failures)]


@functools.cache
def git_revision() -> str:
    """The git revision of the package source, or 'unknown' outside a checkout."""
    try:
        out = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=Path(__file__).parent, capture_output=True,
            text=True, timeout=5, check=True,
        )
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"], cwd=Path(__file__).parent,
            capture_output=True, text=True, timeout=5,
        ).stdout.strip()
        return out.stdout.strip() + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def prepare_folder(out_dir: Path, *, teams: bool = False) -> None:
    """Create the output folder and check it is writable (ConfigError naming it if not).

    With `teams`, the folder's `teams/` must be a folder (or not exist yet).
    """
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        with tempfile.NamedTemporaryFile(dir=out_dir):
            pass
    except OSError as err:
        reason = err.strerror or str(err)
        raise ConfigError(f"output folder {out_dir}: not writable ({reason})") from None
    if teams and (out_dir / "teams").exists() and not (out_dir / "teams").is_dir():
        raise ConfigError(f"{out_dir / 'teams'}: not a folder (the trained teams are saved in "
                          "it); move that file away")


def open_store(plan: Plan, out_dir: Path) -> ResultsStore:
    """The folder's store, bound to this plan (refusing a store of another experiment)."""
    prepare_folder(out_dir, teams=plan.config.save_teams > 0)
    store = ResultsStore(out_dir)
    try:
        store.bind(plan.config_json, plan.config_hash, {
            "name": plan.config.name,
            "scenario": json.dumps(plan.scenario.model_dump(mode="json"), sort_keys=True),
            "shortest_paths": json.dumps(plan.scenario.shortest_paths()),
        })
    except BaseException:
        store.close()
        raise
    return store


def make_jobs(plan: Plan, todo: list[Run], chunk: int) -> list[Job]:
    """Group the runs still to do by variant, then split each group into chunks of seeds."""
    by_variant: dict[int, list[Run]] = {}
    for run in todo:
        by_variant.setdefault(id(run.variant), []).append(run)
    keep = plan.config.seed_list[: plan.config.save_teams]
    jobs: list[Job] = []
    for runs in by_variant.values():
        v = runs[0].variant
        for part in chunks(runs, chunk):
            jobs.append(Job(
                job_id=len(jobs),
                algorithm=v.algorithm,
                params=v.params.model_dump(mode="json"),
                channel=v.channel.model_dump(mode="json"),
                variant=v.label(),
                seeds=tuple(r.seed for r in part),
                run_ids=tuple(r.run_id for r in part),
                scenario=plan.scenario.model_dump(mode="json"),
                episodes=plan.episodes,
                keep_state=tuple(r.seed for r in part if r.seed in keep),
                evaluation=None if plan.evaluation is None
                else (plan.evaluation.every, plan.evaluation.episodes),
                faults=fault_triples(plan.config.faults),
            ))
    return jobs


def run_plan(
    plan: Plan,
    out_dir: Path,
    backend: Backend | None = None,
    chunk: int | None = None,
    show_progress: bool = True,
    on_team: Callable[[Job, int, JobResult], None] | None = None,
    on_running: Callable[[], None] | None = None,
) -> RunSummary:
    """Run what the folder's store lacks of `plan`; returns what was skipped, stored, failed.

    `on_running` is called once, in this thread, when the first episodes are reported: the
    kernels are then loaded and running (the GIL free)."""
    store = open_store(plan, out_dir)
    try:
        done = store.finished()
        todo = [r for r in plan.runs if r.run_id not in done]
        summary = RunSummary(len(plan.runs), len(plan.runs) - len(todo))
        jobs = make_jobs(plan, todo, chunk or plan.config.chunk)
        prepare_jobs(jobs)  # the one-time compilation, said and done before the bar starts
        bar = tqdm(
            total=len(todo) * plan.episodes, unit="ep", disable=not show_progress,
            desc=f"{plan.config.name}: {len(todo)} runs", file=sys.stderr, smoothing=0.05,
        )

        version = package_version()  # importlib.metadata: about 8 ms a call, so once

        def on_result(result: JobResult) -> None:
            job = result.job
            if result.error is not None:
                last = result.error.strip().splitlines()[-1]
                summary.failures.append(f"{job.describe()}: {last}")
                bar.write(f"dcbrl: job failed: {job.describe()}\n{result.error}", file=sys.stderr)
                return
            per_run = result.wall_seconds / len(job.seeds)
            params, channel = dump_json(job.params), dump_json(job.channel)
            evals: list[dict[str, Any] | None] = [*result.evaluations] or [None] * len(job.seeds)
            senders: list[dict[str, Any] | None] = [*result.senders] or [None] * len(job.seeds)
            store.write_runs([
                RunRow(run_id, job.algorithm, seed, params, job.variant, channel, per_run,
                       version, git_revision(), rec, ev, snd)
                for seed, run_id, rec, ev, snd in zip(job.seeds, job.run_ids, result.records,
                                                      evals, senders, strict=True)
            ])
            summary.stored += len(job.seeds)
            if on_team is not None:
                for seed in result.teams:
                    on_team(job, seed, result)

        def progress(n: int) -> None:
            nonlocal on_running
            bar.update(n)
            if on_running is not None and n > 0:
                call, on_running = on_running, None
                call()

        try:
            (backend or InProcessBackend()).run(jobs, on_result, progress)
        finally:
            bar.close()
        return summary
    finally:
        store.close()


#: The report's module; imported when a run needs it (numpy's and matplotlib's plotting: about
#: 1 s), on a thread of its own while the jobs train (`run_experiment`).
REPORT = "dcbrl.experiments.report"


def build_report(out_dir: Path) -> list[Path]:
    """`dcbrl.experiments.report.build_report(out_dir)`: the report and figures of the folder."""
    report: Any = importlib.import_module(REPORT)
    return report.build_report(out_dir)  # type: ignore[no-any-return]


def run_experiment(
    config: ExperimentConfig,
    out_dir: Path,
    execution: Execution | None = None,
    base_dir: Path | None = None,
    report: Callable[[Path], list[Path]] | None = None,
) -> Outcome:
    """Plan `config`, run what `out_dir`'s store lacks on the chosen backend, store it, report.

    The one path of the CLI's `run` and `reproduce` and of every study. Bad input raises
    ConfigError, StoreError or ReportError before anything is trained where it can be known;
    `lock.FolderBusy` (a StoreError) if another dcbrl is writing into `out_dir` (one writer per
    folder: `lock.writer_lock`, held from before the store is opened until the report is built).
    `report` builds the report from the folder (default `build_report`, in this process, its
    imports on a thread while the jobs train; the CLI passes its `ReportHelper`, which is told
    the report's number of groups ahead, its `prepare`).
    """
    check_path_text(out_dir, "output folder")
    the_plan = plan(config, base_dir)
    prepare = getattr(report, "prepare", None)
    if callable(prepare):  # one group per (algorithm, swept values), as the report groups runs
        prepare(len({(v.algorithm, v.label()) for v in the_plan.variants}))
    execution = execution or Execution()
    # the backend first: an unreachable cluster is refused before any folder or store is made
    backend = make_backend(execution.backend, execution.workers, execution.address)
    prepare_folder(out_dir)  # the folder holds the writer lock
    # one writer per folder: a second dcbrl aimed at it is refused here, before its store is
    # opened, naming this one; held through the training, the storing and the report
    with writer_lock(out_dir):
        store = open_store(the_plan, out_dir)  # checks the folder and the store before training
        store.close()
        # built here, the report's imports overlap the training, once the kernels are loaded
        # (loading them is Python's work too) and release the GIL; a failed import is raised
        # again, with its traceback, by build_report's own import
        importing = None if report is not None else threading.Thread(
            target=_import_quietly, args=(REPORT,), daemon=True,
            name="dcbrl-import-report").start
        summary = run_plan(
            the_plan, out_dir, backend, chunk=execution.chunk,
            show_progress=execution.show_progress, on_team=team_saver(the_plan, out_dir),
            on_running=importing,
        )
        return Outcome(out_dir, summary, (report or build_report)(out_dir))


def _import_quietly(module: str) -> None:
    """Import `module` ahead of its use; an error is left to the import that needs it."""
    with contextlib.suppress(Exception):
        importlib.import_module(module)
