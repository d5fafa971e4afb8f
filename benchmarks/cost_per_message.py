"""Cost per delivered message and per agent-step, N = 2 against N = 64 on 64x64 (issue 13).

B = 4 worlds on one thread, `scaling.make_scenario`'s layouts; the CPU time of `train` minus that
of a 1-episode run (the fixed cost of making the learners); deliveries = messages x (N - 1)
(no channel faults). Run: ``python benchmarks/cost_per_message.py``.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dcbrl.experiments.loop import train
from dcbrl.learners import make_params
from scaling import make_scenario

WORLDS = 4
CELLS = ((2, 400), (64, 100))  #: (N, episodes)


def main() -> None:
    print("| algorithm | N | agent-steps | deliveries | CPU s | ns/agent-step | ns/delivery |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    for alg in ("ma-ql", "dcbrl"):
        for n, episodes in CELLS:
            sc, seeds = make_scenario(n, 64), list(range(WORLDS))
            train(sc, alg, make_params(alg), [0], episodes=1)  # compile or load, untimed
            t0 = time.process_time()
            train(sc, alg, make_params(alg), seeds, episodes=1)
            fixed = time.process_time() - t0
            t0 = time.process_time()
            res = train(sc, alg, make_params(alg), seeds, episodes=episodes)
            seconds = time.process_time() - t0 - fixed
            steps = int(res.records.steps.sum())
            deliveries = int(res.records.messages.sum()) * (n - 1)
            per = f"{seconds / deliveries * 1e9:.0f}" if deliveries else "-"
            print(f"| {alg} | {n} | {steps:,} | {deliveries:,} | {seconds:.3f} | "
                  f"{seconds / steps * 1e9:.0f} | {per} |")


if __name__ == "__main__":
    main()
