"""Warm speed of two source trees, alternated in one run: `train` at B = 30, one thread.

Each round runs, in a fresh interpreter per tree (its own ``PYTHONPATH`` and kernel cache, warmed
by an untimed first call), ``train(paper preset, algorithm, defaults, 30 seeds, EPISODES)`` a few
times and keeps the least CPU time; the rounds alternate the trees so that both see the same
machine load. Printed: agent-steps per CPU second of each tree and the ratio, per round and the
median over rounds. Issue 26's target: each algorithm within 20 % of the reference tree.

    python benchmarks/warm_speed.py --a /path/to/main/src --b src [--rounds 5]
    python benchmarks/warm_speed.py --a ... --b ... --params '{"safety": "learned"}'

`--params` (JSON) sets parameters of every algorithm (a feature off the paper's path: a
defence, a safety rule), `--faults` (JSON) `train`'s faulty senders, `--scenario` another preset.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
from pathlib import Path

EPISODES = 3000
CALLS = 5

CHILD = """
import json, sys, time
from dcbrl.envs.resolve import load_any_scenario as load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params
sc, out = load_scenario(sys.argv[5]), {}
for alg in sys.argv[1].split(","):
    p = make_params(alg, json.loads(sys.argv[4]))
    train(sc, alg, p, [0, 1], 2, faults=[tuple(f) for f in json.loads(sys.argv[6])])  # untimed
    best = float("inf")
    for _ in range(int(sys.argv[3])):
        t = time.process_time()
        res = train(sc, alg, p, list(range(30)), int(sys.argv[2]),
                    faults=[tuple(f) for f in json.loads(sys.argv[6])])
        best = min(best, time.process_time() - t)
    out[alg] = int(res.records.steps.sum()) / best
print(json.dumps(out))
"""


def measure(src: Path, cache: Path, algorithms: str, params: str = "{}",
            scenario: str = "paper", faults: str = "[]", episodes: int = EPISODES
            ) -> dict[str, float]:
    """Agent-steps per CPU second of each algorithm with the package at `src`."""
    env = {**os.environ, "PYTHONPATH": str(src), "DCBRL_CACHE_DIR": str(cache)}
    done = subprocess.run([sys.executable, "-c", CHILD, algorithms, str(episodes), str(CALLS),
                           params, scenario, faults],
                          capture_output=True, text=True, env=env, check=True)
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--a", type=Path, required=True, help="reference tree's src folder")
    ap.add_argument("--b", type=Path, required=True, help="candidate tree's src folder")
    ap.add_argument("--cache-a", type=Path, default=None)
    ap.add_argument("--cache-b", type=Path, default=None)
    ap.add_argument("--algorithms", default="ma-ql,dcbrl")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--params", default="{}", help="JSON: parameters of every algorithm")
    ap.add_argument("--scenario", default="paper", help="a grid or rover preset")
    ap.add_argument("--episodes", type=int, default=EPISODES)
    ap.add_argument("--faults", default="[]",
                    help='JSON: train\'s faults, e.g. [[[0], "inverted", 0]]')
    args = ap.parse_args()
    home = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache") / "dcbrl"
    ratios: dict[str, list[float]] = {}
    for r in range(args.rounds):
        a = measure(args.a, args.cache_a or home, args.algorithms, args.params, args.scenario,
                    args.faults, args.episodes)
        b = measure(args.b, args.cache_b or home, args.algorithms, args.params, args.scenario,
                    args.faults, args.episodes)
        cells = []
        for alg in a:
            ratios.setdefault(alg, []).append(b[alg] / a[alg])
            cells.append(f"{alg}: a {a[alg] / 1e6:.2f} M/s, b {b[alg] / 1e6:.2f} M/s, "
                         f"b/a {b[alg] / a[alg]:.2f}")
        print(f"round {r + 1}: " + " | ".join(cells), flush=True)
    for alg, values in ratios.items():
        print(f"{alg}: median b/a {statistics.median(values):.2f} "
              f"(range {min(values):.2f}-{max(values):.2f}, {len(values)} rounds)")


if __name__ == "__main__":
    main()
