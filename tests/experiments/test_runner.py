"""The runner: determinism across chunk sizes and workers, resume after kill -9, mixed stores."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from store_queries import episodes_table, stored_runs

from dcbrl.experiments.backends import make_backend
from dcbrl.experiments.config import ExperimentConfig, plan
from dcbrl.experiments.runner import run_plan
from dcbrl.experiments.store import StoreError

SMALL = {"dcbrl": {}, "ma-ql": {}, "ma-lql": {}, "ma-hql": {}}



def small_plan(**kw: object):  # type: ignore[no-untyped-def]
    base: dict[str, object] = {"seeds": 3, "episodes": 40, "algorithms": SMALL}
    return plan(ExperimentConfig.model_validate(base | kw))


def test_same_records_for_every_chunk_size_and_worker_count(tmp_path: Path) -> None:
    """Batch size (chunk) and workers change nothing in the episode records."""
    p = small_plan(channel={"drop": 0.2, "delay": 1})
    run_plan(p, tmp_path / "a", make_backend("local", 1), chunk=3, show_progress=False)
    run_plan(p, tmp_path / "b", make_backend("local", 1), chunk=1, show_progress=False)
    run_plan(p, tmp_path / "c", make_backend("local", 2), chunk=2, show_progress=False)
    a = episodes_table(tmp_path / "a")
    assert len(a) == 4 * 3 * 40
    assert a == episodes_table(tmp_path / "b") == episodes_table(tmp_path / "c")


@pytest.mark.parametrize("workers", [1, 2])
def test_on_running_is_called_once_when_episodes_come_in(tmp_path: Path, workers: int) -> None:
    """run_plan's on_running hook (the report's imports start there) fires once, in the
    calling thread, after the first episodes; never when nothing is left to train."""
    import threading

    calls: list[str] = []
    p = small_plan()

    def hook() -> None:
        calls.append(threading.current_thread().name)

    run_plan(p, tmp_path, make_backend("local", workers), chunk=1, show_progress=False,
             on_running=hook)
    assert calls == [threading.current_thread().name]
    run_plan(p, tmp_path, make_backend("local", workers), show_progress=False, on_running=hook)
    assert len(calls) == 1  # every run stored: no job, no call


@pytest.mark.parametrize(("algorithms", "sweep", "groups"), [
    (SMALL, {}, 4),
    ({"dcbrl": {"p_cb": [0.2, 0.5]}, "ma-ql": {}}, {}, 3),
    ({"ma-ql": {}}, {"channel": {"delay": [0, 1]}}, 2),
])
def test_a_report_builder_is_told_the_reports_groups_before_training(
        tmp_path: Path, algorithms: dict[str, object], sweep: dict[str, object],
        groups: int) -> None:
    """run_experiment tells a `report` with `prepare` how many groups (algorithm, swept
    values) the report will draw, before any run trains; the count is the report's own."""
    from dcbrl.experiments.report import load_results
    from dcbrl.experiments.runner import Execution, run_experiment

    calls: list[tuple[object, ...]] = []
    out = tmp_path / "out"

    class Builder:
        def prepare(self, n: int) -> None:
            calls.append(("prepare", n, (out / "results.sqlite").exists()))

        def __call__(self, out_dir: Path) -> list[Path]:
            calls.append(("build", out_dir))
            return []

    config = ExperimentConfig.model_validate(
        {"seeds": 1, "episodes": 5, "save_teams": 0, "algorithms": algorithms} | sweep)
    run_experiment(config, out, Execution(workers=1, show_progress=False), report=Builder())
    assert calls == [("prepare", groups, False), ("build", out)]  # before the store was made
    assert len(load_results(out / "results.sqlite").groups) == groups


def test_resume_skips_finished_runs(tmp_path: Path) -> None:
    p = small_plan()
    s1 = run_plan(p, tmp_path, show_progress=False)
    assert (s1.stored, s1.skipped) == (12, 0)
    s2 = run_plan(p, tmp_path, show_progress=False)
    assert (s2.stored, s2.skipped) == (0, 12)


def test_a_store_of_another_experiment_is_refused_untouched(tmp_path: Path) -> None:
    run_plan(small_plan(), tmp_path, show_progress=False)
    before = (tmp_path / "results.sqlite").read_bytes()
    with pytest.raises(StoreError, match="different experiment"):
        run_plan(small_plan(episodes=41), tmp_path, show_progress=False)
    assert (tmp_path / "results.sqlite").read_bytes() == before


