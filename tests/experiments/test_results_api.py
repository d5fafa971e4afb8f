"""`dcbrl.results`: the runs, episodes and evaluations of a store as NumPy arrays and tables.

Here beside the synthetic stores (conftest.make_store) it reads; every value is checked against
the store's own SQL view (`store.episodes_sql`, the `evaluations` and `runs` tables).
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from conftest import make_store
from dcbrl.experiments.records import COLUMNS, EVAL_COLUMNS
from dcbrl.experiments.store import episodes_sql
from dcbrl.results import RUN_KEYS, ResultsError, load

StoreFactory = Callable[..., Path]


def test_load_gives_each_run_with_its_stored_values(store_factory: StoreFactory) -> None:
    out = store_factory(seeds=2, episodes=30, eval_every=10)
    res = load(out)
    assert res.folder == out and res.scenario_name == "paper" and res.n_phases == 3
    assert len(res.runs) == 8
    with episodes_sql(out / "results.sqlite") as db:
        for run in res.runs:
            assert run.episodes is not None and run.evaluations is not None
            rows = db.execute(f"SELECT {', '.join(COLUMNS)} FROM episodes WHERE run_id = ? "
                              "ORDER BY episode", (run.run_id,)).fetchall()
            for i, name in enumerate(COLUMNS):
                assert run.episodes[name].tolist() == [r[i] for r in rows], name
            ev = db.execute(f"SELECT {', '.join(EVAL_COLUMNS)} FROM evaluations WHERE "
                            "run_id = ? ORDER BY rowid", (run.run_id,)).fetchall()
            for i, name in enumerate(EVAL_COLUMNS):
                assert run.evaluations[name].tolist() == [r[i] for r in ev], name
            assert run.n_episodes == len(rows) == 30


def test_the_tables_are_tidy_with_the_runs_keys_first(store_factory: StoreFactory) -> None:
    out = store_factory(seeds=2, episodes=30, eval_every=10, algorithms=("dcbrl", "ma-ql"),
                        variants={"dcbrl": [{"p_cb": 0.5}, {"p_cb": 0.9}]})
    res = load(out)
    episodes = res.table("episodes")
    assert list(episodes)[:6] == [*RUN_KEYS, "variant.p_cb"]
    assert len(episodes["run_id"]) == 6 * 30
    assert set(episodes["variant.p_cb"].tolist()) == {0.5, 0.9, None}  # MA-QL swept nothing
    assert episodes["episode"].dtype == np.int64 and episodes["team_return"].dtype == np.float64
    labels = set(episodes["label"].tolist())
    assert labels == {"DCBRL p_cb=0.5", "DCBRL p_cb=0.9", "MA-QL"}
    runs = res.table("runs")
    assert len(runs["run_id"]) == 6 and runs["episodes"].tolist() == [30] * 6
    assert runs["evaluation_episodes"].tolist() == [15] * 6
    assert all(json.loads(p)["alpha"] == 0.1 for p in runs["params"])
    evaluations = res.table("evaluations")
    assert len(evaluations["run_id"]) == 6 * 15
    with pytest.raises(ValueError, match="unknown table"):
        res.table("cases")  # type: ignore[arg-type]


def test_schema_2_and_3_give_the_same_tables(tmp_path: Path) -> None:
    tables = []
    for schema in (2, 3):
        folder = tmp_path / f"s{schema}"
        folder.mkdir()
        make_store(folder / "results.sqlite", seeds=2, episodes=30, eval_every=10, schema=schema)
        tables.append({t: load(folder).table(t) for t in ("episodes", "evaluations")})
    for name in ("episodes", "evaluations"):
        a, b = tables[0][name], tables[1][name]
        assert list(a) == list(b)
        for col in a:
            assert a[col].dtype == b[col].dtype, col
            assert a[col].tolist() == b[col].tolist(), col


def test_frame_is_the_table_as_a_dataframe(store_factory: StoreFactory) -> None:
    pd = pytest.importorskip("pandas")
    res = load(store_factory(seeds=2, episodes=30))
    df = res.frame("episodes")
    assert isinstance(df, pd.DataFrame)
    table = res.table("episodes")
    assert list(df.columns) == list(table)
    assert df["success"].tolist() == table["success"].tolist()
    assert df.groupby("algorithm")["success"].mean()["dcbrl"] == pytest.approx(
        float(np.mean(table["success"][table["algorithm"] == "dcbrl"])))


def test_load_refuses_what_is_not_a_store(tmp_path: Path) -> None:
    with pytest.raises(ResultsError, match="no results store here"):
        load(tmp_path)
    (tmp_path / "results.sqlite").write_bytes(b"not a database at all, just text........")
    with pytest.raises(ResultsError, match="not an SQLite database"):
        load(tmp_path)
    other = tmp_path / "other.sqlite"
    con = sqlite3.connect(other)
    con.execute("CREATE TABLE meta (name TEXT, val TEXT)")
    con.commit()
    con.close()
    with pytest.raises(ResultsError, match="not a dcbrl results store"):
        load(other)


@pytest.mark.parametrize("value", [b"\x00\x01\x02\x03\x04", 5, 1.5])
def test_a_json_column_holding_no_text_is_named(store_factory: StoreFactory,
                                                  value: object) -> None:
    """runs.variant as a BLOB or a number (a corrupt or hand-edited store) is refused by name,
    not a UnicodeDecodeError from json (found by the store fuzzer); a number becomes text by
    the column's TEXT affinity, and is then no JSON object."""
    import shutil

    src = store_factory(seeds=1, episodes=30)
    folder = src.parent / f"corrupt-{type(value).__name__}"
    shutil.copytree(src, folder)
    with sqlite3.connect(folder / "results.sqlite") as con:
        con.execute("UPDATE runs SET variant = ?", (value,))
    with pytest.raises(ResultsError,
                       match=r"runs\.variant of \S+ (holds bytes .*not JSON text|is not a JSON)"):
        load(folder)
