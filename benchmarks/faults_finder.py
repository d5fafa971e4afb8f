"""Not speed: DCBRL's "beta-finder" defences on ridge-8, liars naming themselves or others.

The faults study runs liars that name themselves as the finder of the cases they corrupt (the
default fault model, `comms.faults`); with ``--liar-finder honest`` (the default here) this runs
the attack the finder field opens: each liar names a uniform random honest teammate (a
fault's fourth element, `train(faults=[(agents, kind, start, "honest")])`); with
``--liar-finder self`` it runs the study's DCBRL cells directly (the same numbers, DCBRL only,
without the baselines' cells; `dcbrl study faults --liar-finder` runs either as a study). Same
settings as the study's ridge-8 cells (safety "sensed", outcome "own", merge "always",
forgetting 0.95, 20 seeds x 1000 episodes, the first k agents faulty, a sleeper inverted from
episode 300); losses against the undefended honest team of the same seeds; SPEC 6.4's metrics
by the study's own `trust_metrics`. Writes one JSON row per cell (docs/faults.md):

    PYTHONPATH=src python benchmarks/faults_finder.py --first 0 --out docs/data/x.json
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

import numpy as np

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.experiments.studies.faults import SLEEPER_START, trust_metrics
from dcbrl.learners import make_params

KINDS = ("silent", "random-cases", "inverted", "inflated", "sleeper")


def run(defence: str, liars: int, kind: str, seeds: list[int], liar_finder: str
        ) -> dict[str, Any]:
    """One cell: success (mean over seeds of each run's rate), runs below 50 %, the metrics."""
    params = make_params("dcbrl", {"sender_trust": defence, "sender_trust_forget": 0.95,
                                   "safety": "sensed", "outcome": "own",
                                   "merge_shared": "always"})
    start = SLEEPER_START if kind == "sleeper" else 0
    lie = "inverted" if kind == "sleeper" else kind
    agents = tuple(range(liars))
    res = train(load_scenario("ridge-8"), "dcbrl", params, seeds,
                faults=[(agents, lie, start, liar_finder)] if liars else [], threads=2)
    per_run = res.records.success.mean(axis=1)
    row: dict[str, Any] = {"defence": defence, "liars": liars, "kind": kind if liars else "none",
                           "liar_finder": liar_finder, "seeds": [seeds[0], seeds[-1]],
                           "success": float(per_run.mean()),
                           "runs_below_50": int((per_run < 0.5).sum())}
    row |= trust_metrics(res.learner.team.trust.distrusted_at, None, agents, start=start)
    return row


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--first", type=int, default=0, help="the first seed")
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--defences", default="beta-finder,beta-finder-both")
    ap.add_argument("--liars", default="1,3", help="comma-separated liar counts")
    ap.add_argument("--kinds", default=",".join(KINDS[1:]), help="comma-separated kinds")
    ap.add_argument("--liar-finder", default="honest", choices=("self", "honest"))
    ap.add_argument("--out", type=Path, help="write the rows as JSON here")
    args = ap.parse_args()
    seeds = list(range(args.first, args.first + args.seeds))
    honest = run("none", 0, "none", seeds, "self")["success"]
    rows = []
    for defence in args.defences.split(","):
        row = run(defence, 0, "none", seeds, "self")  # the defence's honest team
        row["loss_points"] = 100 * (honest - row["success"])
        rows.append(row)
        print(f"{defence} honest team: success {100 * row['success']:.1f} %, honest pairs "
              f"distrusted: {100 * row['honest_pairs_distrusted']:.1f} %", flush=True)
        for liars in (int(k) for k in args.liars.split(",")):
            for kind in args.kinds.split(","):
                row = run(defence, liars, kind, seeds, args.liar_finder)
                row["loss_points"] = 100 * (honest - row["success"])
                rows.append(row)
                print(f"{defence} {liars}/8 {kind} (liars name {args.liar_finder}): "
                      f"success {100 * row['success']:.1f} %, loss {row['loss_points']:.1f}, "
                      f"runs < 50 %: {row['runs_below_50']}, liar pairs caught within 100: "
                      f"{100 * row['liar_pairs_distrusted_within_100']:.1f} %, honest pairs "
                      f"distrusted: {100 * row['honest_pairs_distrusted']:.1f} %", flush=True)
    if args.out:
        args.out.write_text(json.dumps({"honest_undefended": honest, "rows": rows}, indent=1,
                                       default=lambda x: x.item() if isinstance(x, np.generic)
                                       else x) + "\n")


if __name__ == "__main__":
    main()
