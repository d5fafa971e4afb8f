"""`dcbrl compare`: the aggregate metrics across folders, from each run's own score."""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

from conftest import make_store
from dcbrl.experiments import aggregate
from dcbrl.experiments.compare import FILES, CompareError, collect, compare
from dcbrl.experiments.export import ExportError
from dcbrl.experiments.stats import success_rate
from dcbrl.results import load

StoreFactory = Callable[..., Path]


@pytest.fixture(scope="module")
def two_tasks(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Two result folders (two tasks) of the four algorithms, 4 and 3 seeds."""
    root = tmp_path_factory.mktemp("tasks")
    folders = []
    for name, seeds in (("easy", 4), ("hard", 3)):
        (root / name).mkdir()
        make_store(root / name / "results.sqlite", scenario_name=name, seeds=seeds,
                   episodes=30, eval_every=10)
        folders.append(root / name)
    return folders


def _success(folder: Path, algorithm: str) -> list[float]:
    return [success_rate(r.episodes["success"]) for r in load(folder).runs
            if r.algorithm == algorithm and r.episodes is not None]


def test_the_scores_are_each_runs_metric_by_task(two_tasks: list[Path]) -> None:
    s = collect(two_tasks)
    assert s.tasks == ["easy easy", "hard hard"]
    assert s.algorithms == ["DCBRL", "MA-QL", "MA-LQL", "MA-HQL"]
    for folder, task in zip(two_tasks, s.tasks, strict=True):
        assert s.by_algorithm["DCBRL"][task].tolist() == _success(folder, "dcbrl")
    greedy = collect(two_tasks, "greedy_success")
    assert greedy.by_algorithm["MA-QL"]["hard hard"].shape == (3,)
    with pytest.raises(CompareError, match="unknown metric 'steps'"):
        collect(two_tasks, "steps")


def test_compare_writes_the_protocols_aggregates(two_tasks: list[Path], tmp_path: Path) -> None:
    written = compare(two_tasks, tmp_path / "cmp")
    assert sorted(p.name for p in written) == sorted(FILES)
    doc = json.loads((tmp_path / "cmp" / "compare.json").read_text())
    assert doc["study"] == "compare"
    rows = {(r["label"], r["task"]): r for r in doc["rows"]}
    assert len(rows) == 4 * 3  # per algorithm: all tasks, then each of the two
    dcbrl = [_success(f, "dcbrl") for f in two_tasks]
    mlql = [_success(f, "ma-lql") for f in two_tasks]
    row = rows[("DCBRL", "all")]
    assert row["runs"] == 7 and row["tasks"] == 2 and row["metric"] == "success"
    assert row["iqm"]["value"] == pytest.approx(aggregate.iqm(dcbrl))
    assert row["mean"]["value"] == pytest.approx(aggregate.mean(dcbrl))
    assert row["optimality_gap"]["value"] == pytest.approx(aggregate.optimality_gap(dcbrl))
    assert row["iqm"]["ci"][0] <= row["iqm"]["value"] <= row["iqm"]["ci"][1]
    assert rows[("DCBRL", "hard hard")]["iqm"]["value"] == pytest.approx(
        aggregate.iqm([dcbrl[1]]))
    gains = row["probability_of_improvement"]
    assert sorted(gains) == ["MA-HQL", "MA-LQL", "MA-QL"]
    assert gains["MA-LQL"]["value"] == pytest.approx(
        aggregate.probability_of_improvement(dcbrl, mlql))
    assert gains["MA-LQL"]["value"] > 0.9  # the synthetic DCBRL succeeds far more often
    assert rows[("MA-QL", "all")]["probability_of_improvement"] is None
    md = (tmp_path / "cmp" / "compare.md").read_text()
    assert "| DCBRL | 2 | 7 |" in md and "P(DCBRL > X)" in md
    html = (tmp_path / "cmp" / "compare.html").read_text()
    assert "data:image/svg+xml;base64," in html


def test_a_study_folder_is_searched_for_its_cells(two_tasks: list[Path], tmp_path: Path) -> None:
    s = collect([two_tasks[0].parent])  # the parent of both: a study of two cells
    assert s.tasks == ["easy easy", "hard hard"]
    with pytest.raises(CompareError, match="no results store"):
        collect([tmp_path])


def test_compare_names_a_reference_or_refuses_it(two_tasks: list[Path], tmp_path: Path) -> None:
    compare(two_tasks, tmp_path / "a", reference="ma-ql")
    doc = json.loads((tmp_path / "a" / "compare.json").read_text())
    ref = [r for r in doc["rows"] if r["probability_of_improvement"] is not None]
    assert [r["label"] for r in ref] == ["MA-QL"]
    with pytest.raises(CompareError, match="--reference 'ppo'"):
        compare(two_tasks, tmp_path / "b", reference="ppo")
    assert not (tmp_path / "b").exists()


def test_compare_writes_only_into_its_own_files(two_tasks: list[Path], tmp_path: Path) -> None:
    out = tmp_path / "mine"
    out.mkdir()
    (out / "compare.md").write_text("my notes\n")
    with pytest.raises(ExportError, match="compare.md: exists and was not written by dcbrl"):
        compare(two_tasks, out)
    assert sorted(p.name for p in out.iterdir()) == ["compare.md"]
    assert (out / "compare.md").read_text() == "my notes\n"
    compare(two_tasks, tmp_path / "again")
    first = json.loads((tmp_path / "again" / "compare.json").read_text())
    compare(two_tasks, tmp_path / "again")  # its own files: replaced, the same numbers
    assert json.loads((tmp_path / "again" / "compare.json").read_text()) == first


def test_an_algorithm_missing_on_a_task_is_compared_where_it_ran(
        tmp_path: Path) -> None:
    for name, algos in (("a", ("dcbrl", "ma-ql")), ("b", ("dcbrl",))):
        (tmp_path / name).mkdir()
        make_store(tmp_path / name / "results.sqlite", scenario_name=name, seeds=3,
                   episodes=30, algorithms=algos)
    s = collect([tmp_path / "a", tmp_path / "b"])
    assert s.tasks_of("DCBRL") == ["a a", "b b"] and s.tasks_of("MA-QL") == ["a a"]
    compare([tmp_path / "a", tmp_path / "b"], tmp_path / "out")
    doc = json.loads((tmp_path / "out" / "compare.json").read_text())
    row = next(r for r in doc["rows"] if r["label"] == "DCBRL" and r["task"] == "all")
    assert row["probability_of_improvement"]["MA-QL"]["tasks"] == 1
    assert np.isfinite(row["iqm"]["value"])
