"""The four learners on ``dcbrl/Rover-v0`` (``rover-crater``) through the PettingZoo driver.

The interim path of issue 16 item 2 (the compiled rover loop comes later): each rover's Box o^p
is tile-coded to its position tile by `dcbrl.integration.wrappers.TileCodingWrapper` (components
0 and 1, 32 x 32 tiles, one tiling: the rows of `dcbrl.envs.rover.tiles.position_coder`, one
tile per stride), and `dcbrl.integration.driver.train_parallel_env` trains on it with the
rover's own ``info["success"]`` (every rover at its target). For throughput the same driver runs
the grid world's 8-agent counterpart ``mars-crater`` (`dcbrl.envs.GridWorldParallelEnv`).

Writes ``OUT/rover_driver.json``: per learner and seed the training success rate over the last
``--last`` episodes (the behaviour policy, exploration on), the mean team return there, and the
agent-steps per second of training on both worlds. Example:
``python examples/rover_driver.py --episodes 500 --seeds 0 --out out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

LEARNERS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")


def rover_env(scenario: str) -> Any:
    """The rover world, position tile-coded (one tile per stride, one tiling)."""
    import math

    from dcbrl.envs.rover import RoverParallelEnv
    from dcbrl.integration.wrappers import TileCodingWrapper

    env = RoverParallelEnv(scenario)
    sc = env.scenario
    tiles = (math.ceil(sc.width / sc.dynamics.stride), math.ceil(sc.height / sc.dynamics.stride))
    return TileCodingWrapper(env, tiles=tiles, dims=(0, 1))


def run(env: Any, algorithm: str, episodes: int, seed: int, last: int) -> dict[str, Any]:
    """Train one team; the success and return over the last episodes, and the throughput
    (after an untimed 1-episode run that compiles the learner's kernels)."""
    from dcbrl.integration.driver import train_parallel_env

    train_parallel_env(env, algorithm, None, episodes=1, seed=seed)  # compile first, untimed
    t0 = time.perf_counter()
    _, history = train_parallel_env(env, algorithm, None, episodes=episodes, seed=seed)
    seconds = time.perf_counter() - t0
    tail = history[-last:]
    steps = int(sum(h["steps"] for h in history))
    return {
        "seed": seed,
        "success_last": float(np.mean([h["success"] for h in tail])),
        "return_last": float(np.mean([h["return"] for h in tail])),
        "success_all": float(np.mean([h["success"] for h in history])),
        "agent_steps": steps,
        "seconds": seconds,
        "agent_steps_per_s": steps / seconds,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=500, help="training episodes on the rover")
    ap.add_argument("--grid-episodes", type=int, default=200, help="episodes on the grid world")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds, one run each")
    ap.add_argument("--last", type=int, default=100, help="episodes the success is measured on")
    ap.add_argument("--algorithms", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    ap.add_argument("--scenario", default="rover-crater", help="rover scenario (name or file)")
    ap.add_argument("--grid-scenario", default="mars-crater", help="grid scenario to compare")
    ap.add_argument("--out", type=Path, default=Path("rover_driver_out"), help="output folder")
    args = ap.parse_args(argv)
    if min(args.episodes, args.grid_episodes, args.last) < 1:
        ap.error("--episodes, --grid-episodes and --last must be >= 1")
    if args.out.exists() and not args.out.is_dir():
        ap.error(f"--out {args.out} exists and is not a folder")

    from dcbrl.envs import GridWorldParallelEnv

    result: dict[str, Any] = {
        "command": "python examples/rover_driver.py "
        + " ".join(sys.argv[1:] if argv is None else argv),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "rover": {},
        "grid": {},
    }
    for algorithm in args.algorithms:
        for world, make, episodes in (
            ("rover", lambda: rover_env(args.scenario), args.episodes),
            ("grid", lambda: GridWorldParallelEnv(args.grid_scenario), args.grid_episodes),
        ):
            runs = []
            for seed in args.seeds:
                r = run(make(), algorithm, episodes, seed, min(args.last, episodes))
                runs.append(r)
                print(f"{world} {algorithm} seed {seed}: success(last) {r['success_last']:.2f}, "
                      f"{r['agent_steps_per_s']:.0f} agent-steps/s", flush=True)
            result[world][algorithm] = runs
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "rover_driver.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
