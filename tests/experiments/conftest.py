"""A synthetic results store that follows docs/results-store.md exactly, for the report tests.

The data are made up but plausible: each (algorithm, seed) has a success probability per phase,
successful episodes take the shortest-path floor plus a few extra steps, DCBRL's case base grows
and its runs send fewer messages. Nothing here calls the runner: the tests only rely on the schema.
"""

from __future__ import annotations

import hashlib
import json
import sqlite3
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dcbrl.experiments.records import COLUMNS
from dcbrl.experiments.store import APPLICATION_ID, _create_sql, encode

#: The documented schemas (docs/results-store.md), as the store creates them: the episode
#: columns follow `EpisodeRecords`, so fields added there (hits, interventions) are filled below
#: too. Schema 3 is what dcbrl writes; schema 2 (one row per episode) what it still reads.
SCHEMAS = {v: ";\n".join(_create_sql(v)) + ";" for v in (2, 3)}

ALGOS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")
#: Success probability per phase of each algorithm in the synthetic data.
BASE = {"dcbrl": (0.9, 0.85, 0.8), "ma-ql": (0.8, 0.75, 0.6), "ma-lql": (0.55, 0.5, 0.4),
        "ma-hql": (0.45, 0.4, 0.3)}
SHORTEST = [[6, 6], [6, 6], [8, 6]]


def make_store(
    path: Path,
    *,
    scenario_name: str = "paper",
    algorithms: Sequence[str] = ALGOS,
    seeds: int = 3,
    episodes: int = 60,
    variants: Mapping[str, Sequence[dict[str, Any]]] | None = None,
    extra_runs: Sequence[dict[str, Any]] = (),
    eval_every: int = 0,
    schema: int = 3,
) -> Path:
    """Write a store at `path` (3 equal phases) and return the path.

    `variants` maps an algorithm to its swept values (one dict per variant); an algorithm not in it
    has the single variant ``{}``. A ``p_cb`` value scales DCBRL's success probability. With
    `eval_every` > 0 each run has 5 greedy evaluation episodes (SPEC 6.1) after every
    `eval_every` episodes, succeeding with the run's success probability raised by 0.1.
    `schema` 2 writes the episodes one row each (`episodes`), 3 one array per field.
    """
    n_phases = len(SHORTEST)
    per_phase = episodes // n_phases
    scenario = {
        "name": scenario_name, "description": "synthetic test scenario", "width": 5, "height": 5,
        "max_steps": 100,
        "agents": [{"start": [0, 0], "target": [4, 2]}, {"start": [0, 4], "target": [4, 2]}],
        "phases": [{"episodes": per_phase, "obstacles": [], "generator": None}] * n_phases,
    }
    config = json.dumps({"synthetic": True, "episodes": episodes}, sort_keys=True)
    con = sqlite3.connect(path)
    con.executescript(SCHEMAS[schema])
    if schema == 3:  # schema 2 as made before the identity pragmas: known by tables and meta
        con.execute(f"PRAGMA application_id = {APPLICATION_ID}")
        con.execute(f"PRAGMA user_version = {schema}")
    con.executemany("INSERT INTO meta VALUES (?, ?)", [
        ("schema_version", str(schema)), ("config", config),
        ("config_hash", hashlib.sha256(config.encode()).hexdigest()),
        ("scenario", json.dumps(scenario)), ("shortest_paths", json.dumps(SHORTEST)),
        ("created", "2024-06-01T12:00:00+00:00"),
    ])
    channel = {"delay": 0, "drop": 0.0, "range": None}
    for algo in algorithms:
        for variant in (variants or {}).get(algo, [{}]):
            for seed in range(seeds):
                _insert_run(con, algo, variant, seed, episodes, per_phase, channel, eval_every,
                            schema)
    for row in extra_runs:
        con.execute("INSERT INTO runs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)", tuple(row.values()))
    con.commit()
    con.close()
    return path


def _insert_run(
    con: sqlite3.Connection, algo: str, variant: dict[str, Any], seed: int, episodes: int,
    per_phase: int, channel: dict[str, Any], eval_every: int = 0, schema: int = 3,
) -> None:
    params: dict[str, Any] = {"alpha": 0.1, "gamma": 0.95, "epsilon": 0.1}
    if algo == "dcbrl":
        params |= {"p_cb": 0.9, "trust_min": 0.3}
    params |= {k: v for k, v in variant.items() if not k.startswith("channel.")}
    run_id = hashlib.sha256(json.dumps([algo, variant, seed], sort_keys=True).encode()).hexdigest()
    run_id = run_id[:20]
    rng = np.random.default_rng([seed, int(run_id, 16) % 2**32])
    scale = float(variant.get("p_cb", 1.0))
    rows = []
    evals = []
    cb = 0
    for e in range(episodes):
        phase = min(e // per_phase, len(SHORTEST) - 1)
        p = BASE[algo][phase] * scale * (0.9 + 0.2 * rng.random())
        ok = bool(rng.random() < p)
        floor = sum(SHORTEST[phase])
        steps = floor + int(rng.geometric(0.3)) - 1 if ok else int(rng.integers(2, 30))
        ret = (200.0 - steps) if ok else (-100.0 - steps)
        msgs = int(rng.integers(0, steps + 1)) if algo == "dcbrl" else steps
        if algo == "dcbrl":
            cb = min(25, cb + int(ok))
        hits = 0 if ok else int(rng.integers(0, 2))
        row = {"phase": phase, "success": int(ok), "team_return": ret, "steps": steps,
               "messages": msgs, "bytes": msgs * 24, "cb_size": cb, "hits": hits,
               "interventions": int(rng.integers(0, 3))}
        rows.append((run_id, algo, seed, e, *(row[name] for name in COLUMNS)))
        if eval_every and (e + 1) % eval_every == 0:
            for _ in range(5):
                g = bool(rng.random() < min(1.0, p + 0.1))
                evals.append((run_id, e + 1, phase, int(g), 190.0 if g else -110.0, steps))
    con.execute("INSERT INTO runs VALUES (?,?,?,?,?,?,?,?,?,?,?,?)", (
        run_id, algo, seed, json.dumps(params, sort_keys=True),
        json.dumps(variant, sort_keys=True), json.dumps(channel, sort_keys=True), episodes,
        "done", 0.5, "0.1.0", "abc1234", "2024-06-01T12:01:00+00:00",
    ))
    if schema == 2:
        con.executemany(f"INSERT INTO episodes VALUES ({', '.join('?' * len(rows[0]))})", rows)
    else:
        arrays = {name: np.array([r[4 + i] for r in rows], dtype=dt)
                  for i, (name, dt) in enumerate(COLUMNS.items())}
        con.execute(f"INSERT INTO episode_arrays VALUES ({', '.join('?' * (4 + len(COLUMNS)))})",
                    (run_id, algo, seed, episodes, *encode(arrays, run_id)))
    con.executemany("INSERT INTO evaluations VALUES (?, ?, ?, ?, ?, ?)", evals)


@pytest.fixture(scope="module")
def store_factory(tmp_path_factory: pytest.TempPathFactory) -> Callable[..., Path]:
    """Call with make_store's keyword arguments; returns a new experiment folder with the store."""

    def build(**kwargs: Any) -> Path:
        out = tmp_path_factory.mktemp("exp")
        make_store(out / "results.sqlite", **kwargs)
        return out

    return build
