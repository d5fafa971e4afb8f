"""Cost per delivered message and per agent-step, N = 2 against N = 64 on 64x64 (issue 13).

B = 4 worlds on one thread, `scaling.make_scenario`'s layouts; the CPU time of `train` minus that
of a 1-episode run (the fixed cost of making the learners), each the least of `--repeats` calls
(the machine is shared: the least is the one least disturbed); deliveries = messages x (N - 1)
(no channel faults). The last lines give N = 64's cost over N = 2's, per delivery where the
agents receive messages, else per agent-step (the issue's target: within 2x).
Run: ``python benchmarks/cost_per_message.py [--repeats 3]``.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.loop import TrainResult, train
from dcbrl.learners import make_params
from scaling import make_scenario

WORLDS = 4
#: (N, episodes), the same for both: enough that the work is many times the fixed cost (at
#: 100 episodes for N = 64 it was a few ms beside tens of ms of making the tables, and the
#: difference came out negative on a fast machine)
CELLS = ((2, 2_000), (64, 2_000))


def least_cpu(sc: Scenario, alg: str, seeds: list[int], episodes: int,
              repeats: int) -> tuple[float, TrainResult]:
    """The least CPU seconds of `repeats` equal `train` calls, and the last call's result."""
    best, out = float("inf"), None
    for _ in range(repeats):
        t0 = time.process_time()
        out = train(sc, alg, make_params(alg), seeds, episodes=episodes)
        best = min(best, time.process_time() - t0)
    assert out is not None
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print("| algorithm | N | agent-steps | deliveries | CPU s | ns/agent-step | ns/delivery |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: |")
    ratios = []
    for alg in ("ma-ql", "dcbrl"):
        cost = {}
        for n, episodes in CELLS:
            sc, seeds = make_scenario(n, 64), list(range(WORLDS))
            train(sc, alg, make_params(alg), [0], episodes=1)  # compile or load, untimed
            fixed, _ = least_cpu(sc, alg, seeds, 1, args.repeats)
            full, res = least_cpu(sc, alg, seeds, episodes, args.repeats)
            seconds, records = full - fixed, res.records
            steps = int(records.steps.sum())
            deliveries = int(records.messages.sum()) * (n - 1)
            per = f"{seconds / deliveries * 1e9:.1f}" if deliveries else "-"
            print(f"| {alg} | {n} | {steps:,} | {deliveries:,} | {seconds:.3f} | "
                  f"{seconds / steps * 1e9:.0f} | {per} |", flush=True)
            cost[n] = (seconds / deliveries, "delivery") if deliveries else (seconds / steps,
                                                                             "agent-step")
        (small, unit), (large, _) = cost[CELLS[0][0]], cost[CELLS[1][0]]
        ratios.append(f"{alg}: N = {CELLS[1][0]} costs {large / small:.2f}x N = "
                      f"{CELLS[0][0]}'s per {unit} (target: within 2x)")
    print("\n" + "\n".join(ratios))


if __name__ == "__main__":
    main()
