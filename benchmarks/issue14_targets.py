"""Issue 14's targets, measured: cells against features for DCBRL (and the baselines) through
`train`, with the default learner parameters of this commit (nothing tuned).

    PYTHONPATH=src python benchmarks/issue14_targets.py lander   # episodes to 50 % success
    PYTHONPATH=src python benchmarks/issue14_targets.py mars     # case-base size and success
    PYTHONPATH=src python benchmarks/issue14_targets.py paper    # where features may lose
    PYTHONPATH=src python benchmarks/issue14_targets.py mars '{"outcome": "own"}'  # parameters

An optional JSON object of learner parameters applies to every algorithm (default: none).
Prints one JSON line per (preset, algorithm, observation): the mean training success, the
first episode at which the 100-episode rolling success reaches 50 % per seed (null: never),
and DCBRL's final case-base size (cases over the team), per seed and on average.
"""

from __future__ import annotations

import json
import sys
import time

import numpy as np

from dcbrl.envs.scenario import Scenario, load_scenario, parse_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import ALGORITHMS, make_params

SEEDS = (0, 1, 2, 3, 4)
WINDOW = 100


def observing(name: str, observation: str) -> Scenario:
    data = load_scenario(name).model_dump(mode="json")
    data["options"] = {**data["options"], "observation": observation}
    return parse_scenario(data)


def first_reaching(success: np.ndarray, level: float = 0.5) -> int | None:
    """First episode (1-based count) at which the rolling WINDOW-episode mean reaches `level`."""
    if success.size < WINDOW:
        return None
    rolling = np.convolve(success.astype(float), np.ones(WINDOW) / WINDOW, mode="valid")
    hit = np.flatnonzero(rolling >= level)
    return int(hit[0]) + WINDOW if hit.size else None


def measure(name: str, algorithms: tuple[str, ...], overrides: dict[str, object]) -> None:
    for algorithm in algorithms:
        params = make_params(algorithm, overrides)
        for observation in ("cell", "features"):
            sc = observing(name, observation)
            t0 = time.perf_counter()
            res = train(sc, algorithm, params, SEEDS, channel=sc.channel)
            rec = res.records
            print(json.dumps({
                "preset": name, "algorithm": algorithm, "observation": observation,
                "params": overrides,
                "episodes": int(rec.success.shape[1]), "seeds": len(SEEDS),
                "success": round(float(rec.success.mean()), 4),
                "success_last_500": round(float(rec.success[:, -500:].mean()), 4),
                "episodes_to_50pct": [first_reaching(s) for s in rec.success],
                "cb_size_final": [int(c) for c in rec.cb_size[:, -1]],
                "cb_size_final_mean": float(rec.cb_size[:, -1].mean()),
                "seconds": round(time.perf_counter() - t0, 1),
            }), flush=True)


if __name__ == "__main__":
    which = sys.argv[1] if len(sys.argv) > 1 else "lander"
    given = json.loads(sys.argv[2]) if len(sys.argv) > 2 else {}
    if which == "lander":
        measure("lander-32", ("dcbrl",), given)
    elif which == "mars":
        measure("mars-crater", ("dcbrl",), given)
    elif which == "paper":
        measure("paper", tuple(ALGORITHMS), given)
    else:
        raise SystemExit(f"unknown target {which!r}: lander, mars or paper")
