"""Issue 14's measures (`issue14_targets.py`) for DCBRL on features only, with learner parameter
sets that cells refuse (theta > 0: similarity retrieval over vector cases, SPEC 6.5).

    PYTHONPATH=src python benchmarks/issue14_theta.py lander-32 '[{"theta": 0.5}]'
    PYTHONPATH=src python benchmarks/issue14_theta.py mars-crater \\
        '[{"outcome": "own", "safety": "sensed", "theta": 0.5}]'

Prints one JSON line per parameter set: mean training success, the last 500 episodes' success,
the episodes to 50 % rolling success per seed, and the final case-base size (mean over seeds).
"""

from __future__ import annotations

import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from dcbrl.experiments.loop import train
from dcbrl.learners import make_params
from issue14_targets import SEEDS, first_reaching, observing


def main(name: str, sets: list[dict[str, object]]) -> None:
    for extra in sets:
        sc = observing(name, "features")
        t0 = time.perf_counter()
        rec = train(sc, "dcbrl", make_params("dcbrl", extra), SEEDS, channel=sc.channel).records
        print(json.dumps({
            "preset": name, "observation": "features", "params": extra,
            "success": round(float(rec.success.mean()), 4),
            "success_last_500": round(float(rec.success[:, -500:].mean()), 4),
            "episodes_to_50pct": [first_reaching(s) for s in rec.success],
            "cb_size_final_mean": float(rec.cb_size[:, -1].mean()),
            "seconds": round(time.perf_counter() - t0, 1),
        }), flush=True)


if __name__ == "__main__":
    main(sys.argv[1], json.loads(sys.argv[2]) if len(sys.argv) > 2 else [{"theta": 0.5}])
