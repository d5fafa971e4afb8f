"""The measured effect of SPEC 2's sharing scope and SPEC 4 step 7's on-success merge
(docs/decisions.md): each rule against its earlier form, 30 seeds, with `train` directly.

    PYTHONPATH=src python benchmarks/sharing_rules.py [--seeds 30]

Prints one Markdown table per rule: training success (mean over seeds, 95 % normal interval,
sd over seeds), greedy success (SPEC 6.1, every 100 episodes, 5 episodes) and messages per
episode, on the paper preset and three 7 x 7 maps (examples/): one shared target (corridor),
two targets of two agents each (mixed-targets), three separate targets (separate-targets).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import numpy as np

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import ALGORITHMS, LABELS, make_params

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"
SCENARIOS = {
    "paper": "paper",
    "corridor (3 agents, 1 target)": str(EXAMPLES / "corridor.toml"),
    "mixed-targets (4 agents, 2 targets)": str(EXAMPLES / "mixed-targets.toml"),
    "separate-targets (3 agents, 3 targets)": str(EXAMPLES / "separate-targets.toml"),
}
#: Each rule: its parameter, the new default and the earlier rule, and the algorithms it applies to.
RULES: dict[str, tuple[str, str, str, tuple[str, ...]]] = {
    "share_scope": ("share_scope", "same-target", "all", tuple(ALGORITHMS)),
    "merge_shared": ("merge_shared", "on-success", "always", ("dcbrl",)),
}


def measure(scenario: str, algorithm: str, values: dict[str, Any], seeds: list[int]
            ) -> dict[str, float]:
    res = train(load_scenario(scenario), algorithm, make_params(algorithm, values), seeds,
                evaluation=EvalSchedule())
    per_seed = res.records.success.mean(axis=1) * 100
    assert res.evaluations is not None
    sd = float(per_seed.std(ddof=1))
    return {"success": float(per_seed.mean()), "half": 1.96 * sd / np.sqrt(len(seeds)),
            "sd": sd, "greedy": float(res.evaluations.success.mean() * 100),
            "messages": float(res.records.messages.mean())}


def cell(m: dict[str, float]) -> str:
    return (f"{m['success']:.1f} ± {m['half']:.1f} (sd {m['sd']:.1f}) | {m['greedy']:.1f} | "
            f"{m['messages']:.1f}")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    seeds = list(range(ap.parse_args().seeds))
    for rule, (param, new, old, algorithms) in RULES.items():
        print(f"### `{rule}`: `{new}` (default) against `{old}` ({len(seeds)} seeds)\n")
        print(f"| scenario | algorithm | {new}: success % ± 95 % (sd) | greedy % | msgs/ep "
              f"| {old}: success % ± 95 % (sd) | greedy % | msgs/ep |")
        print("| --- | --- | --- | --- | --- | --- | --- | --- |")
        for name, scenario in SCENARIOS.items():
            for alg in algorithms:
                a = measure(scenario, alg, {param: new}, seeds)
                b = measure(scenario, alg, {param: old}, seeds)
                print(f"| {name} | {LABELS[alg]} | {cell(a)} | {cell(b)} |", flush=True)
        print()


if __name__ == "__main__":
    main()
