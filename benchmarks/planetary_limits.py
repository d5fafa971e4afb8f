"""What limits a phase of mars-crater: which rovers fail, where, and how far they still are.

Trains the team (`train` with the scenario's own channel, the given learner parameters, for
--trained episodes, default the preset's 4000), then plays greedy episodes (epsilon 0, p_cb 1,
the sensed mask kept to, nothing learned) of the phase the training ended in (or --phase) with
the trained teams of all seeds, and reports per phase
and rover: how often it reaches its target, and for the episodes it does not, the cell where
it stands at the step cap and the shortest path left from there (BFS on that phase's
obstacles), against its shortest path from the start.

    python benchmarks/planetary_limits.py [--algorithm dcbrl] [--seeds 5] [--episodes 5]
        [--trained 3200] [--params '{"safety": "sensed", "outcome": "own"}'] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
from collections import deque
from typing import Any

import numpy as np

from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import Scenario, load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params


def distances(sc: Scenario, core: GridWorlds, phase: int, target: int) -> np.ndarray:
    """Shortest path length from every cell to `target` in `phase` (-1: unreachable)."""
    blocked = sc.obstacle_masks[phase]
    dist = np.full(sc.n_cells, -1, np.int64)
    dist[target] = 0
    todo = deque([target])
    while todo:
        cell = todo.popleft()
        for nxt in core.next_cell[cell]:  # moves are symmetric on the grid
            if dist[nxt] < 0 and not blocked[nxt]:
                dist[nxt] = dist[cell] + 1
                todo.append(nxt)
    return dist


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--scenario", default="mars-crater")
    ap.add_argument("--algorithm", default="dcbrl")
    ap.add_argument("--params", default='{"safety": "sensed", "outcome": "own"}')
    ap.add_argument("--seeds", type=int, default=5)
    ap.add_argument("--episodes", type=int, default=5, help="greedy episodes per phase")
    ap.add_argument("--trained", type=int, default=None,
                    help="training episodes before the greedy episodes (default: all)")
    ap.add_argument("--json", default=None, help="write the table as JSON here")
    args = ap.parse_args()
    sc = load_scenario(args.scenario)
    values: dict[str, Any] = json.loads(args.params)
    if args.algorithm != "dcbrl":
        values.pop("outcome", None)
    res = train(sc, args.algorithm, make_params(args.algorithm, values), list(range(args.seeds)),
                args.trained)
    trained = res.records.success.shape[1]
    last = int(np.searchsorted(sc.phase_starts, trained - 1, side="right")) - 1
    team = res.learner
    team.kernel_params = team.kernel_params._replace(epsilon=0.0, epsilon_min=0.0, p_cb=1.0)
    b, n = args.seeds, sc.n_agents
    core = GridWorlds(sc, b)
    rows: list[dict[str, Any]] = []
    for phase, start in enumerate(sc.phase_starts):
        if phase != last:
            continue
        dist = [distances(sc, core, phase, int(core.targets[i])) for i in range(n)]
        reached = np.zeros(n)
        left: list[list[int]] = [[] for _ in range(n)]
        where: list[list[int]] = [[] for _ in range(n)]
        for _ in range(args.episodes):
            core.episode[:] = start
            obs = core.reset_worlds(np.ones(b, bool), advance=False)
            live = np.ones(b, bool)
            while live.any():
                actions = team.act(obs, ~core.at_target & live[:, None], core.sensed_mask())
                out = core.step(actions, live)
                obs = out.next_obs
                live &= ~out.ended
            for w in range(b):
                for i in range(n):
                    if core.at_target[w, i]:
                        reached[i] += 1
                    else:
                        left[i].append(int(dist[i][core.pos[w, i]]))
                        where[i].append(int(core.pos[w, i]))
        for i in range(n):
            rows.append({
                "phase": phase + 1, "rover": i,
                "start_to_target": int(dist[i][core.starts[i]]),
                "reached": reached[i] / (args.episodes * b),
                "left_median": float(np.median(left[i])) if left[i] else 0.0,
                "stuck_cells": sorted({f"[{c // sc.width}, {c % sc.width}]"
                                       for c in where[i]})[:4],
            })
    print(f"{args.scenario}, {args.algorithm} {values}, trained {trained} episodes, "
          f"{args.seeds} seeds x {args.episodes} greedy episodes in phase {last + 1}; training "
          f"success {res.records.success.mean():.1%}")
    print("| phase | rover | shortest path | reaches its target | path left when not "
          "(median) | where it stops |")
    print("| ---: | ---: | ---: | ---: | ---: | --- |")
    for r in rows:
        print(f"| {r['phase']} | {r['rover']} | {r['start_to_target']} | {r['reached']:.0%} | "
              f"{r['left_median']:.0f} | {', '.join(r['stuck_cells'])} |")
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump({"study": "planetary-limits", "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
