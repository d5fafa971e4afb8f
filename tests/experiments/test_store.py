"""The store's schemas: schema 3 (arrays per run) read like schema 2 (rows), migration, refusal.

The synthetic stores of conftest.make_store hold the same values in either schema, so what the
report reads from them must be equal; a schema-2 store is read but not written into, unless it
is converted on request (`dcbrl migrate`), after which it reads the same as before.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from conftest import make_store
from dcbrl.cli import main
from dcbrl.experiments.config import ExperimentConfig, plan
from dcbrl.experiments.records import COLUMNS
from dcbrl.experiments.report import load_results, summary_rows
from dcbrl.experiments.runner import run_plan
from dcbrl.experiments.store import (
    ARRAY_DTYPES,
    ResultsStore,
    RunRow,
    StoreError,
    decode,
    encode,
    episodes_sql,
    migrate,
    schema_problem,
)


def _read(folder: Path) -> list[tuple[str, int, dict[str, Any]]]:
    res = load_results(folder / "results.sqlite")
    return [(g.algorithm, r.seed, {k: v.tolist() for k, v in r.arrays.items()})
            for g in res.groups for r in g.runs]


def _store(tmp_path: Path, name: str, schema: int) -> Path:
    folder = tmp_path / name
    folder.mkdir()
    make_store(folder / "results.sqlite", seeds=2, episodes=30, eval_every=10, schema=schema)
    return folder


def test_schema_2_and_3_read_the_same(tmp_path: Path) -> None:
    two, three = _store(tmp_path, "two", 2), _store(tmp_path, "three", 3)
    assert _read(two) == _read(three)
    rows2 = summary_rows(load_results(two / "results.sqlite"))
    rows3 = summary_rows(load_results(three / "results.sqlite"))
    assert [r.metrics for r in rows2] == [r.metrics for r in rows3]
    with episodes_sql(two / "results.sqlite") as a, episodes_sql(three / "results.sqlite") as b:
        query = "SELECT * FROM episodes ORDER BY run_id, episode"
        assert a.execute(query).fetchall() == b.execute(query).fetchall()
        assert len(b.execute(query).fetchall()) == 4 * 2 * 30


def test_a_schema_2_store_is_not_written_into_until_migrated(tmp_path: Path) -> None:
    folder = _store(tmp_path, "old", 2)
    store = folder / "results.sqlite"
    before_bytes, before = store.read_bytes(), _read(folder)
    with sqlite3.connect(store) as db:
        assert schema_problem(db, read=True) is None
        assert "dcbrl migrate" in str(schema_problem(db))
    with pytest.raises(StoreError, match="schema version 2.*dcbrl migrate"):
        ResultsStore(folder).bind("{}", "hash", {})
    assert store.read_bytes() == before_bytes
    assert main(["migrate", str(folder)]) == 0
    with sqlite3.connect(store) as db:
        assert schema_problem(db) is None
        tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    assert "episodes" not in tables and "episode_arrays" in tables
    assert _read(folder) == before
    assert main(["migrate", str(folder)]) == 2  # already converted: a clear refusal


def test_a_migration_that_fails_leaves_the_store_as_it_was(tmp_path: Path) -> None:
    folder = _store(tmp_path, "gap", 2)
    store = folder / "results.sqlite"
    with sqlite3.connect(store) as db:
        db.execute("DELETE FROM episodes WHERE episode = 7 AND seed = 1")
    before = store.read_bytes()
    with pytest.raises(StoreError, match="episodes are not 0..28"):
        migrate(folder)
    assert store.read_bytes() == before


def test_the_arrays_are_little_endian_and_refuse_what_does_not_fit() -> None:
    arrays = {name: (np.arange(4) % 2).astype(dt) for name, dt in COLUMNS.items()}
    blobs = encode(arrays)
    for (name, dtype), blob in zip(ARRAY_DTYPES.items(), blobs, strict=True):
        assert dtype.byteorder in "<|" and len(blob) == 4 * dtype.itemsize
        assert np.array_equal(decode(blob, name, 4), arrays[name])  # type: ignore[arg-type]
    assert decode(blobs[0], "phase", 5) is None and decode("text", "phase", 1) is None
    arrays["phase"] = np.array([0, 2**40, 0, 0], dtype=np.int64)
    with pytest.raises(StoreError, match="phase holds values outside"):
        encode(arrays, "r1")


def test_a_job_is_stored_as_one_row_per_run(tmp_path: Path) -> None:
    p = plan(ExperimentConfig(seeds=3, episodes=7, algorithms={"ma-ql": {}}, save_teams=0))
    run_plan(p, tmp_path, chunk=3, show_progress=False)
    with sqlite3.connect(tmp_path / "results.sqlite") as db:
        (count, episodes), = db.execute("SELECT COUNT(*), SUM(episodes) FROM episode_arrays")
    assert (count, episodes) == (3, 21)
    with episodes_sql(tmp_path / "results.sqlite") as db:
        assert db.execute("SELECT COUNT(*) FROM episodes").fetchone()[0] == 21


def test_a_run_row_is_checked_before_anything_is_written(tmp_path: Path) -> None:
    store = ResultsStore(tmp_path)
    store.bind("{}", "h", {})
    good = {name: np.zeros(3, dtype=dt) for name, dt in COLUMNS.items()}
    bad = dict(good, steps=np.zeros(3))  # floats where integers belong
    rows = [RunRow("a", "ma-ql", 0, "{}", "{}", "{}", 0.0, "0", "x", good),
            RunRow("b", "ma-ql", 1, "{}", "{}", "{}", 0.0, "0", "x", bad)]
    with pytest.raises(StoreError, match="steps"):
        store.write_runs(rows)
    assert store.finished() == set()
    store.close()
