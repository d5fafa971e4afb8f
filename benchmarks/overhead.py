"""Where `train`'s time goes: fixed cost per call and per world against the cost per episode.

pyinstrument (`profile_train.py`) sees a numba kernel as one opaque call, so this script splits
the time by fitting, per algorithm on the paper preset at B worlds (default 1000),

    seconds = fixed + per_agent_step * agent-steps

by least squares over calls of E = 1, 10, 50, 300 episodes (each the minimum of ``--repeats``
calls, after one untimed warm-up call per algorithm; agent-steps from the records). The fit is
on agent-steps, not episodes, because episodes shorten as the teams learn. ``fixed / B`` is what
one world costs besides its steps (learner arrays, generators, records, the Python loop over
worlds and the dispatch into `run_world` with its argument tuples); ``per_agent_step`` is the
kernel's marginal cost of an agent-step (the end-of-episode work is folded into it, in
proportion to the steps per episode). It also times `make_learner` (with its
`world_generators`), the piece of the fixed cost that can be called alone.

Run on demand: ``.venv/bin/python benchmarks/overhead.py [--worlds 1000]``.
"""

from __future__ import annotations

import argparse
import gc
import time
from collections.abc import Callable

import numpy as np

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import LABELS, make_learner, make_params
from dcbrl.streams import world_generators

ALGORITHMS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")


def best(fn: Callable[[], object], repeats: int) -> float:
    times = []
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--worlds", type=int, default=1000, help="B")
    ap.add_argument("--episodes", default="1,10,50,300")
    ap.add_argument("--algorithms", default=",".join(ALGORITHMS))
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    sc = load_scenario("paper")
    b = args.worlds
    seeds = list(range(b))
    episodes = [int(x) for x in args.episodes.split(",")]
    algs = args.algorithms.split(",")
    for alg in algs:  # warm-up (kernel compilation or cache load), untimed
        train(sc, alg, make_params(alg), [0, 1], 2)
    print(f"# where train's time goes: paper preset, B={b}, E in {episodes}, best of "
          f"{args.repeats} calls each, after one untimed warm-up call per algorithm")
    gens = best(lambda: world_generators(seeds, "learner"), args.repeats)
    print(f"world_generators(B={b} seeds): {gens * 1e3:.1f} ms = {gens / b * 1e6:.1f} us/world")
    print()
    print("| algorithm | fixed s/call | fixed us/world | make_learner us/world "
          "| ns/agent-step (marginal) | kernel-only agent-steps/s | fixed share at E=50 "
          "| fixed share at E=300 |")
    print("| --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    for alg in algs:
        params = make_params(alg)
        t_learner = best(lambda p=params, a=alg: make_learner(
            a, p, sc.n_agents, sc.n_observations, sc.n_actions,
            world_generators(seeds, "learner")), args.repeats)
        xs, ys, steps = [], [], []
        for e in episodes:
            out: list[int] = []

            def call(a: str = alg, p: object = params, n: int = e, o: list[int] = out) -> None:
                res = train(sc, a, p, seeds, n)  # type: ignore[arg-type]
                o.append(int(res.records.steps.sum(dtype=np.int64)))

            ys.append(best(call, args.repeats))
            xs.append(e)
            steps.append(out[-1])
        per_step, fixed = np.polyfit(np.array(steps, float), np.array(ys), 1)
        share = {e: fixed / y for e, y in zip(xs, ys, strict=True)}
        print(f"| {LABELS[alg]} | {fixed:.3f} | {fixed / b * 1e6:.0f} | {t_learner / b * 1e6:.1f} "
              f"| {per_step * 1e9:.0f} | {1 / per_step:,.0f} "
              f"| {share.get(50, float('nan')):.0%} | {share.get(300, float('nan')):.0%} |")
        print("  raw: " + ", ".join(f"E={e}: {y:.3f} s, {s:,} agent-steps"
                                   for e, y, s in zip(xs, ys, steps, strict=True)))
    print()
    print("fixed share: the fit's fixed seconds over the measured seconds of that call. "
          "kernel-only agent-steps/s: 1 / the marginal cost, the rate with no fixed cost.")


if __name__ == "__main__":
    main()
