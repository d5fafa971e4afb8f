"""The four learners on ``lbforaging`` (Level-Based Foraging) through the adapter and the driver.

Needs the ``lbforaging`` extra (``pip install 'dcbrl[lbforaging]'``).
`dcbrl.integration.adapters.lbforaging_env` makes the Gymnasium env a PettingZoo ``ParallelEnv``
(success: every food collected before the step cap),
`dcbrl.integration.wrappers.TileCodingWrapper` codes each agent's Box
o^p: the first food's cell and the agent's own cell (components 0, 1, 3, 4 of lbforaging's
``[food x, y, level] * F + [self x, y, level] + [others ...]``), one tile per cell value
``-1 .. size - 1`` (exact, one tiling) [ours]. The random policy is measured on the same env.

Writes ``OUT/foraging.json``. Example:
``python examples/foraging.py --env Foraging-8x8-2p-1f-v3 --episodes 300 --seeds 0 --out out``.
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


def make_env(env_id: str) -> Any:
    """The adapted, tile-coded env: one tile per cell value of the food's and the agent's cells."""
    from dcbrl.integration.adapters import lbforaging_env
    from dcbrl.integration.wrappers import TileCodingWrapper

    env = lbforaging_env(env_id)
    high = env.observation_space(env.possible_agents[0]).high
    tiles = int(high[0]) + 2  # cell values -1 (not seen) .. size - 1
    return TileCodingWrapper(env, tiles=tiles, dims=(0, 1, 3, 4), low=-1.5, high=high[0] + 0.5)


def random_policy(env: Any, episodes: int, seed: int) -> dict[str, float]:
    """Success rate, mean team return and mean episode length (env steps) of uniform random
    actions (each agent's action space, seeded)."""
    wins, returns, cycles = [], [], []
    for e in range(episodes):
        env.reset(seed=seed if e == 0 else None)
        total, infos, t = 0.0, {}, 0
        while env.agents:
            actions = {a: env.action_space(a).sample() for a in env.agents}
            _, rewards, _, _, infos = env.step(actions)
            total += float(sum(rewards.values()))
            t += 1
        wins.append(all(i.get("success", False) for i in infos.values()))
        returns.append(total)
        cycles.append(t)
    return {"success": float(np.mean(wins)), "return": float(np.mean(returns)),
            "cycles": float(np.mean(cycles))}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--env", default="Foraging-8x8-2p-1f-v3", help="a registered lbforaging id")
    ap.add_argument("--episodes", type=int, default=300, help="training episodes per run")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0], help="seeds, one run each")
    ap.add_argument("--last", type=int, default=100, help="episodes the success is measured on")
    ap.add_argument("--random-episodes", type=int, default=200,
                    help="episodes of the random policy")
    ap.add_argument("--algorithms", nargs="+", default=list(LEARNERS), choices=LEARNERS)
    ap.add_argument("--out", type=Path, default=Path("foraging_out"), help="output folder")
    args = ap.parse_args(argv)
    if min(args.episodes, args.last, args.random_episodes) < 1:
        ap.error("--episodes, --last and --random-episodes must be >= 1")
    if args.out.exists() and not args.out.is_dir():
        ap.error(f"--out {args.out} exists and is not a folder")
    try:
        import lbforaging  # noqa: F401
    except ImportError:
        print("this example needs the lbforaging extra: pip install 'dcbrl[lbforaging]'",
              file=sys.stderr)
        return 2
    from dcbrl.integration.driver import train_parallel_env

    env = make_env(args.env)
    rand = random_policy(env, args.random_episodes, seed=10_000)
    result: dict[str, Any] = {
        "command": "python examples/foraging.py " + " ".join(sys.argv[1:] if argv is None
                                                             else argv),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "rows": int(env.observation_space(env.possible_agents[0]).n),
        "random": rand,
        "runs": {},
    }
    last = min(args.last, args.episodes)
    for algorithm in args.algorithms:
        runs = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            learner, history = train_parallel_env(env, algorithm, None, episodes=args.episodes,
                                                  seed=seed)
            tail = history[-last:]
            state = learner.state()
            runs.append({
                "seed": seed,
                "success_first": float(np.mean([h["success"] for h in history[:last]])),
                "success_last": float(np.mean([h["success"] for h in tail])),
                "return_last": float(np.mean([h["return"] for h in tail])),
                "cycles_first": float(np.mean([h["cycles"] for h in history[:last]])),
                "cycles_last": float(np.mean([h["cycles"] for h in tail])),
                "cases": int(state["cb_present"].sum()) if "cb_present" in state else None,
                "seconds": time.perf_counter() - t0,
            })
            print(f"{algorithm} seed {seed}: success first {runs[-1]['success_first']:.2f} "
                  f"last {runs[-1]['success_last']:.2f} (random {rand['success']:.2f}), "
                  f"steps first {runs[-1]['cycles_first']:.1f} last {runs[-1]['cycles_last']:.1f} "
                  f"(random {rand['cycles']:.1f})", flush=True)
        result["runs"][algorithm] = runs
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "foraging.json").write_text(json.dumps(result, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
