"""Backends: identical records on Ray, failures reported while other jobs finish, Ctrl-C."""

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
from dcbrl.experiments.backends import make_backend
from dcbrl.experiments.config import ExperimentConfig, plan
from dcbrl.experiments.runner import run_plan

ALL = {"dcbrl": {}, "ma-ql": {}, "ma-lql": {}, "ma-hql": {}}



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


EXPERIMENT = """
name = "interrupt"
seeds = 4
episodes = 10000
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
