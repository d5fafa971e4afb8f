"""`dcbrl export`: every exported number is the store's, read back from each format."""

from __future__ import annotations

import csv
import json
import sqlite3
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from dcbrl import ENV_ID
from dcbrl.experiments.export import ExportError, algorithm_name, export, marl_eval, task_name
from dcbrl.experiments.records import COLUMNS, EVAL_COLUMNS
from dcbrl.experiments.store import episodes_sql
from dcbrl.results import load

StoreFactory = Callable[..., Path]


@pytest.fixture(scope="module")
def swept(store_factory: StoreFactory) -> Path:
    return store_factory(seeds=2, episodes=30, eval_every=10, algorithms=("dcbrl", "ma-ql"),
                         variants={"dcbrl": [{"p_cb": 0.5}, {"p_cb": 0.9}],
                                   "ma-ql": [{"channel.delay": 0}, {"channel.delay": 2}]})


def _store_rows(folder: Path) -> dict[str, list[dict[str, Any]]]:
    """The store's rows by SQL alone (not through dcbrl.results): runs, episodes, evaluations,
    each with its run's algorithm, seed and variant."""
    with episodes_sql(folder / "results.sqlite") as db:
        db.row_factory = sqlite3.Row
        runs = [dict(r) for r in db.execute("SELECT * FROM runs ORDER BY run_id")]
        by_id = {r["run_id"]: r for r in runs}
        episodes = [dict(r) for r in db.execute("SELECT * FROM episodes ORDER BY run_id, episode")]
        evaluations = [dict(r) | {"order": i} for i, r in enumerate(
            db.execute("SELECT * FROM evaluations ORDER BY rowid"))]
    for row in episodes + evaluations:
        row["variant"] = json.loads(by_id[row["run_id"]]["variant"])
        row["algorithm"] = by_id[row["run_id"]]["algorithm"]
        row["seed"] = by_id[row["run_id"]]["seed"]
    return {"runs": runs, "episodes": episodes, "evaluations": evaluations}


def _parse(text: str, like: Any) -> Any:
    """A CSV cell as the type of the store's value `like`."""
    if like is None:
        return None if text == "" else text
    if isinstance(like, bool):
        return text == "true"
    return type(like)(text)


def _check_rows(exported: list[dict[str, Any]], stored: list[dict[str, Any]],
                columns: list[str], *, text: bool) -> None:
    """Each exported row equals its stored row in every column (both sorted the same way)."""
    assert len(exported) == len(stored)
    for got, want in zip(exported, stored, strict=True):
        for col in columns:
            value = _parse(got[col], want[col]) if text else got[col]
            assert value == want[col] and type(value) is type(want[col]), (col, got, want)
        for key, v in want["variant"].items():
            cell = got[f"variant.{key}"]
            assert (_parse(cell, v) if text else cell) == v


def _sorted(rows: list[dict[str, Any]], table: str) -> list[dict[str, Any]]:
    if table == "episodes":
        return sorted(rows, key=lambda r: (r["run_id"], int(r["episode"])))
    return sorted(rows, key=lambda r: r["run_id"])  # evaluations: stable within a run


def test_csv_holds_every_stored_number(swept: Path, tmp_path: Path) -> None:
    written = export(load(swept), "csv", tmp_path / "x")
    assert sorted(p.name for p in written) == ["episodes.csv", "evaluations.csv", "runs.csv"]
    stored = _store_rows(swept)
    tables = {}
    for name in ("runs", "episodes", "evaluations"):
        with (tmp_path / "x" / f"{name}.csv").open(newline="", encoding="utf-8") as f:
            tables[name] = list(csv.DictReader(f))
    _check_rows(_sorted(tables["episodes"], "episodes"), stored["episodes"],
                ["run_id", "algorithm", "seed", "episode", *COLUMNS], text=True)
    evaluations = sorted(tables["evaluations"], key=lambda r: r["run_id"])
    want = sorted(stored["evaluations"], key=lambda r: (r["run_id"], r["order"]))
    _check_rows(evaluations, want, ["run_id", "algorithm", "seed", *EVAL_COLUMNS], text=True)
    runs = sorted(tables["runs"], key=lambda r: r["run_id"])
    for got, row in zip(runs, stored["runs"], strict=True):
        assert int(got["seed"]) == row["seed"] and int(got["episodes"]) == row["episodes"]
        assert float(got["wall_seconds"]) == row["wall_seconds"]
        assert json.loads(got["params"]) == json.loads(row["params"])
        assert json.loads(got["channel"]) == json.loads(row["channel"])
        assert got["package_version"] == row["package_version"]


def test_parquet_holds_every_stored_number(swept: Path, tmp_path: Path) -> None:
    pq = pytest.importorskip("pyarrow.parquet")
    export(load(swept), "parquet", tmp_path)
    stored = _store_rows(swept)
    episodes = pq.read_table(tmp_path / "episodes.parquet").to_pylist()
    _check_rows(_sorted(episodes, "episodes"), stored["episodes"],
                ["run_id", "algorithm", "seed", "episode", *COLUMNS], text=False)
    evaluations = sorted(pq.read_table(tmp_path / "evaluations.parquet").to_pylist(),
                         key=lambda r: r["run_id"])
    want = sorted(stored["evaluations"], key=lambda r: (r["run_id"], r["order"]))
    _check_rows(evaluations, want, ["run_id", "algorithm", "seed", *EVAL_COLUMNS], text=False)
    meta = pq.read_schema(tmp_path / "runs.parquet").metadata
    assert json.loads(meta[b"dcbrl"])["scenario"] == "paper"


