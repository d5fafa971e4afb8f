"""Greedy evaluation (SPEC 6.1) from the experiment keys to the store, report and figure.

The kernel's side (`train(evaluation=...)`) is replaced by a fake `train` that returns made-up
records of the documented shapes, so these tests check only the output side: the schedule that
reaches `train`, the `evaluations` table written with its run, and what the report makes of it.
"""

from __future__ import annotations

import sqlite3
from pathlib import Path
from types import SimpleNamespace
from typing import Any

import numpy as np
import pytest

from dcbrl.experiments import jobs
from dcbrl.experiments.config import ConfigError, ExperimentConfig, parse_config, plan
from dcbrl.experiments.records import EpisodeRecords, EvalRecords, EvalSchedule
from dcbrl.experiments.report import build_report, load_results
from dcbrl.experiments.runner import Execution, run_experiment
from dcbrl.experiments.store import EVALUATION_COLUMNS
from dcbrl.learners import make_learner
from dcbrl.streams import world_generators

CALLS: list[EvalSchedule | None] = []


def fake_train(scenario: Any, algorithm: str, params: Any, seeds: list[int],
               episodes: int | None = None, channel: Any = None, progress: Any = None,
               evaluation: EvalSchedule | None = None, init: Any = None,
               faults: Any = (), on_compile: Any = None) -> Any:
    """Records [B, E] and evaluations [B, K] as the kernel would shape them (values from seeds)."""
    CALLS.append(evaluation)
    n = int(episodes or scenario.total_episodes)
    rec = EpisodeRecords.empty(len(seeds), n)
    rng = np.random.default_rng(seeds)
    rec.success[:] = rng.random(rec.success.shape) < 0.5
    rec.steps[:] = 10
    evals = None
    if evaluation is not None and evaluation.every > 0:
        k = evaluation.count(n)
        evals = EvalRecords.empty(len(seeds), k)
        evals.episode[:] = (np.arange(k) // evaluation.episodes + 1) * evaluation.every
        evals.success[:] = rng.random(evals.success.shape) < 0.8
        evals.steps[:] = 7
    if progress is not None:
        progress(n * len(seeds))
    # an untrained team of the right shape: what the job reads of it (the sender table)
    learner = make_learner(algorithm, params, scenario.n_agents, scenario.n_observations,
                           scenario.n_actions, world_generators(seeds, "learner"))
    return SimpleNamespace(records=rec, evaluations=evals, learner=learner)


@pytest.fixture
def patched(monkeypatch: pytest.MonkeyPatch) -> list[EvalSchedule | None]:
    CALLS.clear()
    monkeypatch.setattr(jobs, "train", fake_train)
    return CALLS


def config(tmp_path: Path, **keys: Any) -> ExperimentConfig:
    return ExperimentConfig.model_validate({
        "scenario": "paper", "seeds": 2, "episodes": 40, "save_teams": 0,
        "algorithms": {"dcbrl": {}, "ma-ql": {}}, "out": str(tmp_path), **keys})


def test_the_keys_default_to_every_100_episodes_5_and_are_strict() -> None:
    assert ExperimentConfig().evaluation == EvalSchedule(100, 5)
    assert ExperimentConfig(eval_episodes=0).evaluation is None
    for bad in ({"eval_every": 0}, {"eval_every": "5"}, {"eval_episodes": -1},
                {"eval_episodes": True}, {"eval_episodes": 10**6}):
        with pytest.raises(ConfigError, match="eval_"):
            parse_config(bad)
    with pytest.raises(ConfigError, match="evaluation episodes per run"):
        plan(ExperimentConfig(episodes=100_000, eval_every=1, eval_episodes=2))


def test_the_schedule_is_part_of_the_experiment_s_identity(tmp_path: Path) -> None:
    a, b, off = (plan(config(tmp_path, **k)) for k in
                 ({}, {"eval_every": 20}, {"eval_episodes": 0}))
    assert len({a.config_hash, b.config_hash, off.config_hash}) == 3
    assert not {r.run_id for r in a.runs} & {r.run_id for r in b.runs}


def test_evaluations_are_stored_with_their_run_and_reported(
        tmp_path: Path, patched: list[EvalSchedule | None]) -> None:
    out = tmp_path / "exp"
    outcome = run_experiment(config(tmp_path, eval_every=10, eval_episodes=3), out,
                             Execution(workers=1, show_progress=False))
    assert not outcome.summary.failures
    assert patched and all(s == EvalSchedule(10, 3) for s in patched)
    with sqlite3.connect(out / "results.sqlite") as con:
        cols = [r[1] for r in con.execute("PRAGMA table_info(evaluations)")]
        per_run = dict(con.execute("SELECT run_id, COUNT(*) FROM evaluations GROUP BY run_id"))
        runs = {r[0] for r in con.execute("SELECT run_id FROM runs")}
        rate = con.execute("SELECT AVG(success) FROM evaluations e JOIN runs r USING (run_id) "
                           "WHERE r.algorithm = 'dcbrl'").fetchone()[0]
    assert cols == list(EVALUATION_COLUMNS)
    assert set(per_run) == runs and set(per_run.values()) == {EvalSchedule(10, 3).count(40)}
    res = load_results(out / "results.sqlite")
    g = next(g for g in res.groups if g.algorithm == "dcbrl")
    assert all(r.evaluations is not None for r in g.runs)
    ours = np.mean([r.metrics(res.n_phases)["greedy_success"] for r in g.runs])
    assert ours == pytest.approx(rate)
    points, curves = g.greedy_curve() or (None, None)
    assert points is not None and curves is not None
    assert list(points) == [10, 20, 30, 40] and curves.shape == (2, 4)
    text = (out / "report.md").read_text()
    assert "greedy success [95 % CI]" in text and "Greedy success per phase" in text
    assert f"{100 * rate:.2f} %" in text


def test_evaluation_off_stores_none_and_the_report_says_nothing_of_it(
        tmp_path: Path, patched: list[EvalSchedule | None]) -> None:
    out = tmp_path / "off"
    run_experiment(config(tmp_path, eval_episodes=0), out,
                   Execution(workers=1, show_progress=False))
    assert patched and all(s is None for s in patched)
    with sqlite3.connect(out / "results.sqlite") as con:
        assert con.execute("SELECT COUNT(*) FROM evaluations").fetchone()[0] == 0
    assert "greedy" not in (out / "report.md").read_text().lower()


@pytest.mark.parametrize(("row", "value", "message"), [
    ("MIN", "3", "evaluations.success holds 3, out of its range"),
    ("MAX", "'yes'", "the evaluations table holds non-numeric values"),
])
def test_a_corrupt_evaluation_is_refused_naming_its_run(
        store_factory: Any, row: str, value: str, message: str) -> None:
    """Every run's evaluations are read at once; a bad value, in the first run's rows or the
    last's, is still refused naming its run and column."""
    out = store_factory(seeds=2, episodes=30, algorithms=("dcbrl",), eval_every=10)
    build_report(out)
    with sqlite3.connect(out / "results.sqlite") as con:
        (rowid, run_id), = con.execute(
            f"SELECT rowid, run_id FROM evaluations WHERE rowid = "
            f"(SELECT {row}(rowid) FROM evaluations)").fetchall()
        con.execute(f"UPDATE evaluations SET success = {value} WHERE rowid = {rowid}")
    from dcbrl.experiments.report import ReportError
    with pytest.raises(ReportError, match=f"run {run_id}: {message}"):
        load_results(out / "results.sqlite")


def test_evaluations_read_at_once_are_each_runs_own(store_factory: Any) -> None:
    """The one query's rows, grouped by run, are what each run's own query reads."""
    from dcbrl.results import _evaluations

    out = store_factory(seeds=3, episodes=30, algorithms=("dcbrl", "ma-ql"), eval_every=10)
    res = load_results(out / "results.sqlite")
    with sqlite3.connect(out / "results.sqlite") as con:
        for g in res.groups:
            for r in g.runs:
                run_id = next(i.run_id for i in res.runs
                              if i.algorithm == g.algorithm and i.seed == r.seed)
                own = _evaluations(con, out / "results.sqlite", run_id, res.n_phases)
                assert own is not None and r.evaluations is not None
                assert set(own) == set(r.evaluations)
                for name, values in own.items():
                    np.testing.assert_array_equal(values, r.evaluations[name])


def test_bands_are_computed_at_few_episodes_but_every_phase_change() -> None:
    from dcbrl.experiments.plots import band_episodes

    at = band_episodes(3000, [1000, 2000], points=400)
    assert at[0] == 0 and at[-1] == 2999 and len(at) <= 400 + 5
    assert {999, 1000, 1999, 2000} <= set(at.tolist())
    assert np.all(np.diff(at) > 0) and np.max(np.diff(at)) <= 8
    assert band_episodes(10).tolist() == list(range(10))


def test_hits_and_interventions_are_reported_and_plotted(tmp_path: Path) -> None:
    """The per-episode counts of SPEC 6.3, when the records hold them (hand-made runs here)."""
    from dcbrl.experiments.plots import GroupData, RunData, figure2

    rng = np.random.default_rng(0)
    runs = [RunData(s, {"phase": np.zeros(60), "success": rng.random(60) < 0.5,
                        "team_return": rng.random(60), "steps": np.full(60, 9.0),
                        "messages": np.ones(60), "bytes": np.ones(60), "cb_size": np.ones(60),
                        "hits": np.full(60, float(s)), "interventions": np.ones(60)})
            for s in range(3)]
    metrics = runs[2].metrics(1)
    assert metrics["hits_per_episode"] == 2.0 and metrics["interventions_per_episode"] == 1.0
    assert "greedy_success" not in metrics
    assert 0.0 <= metrics["success_last"] <= 1.0
    assert metrics["success_last"] == pytest.approx(np.mean(runs[2].arrays["success"][45:]))
    written = figure2([GroupData("dcbrl", {}, runs)], tmp_path)
    svg = next(p for p in written if p.suffix == ".svg").read_text()
    assert "(e) hits (solid) and interventions (dotted)" in svg


@pytest.mark.parametrize(("options", "schedule"), [
    ([], EvalSchedule(100, 5)), (["--eval-every", "10", "--eval-episodes", "2"],
                                 EvalSchedule(10, 2)), (["--eval-episodes", "0"], None)])
def test_reproduce_evaluates_by_default(tmp_path: Path, patched: list[EvalSchedule | None],
                                        options: list[str], schedule: EvalSchedule | None,
                                        monkeypatch: pytest.MonkeyPatch) -> None:
    from dcbrl.cli import main
    from dcbrl.experiments import runner

    monkeypatch.setattr(runner, "team_saver", lambda plan, out: None)  # the fake has no team

    assert main(["reproduce", "--seeds", "1", "--episodes", "20", "--workers", "1",
                 "--no-progress", "--out", str(tmp_path / "r"), *options]) == 0
    assert patched and all(s == schedule for s in patched)
