"""Scaling with the number of agents and the grid size: agent-steps/s and learner bytes per agent.

Scenarios are built in code as `Scenario` models: an H x W grid, N agents, two obstacle phases,
obstacles at the paper preset's density (3 of 25 cells) placed by a seeded ``random.Random``, a
shared target, starts drawn among the free cells from which the target is reachable in both
phases (agents may share cells: collisions are off, as in the paper preset), and a step cap of
``max(100, 4 * (H + W))`` (the paper preset's 100 on 5 x 5). The scenario validator checks every
start and target with BFS.

Each cell trains B worlds (default 30) with `dcbrl.experiments.loop.train`. A calibration
(2 episodes, then 4 times more until a call takes a quarter of ``--seconds`` or reaches
``--max-episodes``) picks the episodes of a call that fills about ``--seconds``; the timed
``train`` call is then repeated (same seeds) until ``--seconds`` are spent in total, and the cell
reports the episodes per call, the calls (``runs``), agent-steps/s over all runs (from the
records' ``steps`` column) and the learner's memory per agent:

- ``state B/agent``: the arrays of ``learner.state()`` (what is saved), summed nbytes / (B * N);
- ``working B/agent``: state plus the per-episode stores DCBRL keeps besides it (TCB,
  TCB_others and the ``used`` marks), / (B * N). Not counted: the kernel's per-world scratch
  (among it a block of 256 steps x N x 4 uniforms, and 256 x N x N channel draws when the channel
  drops messages), allocated for one world at a time; `train` leaves the learner's
  `UniformStream` buffer empty (the kernel draws from its generators directly).

`train` runs a compiled kernel (numba), compiled or loaded from numba's on-disk cache on its first
call in a process; before the cells, one tiny untimed call per algorithm (B = 1, 1 episode, the
algorithm's default parameters, hence float64 Q-tables) warms it up, and another one per scenario
and algorithm precedes the calibration (its time is not counted).

Cells whose learner arrays would exceed ``--max-mib`` are skipped and listed as such.
Run on demand: ``.venv/bin/python benchmarks/scaling.py [--quick]``.
"""

from __future__ import annotations

import argparse
import gc
import random
import sys
import time
from collections import deque
from dataclasses import fields, is_dataclass
from typing import Any

import numpy as np

from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import LABELS, make_params

DENSITY = 3 / 25  # the paper preset's obstacle density


def _reachable(height: int, width: int, blocked: set[int], source: int) -> set[int]:
    seen = {source}
    queue = deque([source])
    while queue:
        s = queue.popleft()
        r, c = divmod(s, width)
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            t = nr * width + nc
            if 0 <= nr < height and 0 <= nc < width and t not in blocked and t not in seen:
                seen.add(t)
                queue.append(t)
    return seen


def make_scenario(
    n_agents: int, size: int, seed: int = 0, phases: int = 2, phase_episodes: int = 100
) -> Scenario:
    """A size x size scenario of n_agents with `phases` seeded obstacle layouts (see module doc)."""
    rng = random.Random(seed)
    cells = size * size
    n_obstacles = round(DENSITY * cells)
    layouts = [set(rng.sample(range(cells), n_obstacles)) for _ in range(phases)]
    blocked_any = set().union(*layouts)
    free = [c for c in range(cells) if c not in blocked_any]
    while True:
        target = rng.choice(free)
        ok = set(free)
        for layout in layouts:
            ok &= _reachable(size, size, layout, target)
        ok.discard(target)
        if ok:  # some free cell reaches the target in every phase
            break
    candidates = sorted(ok)
    starts = [rng.choice(candidates) for _ in range(n_agents)]
    return Scenario.model_validate(
        {
            "name": f"scaling-{n_agents}x{size}",
            "width": size,
            "height": size,
            "max_steps": max(100, 4 * (size + size)),
            "agents": [
                {"start": divmod(s, size), "target": divmod(target, size)} for s in starts
            ],
            "phases": [
                {"episodes": phase_episodes, "obstacles": [divmod(c, size) for c in sorted(layout)]}
                for layout in layouts
            ],
        }
    )


def _nbytes(obj: Any) -> int:
    if isinstance(obj, np.ndarray):
        return int(obj.nbytes)
    if is_dataclass(obj) and not isinstance(obj, type):
        return sum(_nbytes(getattr(obj, f.name)) for f in fields(obj))
    return 0


def learner_bytes(learner: Any) -> tuple[int, int]:
    """(state() bytes, state() + DCBRL's per-episode stores TCB, TCB_others, used)."""
    state = sum(int(a.nbytes) for a in learner.state().values())
    extra = sum(_nbytes(getattr(learner, name, None)) for name in ("tcb", "others", "used"))
    return state, state + extra


