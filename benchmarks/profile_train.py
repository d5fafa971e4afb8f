"""Profile `train` on the paper preset with pyinstrument (``pip install pyinstrument``).

    .venv/bin/python benchmarks/profile_train.py --algorithm dcbrl --worlds 30 --episodes 1000

prints pyinstrument's call tree (``--html FILE`` writes the interactive page instead) and the
run's agent-steps/s. A sampling profiler adds little overhead, so the rate stays representative.
"""

from __future__ import annotations

import argparse
import time

import numpy as np
from pyinstrument import Profiler

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algorithm", default="dcbrl")
    ap.add_argument("--worlds", type=int, default=30, help="B")
    ap.add_argument("--episodes", type=int, default=1000)
    ap.add_argument("--interval", type=float, default=0.0005, help="sampling interval, s")
    ap.add_argument("--html", default=None, help="write the HTML report to this file")
    args = ap.parse_args()
    sc = load_scenario("paper")
    params = make_params(args.algorithm)
    train(sc, args.algorithm, params, [0, 1], 2)  # warm-up
    profiler = Profiler(interval=args.interval)
    t0 = time.perf_counter()
    with profiler:
        res = train(sc, args.algorithm, params, list(range(args.worlds)), args.episodes)
    dt = time.perf_counter() - t0
    steps = int(res.records.steps.sum(dtype=np.int64))
    print(f"{args.algorithm} B={args.worlds} E={args.episodes}: {steps:,} agent-steps in "
          f"{dt:.2f} s = {steps / dt:,.0f} agent-steps/s (under the profiler)")
    if args.html:
        with open(args.html, "w", encoding="utf-8") as f:
            f.write(profiler.output_html())
    else:
        print(profiler.output_text(unicode=False, color=False, show_all=False))


if __name__ == "__main__":
    main()
