"""Two threads against one: `train`'s agent-steps per second on `--threads` threads over one.

Each pair is one `train` call on one thread, then the same call (the same seeds, so the same
records) on `--threads` threads, in this process; a pair's ratio is the second rate over the
first, and the median over `--pairs` pairs is printed per algorithm with every pair's ratio, so
that the machine's drift (it is shared) weighs on both sides of a ratio alike. Each call's CPU
time over its wall time is printed too: near the thread count, the threads were all busy, and a
ratio below it is each core's own rate falling, not a lock.

    python benchmarks/threads.py                       # B = 30 x 1000 episodes, 6 pairs
    python benchmarks/threads.py --episodes 5000 --pairs 4
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params


def timed(threads: int, algorithm: str, worlds: int, episodes: int) -> tuple[float, float, int]:
    """(wall s, CPU s, agent-steps) of one `train` call of the paper preset."""
    sc = load_scenario("paper")
    wall, cpu = time.perf_counter(), time.process_time()
    res = train(sc, algorithm, make_params(algorithm), list(range(worlds)), episodes,
                threads=threads)
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    return wall, cpu, int(res.records.steps.sum(dtype=np.int64))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=30, help="B, the worlds of each call")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--pairs", type=int, default=6)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--algorithms", default="ma-ql,dcbrl")
    args = ap.parse_args()
    print(f"# train on {args.threads} threads against 1, paper preset, B = {args.worlds} x "
          f"{args.episodes} episodes, {args.pairs} pairs alternated, {os.cpu_count()} CPUs")
    print("| algorithm | median ratio | pairs | CPU / wall (1 thread; threads) | load |")
    print("| --- | ---: | --- | --- | --- |")
    for algorithm in args.algorithms.split(","):
        timed(args.threads, algorithm, 2, 2)  # compiled or loaded, untimed
        ratios, use1, use2 = [], [], []
        for _ in range(args.pairs):
            w1, c1, steps1 = timed(1, algorithm, args.worlds, args.episodes)
            w2, c2, steps2 = timed(args.threads, algorithm, args.worlds, args.episodes)
            assert steps1 == steps2, "the threads changed the records"
            ratios.append((steps2 / w2) / (steps1 / w1))
            use1.append(c1 / w1)
            use2.append(c2 / w2)
        print(f"| {algorithm} | {statistics.median(ratios):.2f}x | "
              f"{', '.join(f'{r:.2f}' for r in ratios)} | {statistics.median(use1):.2f}; "
              f"{statistics.median(use2):.2f} | "
              f"{' / '.join(f'{x:.2f}' for x in os.getloadavg())} |", flush=True)


if __name__ == "__main__":
    main()
