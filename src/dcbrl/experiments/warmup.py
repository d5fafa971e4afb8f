"""The one-time compilation, said before it happens, and done ahead on demand (`dcbrl warmup`).

The training kernel compiles once per machine, dcbrl version and argument types (the world's
kind, the Q-table's dtype, vector cases or not) and is cached on disk (`dcbrl._jit.cache`).
Before it compiles, the user is told so in one line: what, about how long on this machine (the
last compile measured here, kept in the cache's root, else the figure measured on the
reference machine), and where the cache is. `prepare_jobs` does this for a plan's jobs before
the progress bar starts; `warm` compiles chosen scenarios ahead (a cluster image, a Ray
worker's start-up), one line per kernel.
"""

from __future__ import annotations

import json
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

from dcbrl._jit import PIPELINE, cache_dir
from dcbrl._jit.cache import cache_root, writable
from dcbrl.envs.resolve import AnyScenario
from dcbrl.envs.rover.scenario import RoverScenario
from dcbrl.experiments.jobs import Job, train_job

#: Seconds to compile the training kernel on the reference machine (2 cores, an empty cache:
#: `benchmarks/cold_start.py` measured 51 s for the grid's on 2026-12-24, its callees compiled
#: in a second process, docs/decisions.md): the notice's figure until this machine has measured
#: its own. The rover's kernel was not timed apart; the grid's figure stands for it.
REFERENCE_SECONDS = 50.0
#: Where the last compile times measured on this machine are kept (the cache's root).
TIMES_FILE = "compile-seconds.json"

Say = Callable[[str], None]


def _stderr(line: str) -> None:
    print(line, file=sys.stderr, flush=True)


def world_kind(scenario: AnyScenario | dict[str, object]) -> str:
    """"rover" or "grid": the kernel's world."""
    if isinstance(scenario, dict):
        return "rover" if "rovers" in scenario else "grid"
    return "rover" if isinstance(scenario, RoverScenario) else "grid"


def _times_path() -> Path:
    return cache_root() / TIMES_FILE


def measured_seconds() -> dict[str, float]:
    """The compile seconds last measured on this machine, by kind ({} if none or unreadable)."""
    try:
        data = json.loads(_times_path().read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    if not isinstance(data, dict):
        return {}
    return {k: float(v) for k, v in data.items()
            if isinstance(k, str) and isinstance(v, (int, float)) and v > 0}


def _record(kind: str, seconds: float) -> None:
    """Keep this compile's seconds for the next notice (silently not, on a read-only cache)."""
    path = _times_path()
    if not writable(str(path.parent)):
        return
    times = measured_seconds()
    times[kind] = round(seconds, 1)
    tmp = path.with_suffix(".tmp")
    try:
        tmp.write_text(json.dumps(times, indent=1), encoding="utf-8")
        tmp.replace(path)
    except OSError:
        pass


def expected_seconds(kind: str) -> float:
    """About how long the `kind` kernel takes to compile here."""
    return measured_seconds().get(kind, REFERENCE_SECONDS)


def notice(kind: str) -> str:
    """The line said before the `kind` training kernel compiles."""
    seconds = expected_seconds(kind)
    where = cache_dir() or "nowhere (no usable cache folder: every run compiles)"
    return (f"dcbrl: compiling the {kind} training kernel, once per machine and dcbrl version "
            f"(about {_duration(seconds)} here; pipeline {PIPELINE}); cached in {where}")


def _duration(seconds: float) -> str:
    return f"{seconds:.0f} s" if seconds < 120 else f"{seconds / 60:.1f} min"


def _prepared(kind: str, compile_seconds: Callable[[Callable[[], None]], float],
              say: Say) -> float:
    """Run `compile_seconds(announce)` (a one-episode `train` that loads or compiles the `kind`
    kernel, calling announce first if it compiles); keep a compile's time for the next notice."""
    seconds = compile_seconds(lambda: say(notice(kind)))
    if seconds > 0:
        _record(kind, seconds)
    return seconds


def prepare_jobs(jobs: Sequence[Job], say: Say = _stderr) -> float:
    """Load or compile the kernel of every job (one seed, one episode each; a kernel already
    there costs milliseconds), saying so before each compile; returns the seconds compiled."""
    total, seen = 0.0, set()
    for job in jobs:
        key = (job.algorithm, repr(sorted(job.params.items())), repr(job.scenario))
        if key in seen:
            continue
        seen.add(key)
        one = replace(job, seeds=job.seeds[:1], run_ids=job.run_ids[:1], episodes=1,
                      keep_state=())

        def compile_job(announce: Callable[[], None], one: Job = one) -> float:
            return train_job(one, on_compile=announce).compile_seconds

        try:
            total += _prepared(world_kind(job.scenario), compile_job, say)
        except Exception:  # the job itself fails the same way and is reported as failed
            continue
    return total


def warm(scenarios: Sequence[tuple[str, AnyScenario]], algorithms: Sequence[str],
         say: Say = _stderr, dtype: str = "float64") -> float:
    """Compile (or find in the cache) the training kernels of `scenarios` x `algorithms` ahead,
    with Q-tables of `dtype` (a kernel's types include it), one line per kernel; returns the
    seconds compiled."""
    from dcbrl.experiments.loop import train
    from dcbrl.learners import make_params

    total = 0.0
    for name, scenario in scenarios:
        for algorithm in algorithms:
            def compile_one(announce: Callable[[], None], sc: AnyScenario = scenario,
                            alg: str = algorithm) -> float:
                return train(sc, alg, make_params(alg, {"dtype": dtype}), [0], episodes=1,
                             on_compile=announce).compile_seconds

            start = time.perf_counter()
            seconds = _prepared(world_kind(scenario), compile_one, say)
            total += seconds
            say(f"dcbrl warmup: {name} {algorithm}: compiled in {seconds:.1f} s" if seconds > 0
                else f"dcbrl warmup: {name} {algorithm}: in the cache "
                     f"({time.perf_counter() - start:.2f} s)")
    return total
