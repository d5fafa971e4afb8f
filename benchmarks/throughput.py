"""Throughput of the batched core against a hand-written loop: agent-steps per second.

An agent-step is one acting agent taking one step; it is counted from the records' ``steps``
column (the sum over agents of the steps each took in an episode). Each cell runs
``dcbrl.experiments.loop.train(paper preset, algorithm, make_params(algorithm), seeds, episodes)``
with B = len(seeds) worlds, and is compared with the plain-Python reference
(`benchmarks/plain_loop.py`: MA-QL with Q-value sharing, dict Q-tables, ``random.Random``),
measured in the same run just before and just after each B row (its rate is the total of both
measurements). Ratios are therefore taken under the same machine load.

`train` runs a compiled kernel (numba) per world, world after world; the first call of a process
compiles it or loads it from numba's on-disk cache. Before any timing, one tiny `train` call per
algorithm (B = 2, 2 episodes, each algorithm's default parameters, hence float64 Q-tables: the only
type signature timed here) and one plain-loop call run untimed; their time is printed. A cell
shorter than ``--min-seconds`` is repeated (same seeds, the whole `train` call each time) and its
agent-steps and seconds summed; the ``runs`` column says how many calls. Each call pays a fixed
per-world cost (Python dispatch into the kernel, the world's argument tuples), which weighs when a
world plays few episodes, so the default cells add B = 1000 x 300 episodes beside the B = 1000 x 50
cell (``--extra``), where the kernel's steady-state rate shows.

Peak memory is the ``tracemalloc`` peak of a cell (Python objects and NumPy array buffers, which
NumPy reports to tracemalloc), measured in a second, untimed run of the same cell so that tracing
does not slow the timed run. It excludes the interpreter and the imported modules.

Run on demand, not in CI:  ``.venv/bin/python benchmarks/throughput.py [--quick]``.
"""

from __future__ import annotations

import argparse
import gc
import os
import platform
import sys
import time
import tracemalloc
from collections.abc import Callable
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import numba
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dcbrl.envs.scenario import Scenario, load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import LABELS, make_params
from plain_loop import run as plain_run

ALGORITHMS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")
#: Episodes per cell by B (a few seconds each on a 2-core laptop-class machine).
EPISODES = {1: 3000, 30: 1000, 1000: 50}
QUICK_EPISODES = {1: 600, 30: 200, 1000: 10}
#: Extra (B, episodes) cells after the standard ones, as "BxE,BxE".
EXTRA = "1000x300"
#: Targets: minimum ratio to the plain loop, by (B, algorithm); None = no target.
TARGETS: dict[int, dict[str, float]] = {
    1000: {"ma-ql": 30.0, "dcbrl": 15.0},
    30: {a: 5.0 for a in ALGORITHMS},
    1: {a: 0.5 for a in ALGORITHMS},
}


@dataclass
class Cell:
    name: str
    b: int
    episodes: int
    agent_steps: int
    seconds: float
    success: float
    runs: int = 1
    peak_bytes: int | None = None

    @property
    def rate(self) -> float:
        return self.agent_steps / self.seconds


#: Threads `train` runs the worlds on (0: one per CPU core); set by --threads.
THREADS: int | None = 1


def run_train(sc: Scenario, alg: str, b: int, episodes: int) -> tuple[int, float]:
    """(agent-steps, success rate) of one batched training run."""
    res = train(sc, alg, make_params(alg), list(range(b)), episodes, threads=THREADS)
    return int(res.records.steps.sum(dtype=np.int64)), float(res.records.success.mean())


def run_plain(sc: Scenario, seeds: range, episodes: int) -> tuple[int, float]:
    steps, wins, n = 0, 0, 0
    for s in seeds:
        r = plain_run(sc, s, episodes)
        steps += r.agent_steps
        wins += sum(r.success)
        n += len(r.success)
    return steps, wins / n


def timed(fn: Callable[[], tuple[int, float]]) -> tuple[int, float, float]:
    gc.collect()
    t0 = time.perf_counter()
    steps, success = fn()
    return steps, success, time.perf_counter() - t0


def peak(fn: Callable[[], object]) -> int:
    gc.collect()
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def repeated(fn: Callable[[], tuple[int, float]], min_seconds: float
             ) -> tuple[int, float, float, int]:
    """(agent-steps, mean success, seconds, runs) of `fn` called until min_seconds are spent."""
    steps = runs = 0
    success = seconds = 0.0
    while runs == 0 or seconds < min_seconds:
        s, w, dt = timed(fn)
        steps, success, seconds, runs = steps + s, success + w, seconds + dt, runs + 1
    return steps, success / runs, seconds, runs


