"""DCBRL and the tabular baselines on mpe2's ``simple_spread`` (discrete actions), tile-coded.

Needs the ``mpe`` extra (``pip install 'dcbrl[mpe]'``). Trains, for every seed, through
`dcbrl.integration.driver.train_parallel_env` on `dcbrl.integration.wrappers.TileCodingWrapper`:

- ``dcbrl/never``: DCBRL with ``success_fn`` always False (simple_spread has no success: RETAIN
  then stores nothing and DCBRL is its Q problem solver alone);
- ``dcbrl/above-random``: DCBRL whose episode counts as a success when its team return exceeds
  the median team return of the random policy measured below [ours];
- ``independent``: ``ma-ql`` with ``share = false``; ``q-sharing``: ``ma-ql`` (share on).

The random policy (uniform actions from each agent's action space, seeded) is played first, on
the same env, for ``--random-episodes`` episodes. Observation coding [ours]: agent i tile-codes its
relative position to landmark i (components 4 + 2i, 5 + 2i of its 18-float o^p), ``--tiles`` tiles
per component over ``[-BOUND, BOUND]``, one tiling; a hand-made landmark assignment that removes
the question of which agent covers which landmark.

Writes ``OUT/simple_spread.json`` (all numbers) and ``OUT/simple_spread.png`` (mean team return per
window of ``--window`` episodes, mean over seeds with the seeds' range, against the random
policy's mean). Example: ``python examples/simple_spread.py --episodes 1500 --seeds 0 1 --out out``.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

ALGORITHMS: dict[str, tuple[str, dict[str, Any], str]] = {
    # name: (learner, params, success rule)
    "dcbrl/never": ("dcbrl", {}, "never"),
    "dcbrl/above-random": ("dcbrl", {}, "above-random"),
    "independent": ("ma-ql", {"share": False}, "never"),
    "q-sharing": ("ma-ql", {"share": True}, "never"),
}


def make_env(args: argparse.Namespace) -> Any:
    """simple_spread with discrete actions, tile-coded: agent i codes landmark i's offset."""
    import mpe2

    from dcbrl.integration.wrappers import TileCodingWrapper

    # mpe2 1.2 renamed it v4 (same observations; episodes end the same way by default)
    spread = getattr(mpe2, "simple_spread_v4", None) or mpe2.simple_spread_v3
    env = spread.parallel_env(
        N=args.agents, max_cycles=args.max_cycles, continuous_actions=False
    )
    dims = {a: (4 + 2 * i, 5 + 2 * i) for i, a in enumerate(env.possible_agents)}
    return TileCodingWrapper(env, tiles=args.tiles, dims=dims, low=-args.bound, high=args.bound)


def random_returns(env: Any, episodes: int, seed: int) -> list[float]:
    """Team returns of the uniform random policy (each agent's action space, seeded)."""
    out = []
    for i, agent in enumerate(env.possible_agents):
        env.action_space(agent).seed(seed * 1000 + i)
    for e in range(episodes):
        env.reset(seed=seed if e == 0 else None)
        total = 0.0
        while env.agents:
            actions = {a: env.action_space(a).sample() for a in env.agents}
            _, rewards, *_ = env.step(actions)
            total += float(sum(rewards.values()))
        out.append(total)
    return out


def success_rule(name: str, threshold: float) -> Callable[[Any, dict[str, float]], bool]:
    """The driver's success_fn: 'never' (always False) or 'above-random' (team return above
    the random policy's median)."""
    if name == "never":
        return lambda infos, returns: False
    return lambda infos, returns: float(sum(returns.values())) > threshold


