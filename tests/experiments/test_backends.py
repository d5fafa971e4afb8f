"""Backends: identical records on threads, processes and Ray, failures reported while other
jobs finish, Ctrl-C."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from store_queries import episodes_table, stored_runs

import dcbrl.experiments.jobs as jobs
from dcbrl.experiments.backends import ProcessBackend, ThreadBackend, make_backend
from dcbrl.experiments.config import ExperimentConfig, plan
from dcbrl.experiments.runner import make_jobs, run_plan

ALL = {"dcbrl": {}, "ma-ql": {}, "ma-lql": {}, "ma-hql": {}}



def test_threads_and_processes_give_the_records_of_one_thread(tmp_path: Path) -> None:
    p = plan(ExperimentConfig(seeds=3, episodes=30, algorithms=ALL, channel={"drop": 0.3},
                              save_teams=0))
    run_plan(p, tmp_path / "one", make_backend("local", 1), chunk=2, show_progress=False)
    threads = make_backend("local", 2)
    assert isinstance(threads, ThreadBackend)
    run_plan(p, tmp_path / "threads", threads, chunk=1, show_progress=False)
    processes = make_backend("processes", 2)
    assert isinstance(processes, ProcessBackend)
    run_plan(p, tmp_path / "processes", processes, chunk=2, show_progress=False)
    one = episodes_table(tmp_path / "one")
    assert len(one) == 4 * 3 * 30
    assert episodes_table(tmp_path / "threads") == one
    assert episodes_table(tmp_path / "processes") == one


def test_a_thread_backend_stops_starting_jobs_after_an_error(tmp_path: Path) -> None:
    p = plan(ExperimentConfig(seeds=4, episodes=5, algorithms={"ma-ql": {}}, save_teams=0))
    seen: list[int] = []

    def fail_on_first(result: jobs.JobResult) -> None:
        seen.append(result.job.job_id)
        raise KeyboardInterrupt

    backend = ThreadBackend(1)
    todo = make_jobs(p, list(p.runs), 1)
    with pytest.raises(KeyboardInterrupt):
        backend.run(todo, fail_on_first, lambda n: None)
    assert len(seen) == 1  # the other jobs were cancelled, not run and reported


@pytest.mark.ray
def test_ray_gives_the_same_records_as_the_local_backend(tmp_path: Path) -> None:
    pytest.importorskip("ray")
    p = plan(ExperimentConfig(seeds=3, episodes=30, algorithms=ALL, channel={"drop": 0.3}))
    run_plan(p, tmp_path / "local", make_backend("local", 1), chunk=2, show_progress=False)
    backend = make_backend("ray", workers=2)
    try:
        run_plan(p, tmp_path / "ray", backend, chunk=1, show_progress=False)
    finally:
        import ray

        ray.shutdown()
    assert episodes_table(tmp_path / "local") == episodes_table(tmp_path / "ray")
    assert len(episodes_table(tmp_path / "ray")) == 4 * 3 * 30


def test_a_failing_job_is_reported_and_the_others_are_stored(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    real = jobs.train

    def flaky(scenario: Any, algorithm: str, *args: Any, **kw: Any) -> Any:
        if algorithm == "ma-lql":
            raise FloatingPointError("injected failure")
        return real(scenario, algorithm, *args, **kw)

    monkeypatch.setattr(jobs, "train", flaky)
    p = plan(ExperimentConfig(seeds=2, episodes=20, algorithms=ALL))
    summary = run_plan(p, tmp_path, make_backend("local", 1), chunk=1, show_progress=False)
    assert summary.stored == 6
    assert len(summary.failures) == 2
    assert all("ma-lql" in f and "injected failure" in f and "seeds=[" in f
               for f in summary.failures)
    assert "'k': 2.0" in summary.failures[0]  # its parameters are named
    monkeypatch.setattr(jobs, "train", real)
    again = run_plan(p, tmp_path, make_backend("local", 1), chunk=1, show_progress=False)
    assert (again.stored, again.skipped, again.failures) == (2, 6, [])


#: Long enough that Ctrl-C, sent once two runs are stored, lands while jobs still train
#: (20 000 episodes a job once let a loaded machine store all 16 before the interrupt).
EXPERIMENT = """
name = "interrupt"
seeds = 4
episodes = 100000
chunk = 1
save_teams = 0
[algorithms.dcbrl]
[algorithms.ma-ql]
[algorithms.ma-lql]
[algorithms.ma-hql]
"""



def test_ctrl_c_stops_cleanly_keeping_finished_runs(tmp_path: Path) -> None:
    exp = tmp_path / "exp.toml"
    exp.write_text(EXPERIMENT)
    out = tmp_path / "out"
    cmd = [sys.executable, "-m", "dcbrl.cli", "run", str(exp), "--workers", "2", "--no-progress",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 120
    while stored_runs(out) < 2 and time.monotonic() < deadline and proc.poll() is None:
        time.sleep(0.02)
    proc.send_signal(signal.SIGINT)
    # a worker still compiling the kernels (cold cache) finishes that before it stops
    _, err = proc.communicate(timeout=300)
    kept = stored_runs(out)
    assert proc.returncode == 130, err
    assert "interrupted" in err and "Traceback" not in err
    assert 0 < kept < 16
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr
    assert f"{16 - kept} runs stored, {kept} already" in done.stderr
