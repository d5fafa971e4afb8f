"""Not speed: DCBRL on ridge-8 under the faults study's settings, one line per seed.

The study's cells report a mean over 20 seeds; with several liars the runs are bimodal (most
reach 85-98 %, some collapse below 15 % and stay there), so the mean is mostly the share of
runs that collapse. This prints each seed's success over all episodes and over the last 200,
and how many of the honest agents' cases came from liars at the end (docs/faults.md).

    PYTHONPATH=src python benchmarks/faults_seeds.py --kind random-cases --liars 3 --first 100
"""

from __future__ import annotations

import argparse

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--defence", default="beta-filter")
    ap.add_argument("--kind", default="random-cases")
    ap.add_argument("--liars", type=int, default=3)
    ap.add_argument("--seeds", type=int, default=20)
    ap.add_argument("--first", type=int, default=0, help="the first seed")
    ap.add_argument("--merge-shared", default="always", choices=("always", "on-success"))
    ap.add_argument("--liar-finder", default="self", choices=("self", "honest"),
                    help='what a liar names as the finder in "beta-finder" case messages')
    args = ap.parse_args()
    params = make_params("dcbrl", {"sender_trust": args.defence, "sender_trust_forget": 0.95,
                                   "safety": "sensed", "outcome": "own",
                                   "merge_shared": args.merge_shared})
    liars = tuple(range(args.liars))
    start = 300 if args.kind == "sleeper" else 0
    kind = "inverted" if args.kind == "sleeper" else args.kind
    seeds = list(range(args.first, args.first + args.seeds))
    res = train(load_scenario("ridge-8"), "dcbrl", params, seeds,
                faults=[(liars, kind, start, args.liar_finder)] if liars else [], threads=None)
    team = res.learner.team
    print("| seed | success % | last 200 episodes % | honest agents' cases from liars |")
    print("| --- | --- | --- | --- |")
    for b, seed in enumerate(seeds):
        success = res.records.success[b]
        held = team.cases.cb.present[b, len(liars):]
        origin = team.trust.origin[b, len(liars):]
        from_liars = int(((origin >= 0) & (origin < len(liars)) & held).sum())
        print(f"| {seed} | {100 * success.mean():.1f} | {100 * success[-200:].mean():.1f} | "
              f"{from_liars} |")
    print(f"\nmean {100 * res.records.success.mean():.1f} %")


if __name__ == "__main__":
    main()