def windows(values: list[float], window: int) -> list[float]:
    """Means over consecutive windows of `window` episodes (the last one may be shorter)."""
    return [float(np.mean(values[i : i + window])) for i in range(0, len(values), window)]


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--episodes", type=int, default=1500, help="training episodes per run")
    ap.add_argument("--seeds", type=int, nargs="+", default=[0, 1], help="seeds, one run each")
    ap.add_argument("--out", type=Path, default=Path("simple_spread_out"), help="output folder")
    ap.add_argument("--window", type=int, default=100, help="episodes per curve point")
    ap.add_argument("--random-episodes", type=int, default=300,
                    help="episodes of the random policy")
    ap.add_argument("--algorithms", nargs="+", default=list(ALGORITHMS), choices=list(ALGORITHMS))
    ap.add_argument("--agents", type=int, default=3, help="simple_spread's N [its default]")
    ap.add_argument("--max-cycles", type=int, default=25, help="episode length [its default]")
    ap.add_argument("--tiles", type=int, default=9, help="tiles per coded component [ours]")
    ap.add_argument("--bound", type=float, default=1.5, help="coded range [-bound, bound] [ours]")
    args = ap.parse_args(argv)
    if args.episodes < 1 or args.window < 1 or args.random_episodes < 1:
        ap.error("--episodes, --window and --random-episodes must be >= 1")
    if args.out.exists() and not args.out.is_dir():
        ap.error(f"--out {args.out} exists and is not a folder")
    try:
        import mpe2  # noqa: F401
    except ImportError:
        print("simple_spread needs the mpe extra: pip install 'dcbrl[mpe]'", file=sys.stderr)
        return 2

    from dcbrl.integration.driver import train_parallel_env

    env = make_env(args)
    rand = random_returns(env, args.random_episodes, seed=10_000)
    threshold = float(np.median(rand))
    result: dict[str, Any] = {
        "command": "python examples/simple_spread.py " + " ".join(sys.argv[1:] if argv is None
                                                                   else argv),
        "config": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()},
        "random": {"mean": float(np.mean(rand)), "median": threshold,
                   "std": float(np.std(rand)), "episodes": len(rand)},
        "runs": {},
    }
    for name in args.algorithms:
        learner_name, params, rule = ALGORITHMS[name]
        runs = []
        for seed in args.seeds:
            t0 = time.perf_counter()
            learner, history = train_parallel_env(
                env, learner_name, dict(params), episodes=args.episodes, seed=seed,
                success_fn=success_rule(rule, threshold),
            )
            seconds = time.perf_counter() - t0
            returns = [h["return"] for h in history]
            state = learner.state()
            runs.append({
                "seed": seed,
                "window_means": windows(returns, args.window),
                "success_rate": float(np.mean([h["success"] for h in history])),
                "cases": int(state["cb_present"].sum()) if "cb_present" in state else None,
                "seconds": seconds,
                "agent_steps": int(sum(h["steps"] for h in history)),
            })
            print(f"{name} seed {seed}: last window {runs[-1]['window_means'][-1]:.2f} "
                  f"(random {result['random']['mean']:.2f}), {seconds:.0f} s", flush=True)
        result["runs"][name] = runs
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "simple_spread.json").write_text(json.dumps(result, indent=1))
    plot(result, args.window, args.out / "simple_spread.png")
    return 0


def plot(result: dict[str, Any], window: int, path: Path) -> None:
    """Mean team return per window, each algorithm (mean over seeds, band = the seeds' range),
    and the random policy's mean as a horizontal line."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for name, runs in result["runs"].items():
        curves = np.array([r["window_means"] for r in runs])
        x = (np.arange(curves.shape[1]) + 1) * window
        ax.plot(x, curves.mean(axis=0), label=name)
        ax.fill_between(x, curves.min(axis=0), curves.max(axis=0), alpha=0.2)
    ax.axhline(result["random"]["mean"], color="k", ls="--", label="random policy")
    ax.set_xlabel("episode")
    ax.set_ylabel(f"team return (mean per {window} episodes)")
    ax.set_title("simple_spread (mpe2), tile-coded tabular learners")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    raise SystemExit(main())
