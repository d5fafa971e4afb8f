"""The kernel's time per agent-step for learners with parts switched off, in one process.

Times `run_world` alone (`kernel_timer.KernelTimer` inside `train`: `train`'s Python and numba's
typing of the arguments left out) for DCBRL as configured by default, without retrieval
(`p_cb = 0`: the solver acts, no case is sent), without case sharing, and for MA-QL with and
without Q-value sharing; paper preset, B = 30 worlds x 1000 episodes, one thread, the variants
alternated `--rounds` times (the machine's speed drifts between runs, so compare within one
run). The difference between DCBRL with `p_cb = 0` and MA-QL is the case bookkeeping (TCB,
touched slots, the end of episode), not the CBR phases.

    python benchmarks/kernel_parts.py [--rounds 4]
"""

from __future__ import annotations

import argparse
import os

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments import loop
from dcbrl.learners import make_params
from kernel_timer import KernelTimer


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=4)
    ap.add_argument("--worlds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=1000)
    args = ap.parse_args()
    sc = load_scenario("paper")
    kernel = KernelTimer()
    dcbrl, ma_ql = make_params("dcbrl"), make_params("ma-ql")
    variants = {
        "DCBRL (defaults)": ("dcbrl", dcbrl),
        "DCBRL, p_cb = 0 (solver only, no case sent)": (
            "dcbrl", dcbrl.model_copy(update={"p_cb": 0.0})),
        "DCBRL, share_cases = false": ("dcbrl", dcbrl.model_copy(update={"share_cases": False})),
        "MA-QL (defaults)": ("ma-ql", ma_ql),
        "MA-QL, share = false": ("ma-ql", ma_ql.model_copy(update={"share": False})),
    }
    for algorithm, params in variants.values():  # load (or compile) the kernel, untimed
        loop.train(sc, algorithm, params, range(2), 2)
    times: dict[str, list[float]] = {name: [] for name in variants}
    steps: dict[str, float] = {}
    for _ in range(args.rounds):
        for name, (algorithm, params) in variants.items():
            kernel.seconds = 0.0
            out = loop.train(sc, algorithm, params, range(args.worlds), args.episodes)
            agent_steps = float(out.records.steps.sum())
            times[name].append(kernel.seconds / agent_steps * 1e9)
            steps[name] = float(out.records.steps.mean())
    print(f"# load (1/5/15 min): {' / '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"B = {args.worlds} x {args.episodes} episodes, {args.rounds} rounds alternated")
    print("| variant | ns per agent-step, min | median | agent-steps per episode |")
    print("| --- | ---: | ---: | ---: |")
    for name, ts in times.items():
        ts.sort()
        print(f"| {name} | {ts[0]:.0f} | {ts[len(ts) // 2]:.0f} | {steps[name]:.1f} |")


if __name__ == "__main__":
    main()