def reference(sc: Scenario, b: int, episodes: int, min_seconds: float) -> tuple[int, float, float]:
    """The plain loop on seeds 0, 1, ..., B-1, 0, ... (one at a time) for `min_seconds` or more."""
    steps = wins = 0.0
    seconds = 0.0
    n = 0
    while seconds < min_seconds or n == 0:
        seed = n % max(b, 1)
        s, w, dt = timed(partial(run_plain, sc, range(seed, seed + 1), episodes))
        steps, wins, seconds, n = steps + s, wins + w, seconds + dt, n + 1
    return int(steps), wins / n, seconds


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="fewer episodes per cell (about 1/5)")
    ap.add_argument("--episodes", type=int, default=None, help="episodes of every cell")
    ap.add_argument("--batches", default="1,30,1000", help="comma-separated B values")
    ap.add_argument("--algorithms", default=",".join(ALGORITHMS))
    ap.add_argument("--extra", default=EXTRA,
                    help='extra cells "BxE,..." after the standard ones ("" for none)')
    ap.add_argument("--min-seconds", type=float, default=1.0,
                    help="repeat a train cell until it has taken this long in total")
    ap.add_argument("--no-memory", action="store_true", help="skip the tracemalloc pass")
    ap.add_argument("--threads", type=int, default=1,
                    help="threads train runs the worlds on (0: one per CPU core)")
    ap.add_argument("--ref-seconds", type=float, default=1.0,
                    help="minimum time of each reference measurement (two per B)")
    args = ap.parse_args()
    sc = load_scenario("paper")
    global THREADS
    THREADS = args.threads or None
    algs = [a for a in args.algorithms.split(",") if a]
    batches = [int(x) for x in args.batches.split(",") if x]
    table = QUICK_EPISODES if args.quick else EPISODES
    plan = [(b, args.episodes or table.get(b, max(10, 30_000 // b))) for b in batches]
    for item in args.extra.split(","):
        if item:
            b, e = (int(x) for x in item.lower().split("x"))
            plan.append((b, e))

    print(f"# dcbrl throughput: paper preset, python {platform.python_version()}, "
          f"numpy {np.__version__}, numba {numba.__version__}, {platform.machine()}, "
          f"{os.cpu_count()} CPUs")
    # warm-up: kernel compilation / cache loading and other first-call costs out of the timings
    warm = []
    for alg in algs:
        t0 = time.perf_counter()
        run_train(sc, alg, 2, 2)
        warm.append(f"{alg} {time.perf_counter() - t0:.2f} s")
    t0 = time.perf_counter()
    run_plain(sc, range(1), 2)
    warm.append(f"plain {time.perf_counter() - t0:.3f} s")
    print(f"warm-up before timing (untimed: one train call per algorithm, B=2, 2 episodes, "
          f"default params, float64 Q; one plain-loop call): {', '.join(warm)}")

    cells: list[Cell] = []
    refs: dict[tuple[int, int], Cell] = {}
    for b, episodes in plan:
        s1, w1, t1 = reference(sc, b, episodes, args.ref_seconds)
        row: list[Cell] = []
        for alg in algs:
            steps, success, dt, runs = repeated(partial(run_train, sc, alg, b, episodes),
                                                args.min_seconds)
            row.append(Cell(alg, b, episodes, steps, dt, success, runs))
            print(f"  B={b:<5} {alg:<7} {episodes:>5} episodes: {steps / dt:>12,.0f} agent-steps/s"
                  f" ({dt:.3f} s, {runs} runs)", file=sys.stderr)
        s2, w2, t2 = reference(sc, b, episodes, args.ref_seconds)
        ref = Cell("plain", b, episodes, s1 + s2, t1 + t2, (w1 + w2) / 2)
        print(f"  B={b:<5} plain   {episodes:>5} episodes: {ref.rate:>12,.0f} agent-steps/s "
              f"(before {s1 / t1:,.0f}, after {s2 / t2:,.0f})", file=sys.stderr)
        if not args.no_memory:
            ref.peak_bytes = peak(partial(plain_run, sc, 0, episodes))
            for c in row:
                c.peak_bytes = peak(partial(run_train, sc, c.name, b, episodes))
        refs[b, episodes] = ref
        cells += [ref, *row]

    sys.stderr.flush()
    print()
    print("| algorithm | B | episodes | runs | agent-steps | seconds | agent-steps/s "
          "| x plain loop | target | met | success | peak MiB (tracemalloc) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- | ---: | ---: |")
    for c in cells:
        ratio = c.rate / refs[c.b, c.episodes].rate
        target = TARGETS.get(c.b, {}).get(c.name)
        label = "plain loop (MA-QL, reference)" if c.name == "plain" else LABELS[c.name]
        has_target = target is not None and c.name != "plain"
        met = ("yes" if ratio >= target else "**no**") if has_target and target else ""
        tgt = f">= {target:g}x" if has_target else ""
        mem = "" if c.peak_bytes is None else f"{c.peak_bytes / 2**20:.1f}"
        if c.name == "plain":
            mem = f"{mem} (1 seed)" if mem else ""
        runs = "" if c.name == "plain" else str(c.runs)
        print(f"| {label} | {c.b} | {c.episodes} | {runs} | {c.agent_steps:,} | {c.seconds:.3f} "
              f"| {c.rate:,.0f} | {ratio:.2f}x | {tgt} | {met} | {c.success:.3f} | {mem} |")
    print()
    print("The plain loop's seconds and agent-steps are the sum of its two measurements (before "
          "and after the row, each at least --ref-seconds, seeds 0..B-1 in turn, one world at a "
          "time). A train cell is repeated (runs) until it has taken --min-seconds "
          f"({args.min_seconds:g} s); its agent-steps, seconds and rate are the totals over the "
          "runs, its success the mean. Memory: tracemalloc peak of a separate untimed run of "
          "the same cell (the plain loop: one seed).")


if __name__ == "__main__":
    main()
