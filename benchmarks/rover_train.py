"""Training throughput of the compiled loop (`dcbrl.experiments.loop.train`) on the rover world
against the grid world, and the grid's own throughput in two source trees, each in one run.

An agent-step is one acting agent taking one step (the records' ``steps`` column). Two modes:

- default: ``train`` on ``rover-crater`` (8 rovers) and on the grid's ``mars-crater`` (its
  8-agent counterpart), each algorithm, B worlds x E episodes, the two worlds measured in turn
  ``--repeats`` times (so both see the same machine load) after an untimed warm-up that compiles
  the kernels or loads them from the cache; prints agent-steps/s (the median over repeats) and
  the ratio grid / rover (issue 16's target: within 3x).
- ``--ab TREE_A TREE_B``: the grid's throughput in two source trees (e.g. main's ``src`` and a
  branch's), each cell run in a fresh subprocess with ``PYTHONPATH`` = that tree, alternately A,
  B, A, B, ... ``--repeats`` times; prints the medians and the ratio B / A (does a change to the
  loop slow the grid down?).

Run on demand: ``PYTHONPATH=src .venv/bin/python benchmarks/rover_train.py [--ab A B]``.
The machine is usually shared: compare the ratios within one run.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

ALGORITHMS = ("ma-ql", "dcbrl")


def measure(scenario: str, algorithm: str, worlds: int, episodes: int,
            safety: str = "none") -> tuple[int, float, float]:
    """(agent-steps, seconds, success rate) of one timed `train` call (after a warm-up)."""
    import numpy as np

    from dcbrl.experiments.loop import train
    from dcbrl.learners import make_params

    try:
        from dcbrl.envs.resolve import load_any_scenario
    except ImportError:  # a tree from before the rover loop (--ab): grid scenarios only
        from dcbrl.envs.scenario import load_scenario as load_any_scenario
    sc = load_any_scenario(scenario)
    params = make_params(algorithm, {"safety": safety})
    train(sc, algorithm, params, [0], 2)  # compile, or load from the cache
    t0 = time.perf_counter()
    res = train(sc, algorithm, params, list(range(worlds)), episodes)
    dt = time.perf_counter() - t0
    return int(res.records.steps.sum(dtype=np.int64)), dt, float(res.records.success.mean())


def worlds_mode(args: argparse.Namespace) -> None:
    print(f"train: B = {args.worlds} worlds x {args.episodes} episodes, median of "
          f"{args.repeats} alternating repeats; agent-steps per second\n")
    print("| algorithm | world | agent-steps | seconds | agent-steps/s | success |")
    print("| --- | --- | ---: | ---: | ---: | ---: |")
    ratios = {}
    for alg in args.algorithms:
        rates: dict[str, list[float]] = {"grid": [], "rover": []}
        last: dict[str, tuple[int, float, float]] = {}
        for _ in range(args.repeats):
            for world, scenario in (("grid", args.grid), ("rover", args.rover)):
                steps, dt, success = measure(scenario, alg, args.worlds, args.episodes,
                                             args.safety)
                rates[world].append(steps / dt)
                last[world] = (steps, dt, success)
        for world, scenario in (("grid", args.grid), ("rover", args.rover)):
            steps, dt, success = last[world]
            print(f"| {alg} | {scenario} | {steps:,} | {dt:.3f} | "
                  f"{statistics.median(rates[world]):,.0f} | {success:.3f} |")
        ratios[alg] = statistics.median(rates["grid"]) / statistics.median(rates["rover"])
    print()
    for alg, r in ratios.items():
        print(f"{alg}: grid / rover agent-steps/s = {r:.2f} (target: <= 3)")


def ab_mode(args: argparse.Namespace) -> None:
    trees = args.ab
    print(f"grid {args.grid}: train B = {args.worlds} x {args.episodes} episodes in two trees, "
          f"alternating, {args.repeats} repeats each; agent-steps per second (median)\n")
    for alg in args.algorithms:
        rates: list[list[float]] = [[], []]
        for _ in range(args.repeats):
            for k, tree in enumerate(trees):
                env = dict(os.environ, PYTHONPATH=tree)
                cmd = [sys.executable, __file__, "--cell", args.grid, alg, str(args.worlds),
                       str(args.episodes)]
                out = subprocess.run(cmd, env=env, check=True, capture_output=True, text=True)
                steps, dt = json.loads(out.stdout.strip().splitlines()[-1])
                rates[k].append(steps / dt)
        a, b = statistics.median(rates[0]), statistics.median(rates[1])
        print(f"| {alg} | A {trees[0]} | {a:,.0f} | B {trees[1]} | {b:,.0f} | B / A = "
              f"{b / a:.3f} |")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS))
    ap.add_argument("--grid", default="mars-crater")
    ap.add_argument("--rover", default="rover-crater")
    ap.add_argument("--safety", default="none", help="the learners' safety option")
    ap.add_argument("--ab", nargs=2, metavar="TREE", help="compare the grid in two src trees")
    ap.add_argument("--cell", nargs=4, help=argparse.SUPPRESS)  # the --ab worker
    args = ap.parse_args()
    if args.cell:
        scenario, alg, worlds, episodes = args.cell
        steps, dt, _ = measure(scenario, alg, int(worlds), int(episodes))
        print(json.dumps([steps, dt]))
    elif args.ab:
        ab_mode(args)
    else:
        worlds_mode(args)


if __name__ == "__main__":
    main()