def test_marl_eval_layout_holds_every_evaluation(swept: Path) -> None:
    res = load(swept)
    doc = marl_eval(res)
    assert list(doc) == [ENV_ID]
    tasks = doc[ENV_ID]
    assert sorted(tasks) == ["paper", "paper channel.delay=0", "paper channel.delay=2"]
    assert sorted(tasks["paper"]) == ["DCBRL p_cb=0.5", "DCBRL p_cb=0.9"]
    assert sorted(tasks["paper channel.delay=2"]) == ["MA-QL"]
    stored = _store_rows(swept)
    runs = {r["run_id"]: r for r in stored["runs"]}
    seen = 0
    for run in res.runs:
        seed = runs[run.run_id]["seed"]
        steps = tasks[task_name("paper", run)][algorithm_name(run)][f"seed_{seed}"]
        rows = [r for r in stored["evaluations"] if r["run_id"] == run.run_id]
        points = list(dict.fromkeys(r["episode"] for r in rows))
        assert [k for k in steps if k != "absolute_metrics"] == [f"step_{k}"
                                                                 for k in range(len(points))]
        for k, episode in enumerate(points):
            step = steps[f"step_{k}"]
            at = [r for r in rows if r["episode"] == episode]
            assert step["step_count"] == episode
            assert step["success"] == [r["success"] for r in at]
            assert step["return"] == [r["team_return"] for r in at]
            assert step["steps"] == [r["steps"] for r in at]
            seen += len(at)
        best = steps["absolute_metrics"]  # the best point's episodes (highest mean success)
        means = [sum(steps[f"step_{k}"]["success"]) for k in range(len(points))]
        assert sum(best["success"]) == max(means)
        assert any(best == {m: steps[f"step_{k}"][m] for m in best} for k in range(len(points)))
    assert seen == len(stored["evaluations"])


def test_marl_eval_json_is_what_marl_eval_reads(swept: Path, tmp_path: Path) -> None:
    utils = pytest.importorskip("marl_eval.utils.data_processing_utils")
    diagnose = pytest.importorskip("marl_eval.utils.diagnose_data_errors")
    export(load(swept), "marl-eval", tmp_path)
    raw = json.loads((tmp_path / "marl-eval.json").read_text())
    env = next(iter(raw[ENV_ID]))  # one task: marl-eval wants every algorithm on each task
    raw = {ENV_ID: {env: raw[ENV_ID][env]}}
    report = diagnose.DiagnoseData(raw).check_data()
    assert all(all(v for v in checks.values()) for checks in report.values()), report
    processed = utils.data_process_pipeline(raw, metrics_to_normalize=["return"])
    assert "extra" in processed
    scores, _ = utils.create_matrices_for_rliable(processed, ENV_ID, ["return"])
    assert sorted(scores["mean_success"]) == ["dcbrl p_cb=0.5", "dcbrl p_cb=0.9"]
    assert scores["mean_success"]["dcbrl p_cb=0.5"].shape == (2, 1)  # (runs, tasks)


def test_marl_eval_needs_evaluations(store_factory: StoreFactory, tmp_path: Path) -> None:
    res = load(store_factory(seeds=2, episodes=30))
    with pytest.raises(ExportError, match="no run has greedy evaluations"):
        export(res, "marl-eval", tmp_path)
    assert not any(tmp_path.iterdir())
    export(res, "csv", tmp_path)  # the tables: the evaluations' is its header alone
    text = (tmp_path / "evaluations.csv").read_text()
    assert text == "run_id,scenario,algorithm,label,seed,episode,phase,success,team_return,steps\n"


def test_an_export_replaces_only_its_own_files(swept: Path, tmp_path: Path) -> None:
    res = load(swept)
    out = tmp_path / "x"
    export(res, "csv", out)
    first = (out / "episodes.csv").read_bytes()
    export(res, "csv", out)  # its own, unchanged: replaced (by the same bytes)
    assert (out / "episodes.csv").read_bytes() == first
    (out / "runs.csv").write_text("edited by hand\n")
    with pytest.raises(ExportError, match="runs.csv: exists and was changed since"):
        export(res, "csv", out)
    assert (out / "runs.csv").read_text() == "edited by hand\n"
    other = tmp_path / "y"
    other.mkdir()
    (other / "marl-eval.json").write_text('{"mine": 1}')
    with pytest.raises(ExportError, match="marl-eval.json: exists and was not written by dcbrl"):
        export(res, "marl-eval", other)
    assert (other / "marl-eval.json").read_text() == '{"mine": 1}'
    (other / "manifest.json").write_text("[1, 2]")
    with pytest.raises(ExportError, match="not a dcbrl export manifest"):
        export(res, "csv", other)
    assert (other / "manifest.json").read_text() == "[1, 2]"
    assert sorted(p.name for p in other.iterdir()) == ["manifest.json", "marl-eval.json"]
    with pytest.raises(ExportError, match="unknown export format"):
        export(res, "xlsx", tmp_path / "z")
