"""The suite's hypothesis profile: no per-example deadline and no too-slow health check, since
the first example of a test may compile numba kernels and CI machines are shared (timings are
benchmarks' business, not tests')."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest
from hypothesis import HealthCheck, settings

settings.register_profile("dcbrl", deadline=None, suppress_health_check=[HealthCheck.too_slow])
settings.load_profile("dcbrl")


@pytest.fixture
def stored_run() -> Callable[[Path], Path]:
    """Call with a folder: a tiny experiment (MA-QL and DCBRL, 2 seeds x 30 episodes) run by
    `dcbrl run` into its ``out``, returned (a real store, report and figure)."""
    from dcbrl.cli import main

    def run(tmp_path: Path) -> Path:
        exp = tmp_path / "e.toml"
        exp.write_text("seeds = 2\nepisodes = 30\nsave_teams = 0\n[algorithms.ma-ql]\n"
                       "[algorithms.dcbrl]\n")
        out = tmp_path / "out"
        assert main(["run", str(exp), "--out", str(out), "--workers", "1",
                     "--no-progress"]) == 0
        return out

    return run
