"""The first run as a new user meets it: a fresh venv and an empty kernel cache, time to the
first stored result split into install, import, compile, train and store, report; then the same
after editing one kernel source (a comment appended to `learners/tabular.py`), which starts a
fresh kernel cache.

Works on a copy of the repository in a temporary folder (the working tree is not touched):

    python benchmarks/cold_start.py [--seeds 30] [--keep DIR]

Prints one line per phase (wall seconds, and CPU seconds of the phase's process) and the total.
The paper preset with its defaults, as `dcbrl reproduce` runs it (one process, threads).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent

#: Run in the fresh venv: each phase timed on its own, as `dcbrl reproduce` runs them.
PHASES = """
import json, sys, time
t0 = time.perf_counter(); c0 = time.process_time()
from dcbrl.experiments import runner, warmup
from dcbrl.experiments.config import parse_config
out = {"import": (time.perf_counter() - t0, time.process_time() - c0)}
config = parse_config({"name": "paper", "scenario": "paper", "seeds": int(sys.argv[1]),
                       "eval_every": 100, "eval_episodes": 5}, "reproduce")
plan = runner.plan(config)
jobs = runner.make_jobs(plan, list(plan.runs), config.chunk)
t0 = time.perf_counter(); c0 = time.process_time()
warmup.prepare_jobs(jobs, say=lambda line: None)
out["compile"] = (time.perf_counter() - t0, time.process_time() - c0)
t0 = time.perf_counter(); c0 = time.process_time()
runner.run_plan(plan, __import__("pathlib").Path(sys.argv[2]), show_progress=False)
out["train and store"] = (time.perf_counter() - t0, time.process_time() - c0)
t0 = time.perf_counter(); c0 = time.process_time()
runner.build_report(__import__("pathlib").Path(sys.argv[2]))
out["report"] = (time.perf_counter() - t0, time.process_time() - c0)
print(json.dumps(out))
"""


def _run(cmd: list[str], **kw: object) -> float:
    start = time.perf_counter()
    subprocess.run(cmd, check=True, **kw)  # type: ignore[call-overload]
    return time.perf_counter() - start


def _phases(python: Path, seeds: int, out: Path, env: dict[str, str]) -> dict[str, list[float]]:
    done = subprocess.run([str(python), "-c", PHASES, str(seeds), str(out)], check=True,
                          capture_output=True, text=True, env=env)
    return dict(json.loads(done.stdout.strip().splitlines()[-1]))


def _print(title: str, install: float | None, phases: dict[str, list[float]]) -> None:
    total = (install or 0.0) + sum(wall for wall, _ in phases.values())
    print(f"{title}:")
    if install is not None:
        print(f"  install          {install:7.1f} s wall")
    for name, (wall, cpu) in phases.items():
        print(f"  {name:16s} {wall:7.1f} s wall {cpu:7.1f} s CPU")
    print(f"  total            {total:7.1f} s wall", flush=True)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--keep", type=Path, default=None, help="work in this folder, kept")
    args = ap.parse_args()
    work = args.keep or Path(tempfile.mkdtemp(prefix="dcbrl-cold-"))
    try:
        repo = work / "repo"
        shutil.copytree(ROOT, repo, ignore=shutil.ignore_patterns(
            ".venv", ".git", "results", "__pycache__", "*.egg-info", ".mypy_cache",
            ".ruff_cache", ".pytest_cache"))
        venv = work / "venv"
        env = {k: v for k, v in os.environ.items() if not k.startswith(("NUMBA_", "DCBRL_"))}
        env["DCBRL_CACHE_DIR"] = str(work / "cache")
        install = _run([sys.executable, "-m", "venv", str(venv)])
        install += _run([str(venv / "bin" / "python"), "-m", "pip", "install", "-q", "-e",
                         str(repo)], env=env)
        python = venv / "bin" / "python"
        _print("fresh venv, empty cache", install, _phases(python, args.seeds, work / "r1", env))
        kernel = repo / "src" / "dcbrl" / "learners" / "tabular.py"
        kernel.write_text(kernel.read_text(encoding="utf-8") + "\n# edited\n", encoding="utf-8")
        _print("after editing one kernel source", None,
               _phases(python, args.seeds, work / "r2", env))
    finally:
        if args.keep is None:
            shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    main()
