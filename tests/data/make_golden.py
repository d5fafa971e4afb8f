"""Regenerate `golden_records.npz`: per-episode records and final learner state of fixed runs.

The file pins the results of the four algorithms so that speed work cannot change them
(issue 6): `tests/experiments/test_golden.py` recomputes every case and compares bit for bit.
Regenerate only when a rule changes on purpose, and say so in the commit:
    .venv/bin/python tests/data/make_golden.py
Re-made for issue 11 (SPEC 2's sharing scope, SPEC 4 step 7's merge after a success);
`golden_records_v1.npz` keeps the DCBRL records of before, which `OLD_RULES` reproduce. Issue 27
added the `SAFETY` cases (SPEC 6.3's masked max); every earlier case was left as it was.
"""

from __future__ import annotations

import hashlib
from pathlib import Path
from typing import Any

import numpy as np

from dcbrl.comms.config import ChannelConfig
from dcbrl.envs.scenario import Scenario, load_scenario, parse_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import ALGORITHMS, make_params

HERE = Path(__file__).parent
SEEDS = [0, 5, 11]
EPISODES = 120

#: 3 agents with collisions, neighbour observations, a stay action and team targets.
RICH: dict[str, Any] = {
    "name": "rich", "width": 6, "height": 5, "max_steps": 40,
    "agents": [
        {"start": [0, 0], "target": [4, 5]},
        {"start": [0, 5], "target": [4, 0]},
        {"start": [0, 2], "target": [4, 2]},
    ],
    "phases": [
        {"episodes": 60, "obstacles": [[2, 1], [2, 2], [2, 4]]},
        {"episodes": 60, "obstacles": [[2, 0], [2, 3], [2, 5]]},
    ],
    "options": {"collisions": True, "observation": "cell+neighbors", "stay_action": True,
                "targets": "team"},
}


def scenarios() -> dict[str, Scenario]:
    return {
        "paper": load_scenario("paper"),
        "corridor": load_scenario(HERE.parent.parent / "examples" / "corridor.toml"),
        "rich": parse_scenario(RICH),
    }


CHANNELS = {
    "perfect": ChannelConfig(),
    "faulty": ChannelConfig(delay=2, drop=0.3, range=3),
}
PARAMS: dict[str, dict[str, Any]] = {
    "dcbrl": {"q_update": "solver-only", "p_cb": 0.7},
    "ma-ql": {"consensus": "as-printed"},
    "ma-lql": {},
    "ma-hql": {"dtype": "float32"},
}


#: Safety cases (SPEC 6.3, the TD target's max over the allowed moves), added for issue 27:
#: sensed and learned hazards, for a baseline and DCBRL, on the paper preset.
SAFETY: tuple[tuple[str, dict[str, Any]], ...] = (
    ("ma-ql", {"safety": "sensed"}), ("dcbrl", {"safety": "sensed"}),
    ("ma-lql", {"safety": "learned"}), ("dcbrl", {"safety": "learned"}),
)


def cases() -> list[tuple[str, str, str, dict[str, Any]]]:
    out = []
    for sc in scenarios():
        for ch in CHANNELS:
            for alg in ALGORITHMS:
                out.append((sc, ch, alg, {}))
                if PARAMS[alg] and sc == "paper":
                    out.append((sc, ch, alg, PARAMS[alg]))
            if sc == "paper":
                out += [(sc, ch, alg, values) for alg, values in SAFETY]
    return out


def key(sc: str, ch: str, alg: str, params: dict[str, Any]) -> str:
    tag = ",".join(f"{k}={v}" for k, v in sorted(params.items())) or "default"
    return f"{sc}|{ch}|{alg}|{tag}"


#: The state arrays the digest covers: the tables and the case bases (the sender reputation,
#: saved since team-file version 3, is not pinned here: the records pin its effect).
PINNED_STATE = ("q", "temperature", "cb_present", "cb_action", "cb_tv", "cb_er")


def compute(sc: str, ch: str, alg: str, params: dict[str, Any]) -> dict[str, np.ndarray]:
    scenario = scenarios()[sc]
    res = train(scenario, alg, make_params(alg, params), SEEDS, EPISODES, CHANNELS[ch])
    out = {f: np.asarray(getattr(res.records, f)) for f in
           ("phase", "success", "team_return", "steps", "messages", "bytes", "cb_size")}
    digest = hashlib.sha256()
    for name, arr in sorted(res.learner.state().items()):
        if name not in PINNED_STATE:
            continue
        digest.update(name.encode())
        digest.update(np.ascontiguousarray(arr).tobytes())
    out["state_sha256"] = np.frombuffer(digest.digest(), dtype=np.uint8)
    return out


#: The rules before SPEC 2's sharing scope and SPEC 4 step 7's on-success merge: with these
#: options the DCBRL cases must give `golden_records_v1.npz` (the records made before them).
OLD_RULES: dict[str, dict[str, Any]] = {
    alg: {"share_scope": "all", **({"merge_shared": "always"} if alg == "dcbrl" else {})}
    for alg in ALGORITHMS
}


def old_rule_cases() -> list[tuple[str, str, str, dict[str, Any]]]:
    """The cases `golden_records_v1.npz` pins under `OLD_RULES`: DCBRL's, the records that the
    new rules moved (the baselines' scenarios here have one target or team targets, where the
    scope changes nothing), on the perfect channel: with a delay, messages in flight at an
    episode's end now arrive before its end (SPEC 2), which has no old-rule option."""
    return [c for c in cases() if c[2] == "dcbrl" and c[1] == "perfect" and "safety" not in c[3]]


def main() -> None:
    arrays: dict[str, np.ndarray] = {}
    for case in cases():
        k = key(*case)
        for name, arr in compute(*case).items():
            arrays[f"{k}/{name}"] = arr
        print(k)
    np.savez_compressed(HERE / "golden_records.npz", **arrays)


if __name__ == "__main__":
    main()