def estimated_bytes(alg: str, b: int, n: int, s: int, a: int) -> int:
    per_obs = {"dcbrl": a * 8 + 3 * 25 + 1, "ma-lql": a * 16}.get(alg, a * 8)
    return b * n * s * per_obs


def run_cell(sc: Scenario, alg: str, b: int, episodes: int) -> tuple[int, float, Any]:
    gc.collect()
    t0 = time.perf_counter()
    res = train(sc, alg, make_params(alg), list(range(b)), episodes)
    dt = time.perf_counter() - t0
    return int(res.records.steps.sum(dtype=np.int64)), dt, res


def measure(sc: Scenario, alg: str, b: int, budget: float, max_episodes: int
            ) -> tuple[int, int, int, float, float, Any]:
    """(episodes per call, runs, agent-steps, seconds, mean success, last result) of one cell."""
    episodes = 2
    _, dt, _ = run_cell(sc, alg, b, episodes)
    while dt < budget / 4 and episodes < max_episodes:  # calibration, untimed
        episodes = min(max_episodes, 4 * episodes)
        _, dt, _ = run_cell(sc, alg, b, episodes)
    if dt < budget:
        episodes = int(min(max_episodes, max(2, episodes * budget / dt)))
    total_steps, seconds, success, runs = 0, 0.0, 0.0, 0
    while runs == 0 or seconds < budget:
        steps, dt, res = run_cell(sc, alg, b, episodes)
        total_steps, seconds, runs = total_steps + steps, seconds + dt, runs + 1
        success += float(res.records.success.mean())
    return episodes, runs, total_steps, seconds, success / runs, res


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="about 1 s per cell instead of 3")
    ap.add_argument("--agents", default="2,8,32,64")
    ap.add_argument("--sizes", default="5,16,64", help="grid side lengths")
    ap.add_argument("--algorithms", default="dcbrl,ma-ql")
    ap.add_argument("--worlds", type=int, default=30, help="B")
    ap.add_argument("--seconds", type=float, default=3.0, help="target time per cell")
    ap.add_argument("--max-episodes", type=int, default=2000)
    ap.add_argument("--max-mib", type=float, default=2048.0, help="skip cells above this")
    args = ap.parse_args()
    budget = 1.0 if args.quick else args.seconds
    b = args.worlds
    agents = [int(x) for x in args.agents.split(",")]
    sizes = [int(x) for x in args.sizes.split(",")]
    algs = args.algorithms.split(",")
    warm = []
    for alg in algs:  # warm-up: kernel compilation / cache loading out of the timings
        t0 = time.perf_counter()
        train(make_scenario(2, 5), alg, make_params(alg), [0], 1)
        warm.append(f"{alg} {time.perf_counter() - t0:.2f} s")
    print(f"warm-up before timing (untimed: one train call per algorithm, B=1, 1 episode, "
          f"default params, float64 Q; then one per scenario and algorithm): {', '.join(warm)}")

    rows: list[str] = []
    notes: list[str] = []
    for size in sizes:
        for n in agents:
            sc = make_scenario(n, size)
            shortest = [d for d in sc.shortest_paths()[0] if d is not None]
            for alg in algs:
                est = estimated_bytes(alg, b, n, sc.n_observations, sc.n_actions)
                label = f"{LABELS[alg]} | {n} | {size}x{size}"
                if est > args.max_mib * 2**20:
                    notes.append(f"{label.replace(' | ', ', ')}: skipped, learner arrays would "
                                 f"take about {est / 2**20:,.0f} MiB at B={b}")
                    rows.append(f"| {label} | {b} | skipped | | | | | | |")
                    continue
                train(sc, alg, make_params(alg), [0], 1)  # warm-up for this scenario
                episodes, runs, steps, dt, ok, res = measure(sc, alg, b, budget,
                                                             args.max_episodes)
                state, working = learner_bytes(res.learner)
                per = b * n
                print(f"  {label}: {episodes} episodes x {runs} runs, {dt:.2f} s, "
                      f"{steps / dt:,.0f} agent-steps/s", file=sys.stderr)
                rows.append(
                    f"| {label} | {b} | {episodes} | {runs} "
                    f"| {steps / (b * episodes * runs * n):.1f} "
                    f"| {steps / dt:,.0f} | {state / per:,.0f} | {working / per:,.0f} "
                    f"| {ok:.3f} |"
                )
            notes.append(f"N={n}, {size}x{size}: {round(DENSITY * size * size)} obstacles per "
                         f"phase, max_steps {sc.max_steps}, shortest paths (phase 1) "
                         f"{min(shortest)}..{max(shortest)}")
    sys.stderr.flush()
    print()
    print("| algorithm | N | grid | B | episodes | runs | steps/agent/episode | agent-steps/s "
          "| state B/agent | working B/agent | success |")
    print("| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: | ---: |")
    print("\n".join(rows))
    print()
    for note in notes:
        print(f"- {note}")


if __name__ == "__main__":
    main()