def test_a_foreign_file_as_store_is_refused(tmp_path: Path) -> None:
    (tmp_path / "results.sqlite").write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreError, match="not a dcbrl results store"):
        run_plan(small_plan(), tmp_path, show_progress=False)
    assert (tmp_path / "results.sqlite").read_bytes() == b"this is not a database" * 100


EXPERIMENT = """
name = "killme"
seeds = 4
episodes = 10000
chunk = 1
save_teams = 0
[algorithms.dcbrl]
[algorithms.ma-ql]
[algorithms.ma-lql]
[algorithms.ma-hql]
"""


def _dcbrl(*args: str) -> list[str]:
    return [sys.executable, "-m", "dcbrl.cli", *args]



def test_kill_minus_9_then_the_same_command_resumes_to_the_same_store(tmp_path: Path) -> None:
    exp = tmp_path / "exp.toml"
    exp.write_text(EXPERIMENT)
    killed, clean = tmp_path / "killed", tmp_path / "clean"
    cmd = _dcbrl("run", str(exp), "--workers", "1", "--no-progress")
    proc = subprocess.Popen([*cmd, "--out", str(killed)], stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 120
    while stored_runs(killed) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    partial = stored_runs(killed)
    assert 0 < partial < 16, "the kill should land mid-experiment"
    done = subprocess.run([*cmd, "--out", str(killed)], capture_output=True, text=True)
    assert done.returncode == 0, done.stderr
    assert f"{16 - partial} runs stored, {partial} already" in done.stderr
    subprocess.run([*cmd, "--out", str(clean)], check=True, capture_output=True)
    assert episodes_table(killed) == episodes_table(clean)
    assert (killed / "report.md").is_file() and (killed / "figure2.png").is_file()


def test_a_new_store_carries_dcbrl_s_identity(tmp_path: Path) -> None:
    import sqlite3

    from dcbrl.experiments.store import APPLICATION_ID, USER_VERSION, schema_problem

    run_plan(small_plan(seeds=1, episodes=3, algorithms={"ma-ql": {}}), tmp_path,
             make_backend("local", 1), show_progress=False)
    with sqlite3.connect(tmp_path / "results.sqlite") as db:
        assert db.execute("PRAGMA application_id").fetchone()[0] == APPLICATION_ID
        assert db.execute("PRAGMA user_version").fetchone()[0] == USER_VERSION
        assert schema_problem(db) is None


def test_values_that_do_not_fit_are_refused_and_nothing_is_written(tmp_path: Path) -> None:
    import numpy as np

    from dcbrl.experiments.records import EpisodeRecords
    from dcbrl.experiments.store import ResultsStore, RunRow

    store = ResultsStore(tmp_path)
    store.bind("{}", "h" * 64, {})
    rec = EpisodeRecords.empty(1, 3).world(0)
    with pytest.raises(StoreError, match="does not fit an SQLite INTEGER"):
        store.write_runs([RunRow("a", "ma-ql", 0, "{}", "{}", "{}", 1.0, "v", "r", rec),
                          RunRow("b", "ma-ql", 2**63, "{}", "{}", "{}", 1.0, "v", "r", rec)])
    bad = dict(rec, steps=np.zeros(3, dtype=np.float64))
    with pytest.raises(StoreError, match="episode column steps"):
        store.write_runs([RunRow("c", "ma-ql", 1, "{}", "{}", "{}", 1.0, "v", "r", bad)])
    assert store.finished() == set()
    store.close()


def test_every_record_dtype_holds_its_documented_range() -> None:
    """130 phases (issue 12) and the step counts of 64 agents x a huge step cap fit."""
    import numpy as np

    from dcbrl.experiments.records import COLUMNS, EpisodeRecords

    rec = EpisodeRecords.empty(1, 1)
    rec.phase[0, 0] = 130
    assert int(rec.phase[0, 0]) == 130
    assert np.iinfo(COLUMNS["phase"]).max >= 10_000
    for name in ("steps", "messages", "bytes"):
        assert np.iinfo(COLUMNS[name]).max == np.iinfo(np.int64).max
    assert [f for f in COLUMNS] == list(rec.world(0))
