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


#: The training kernels most of the suite's modules call (the grid's with a float64 and a
#: float32 Q-table, the rover's), each compiled (or found in the cache) by a `dcbrl warmup` of
#: its own before the workers start (`pytest_configure`): three compiles of about equal length.
SHARED_KERNELS = (
    ["--scenario", "paper", "--algorithms", "dcbrl"],
    ["--scenario", "paper", "--algorithms", "ma-ql", "--dtype", "float32"],
    ["--scenario", "rover-crater", "--algorithms", "dcbrl"],
)


def pytest_configure(config: pytest.Config) -> None:
    """With several xdist workers, compile the shared training kernels first, a process each
    at once, into the kernel cache the workers then load from.

    Without it every worker compiles the kernels its first tests need at the same moment, so
    both of two workers compiled the paper's grid kernel (measured: about 120 s each, twice,
    on a fresh clone). The processes run the command line's own `dcbrl warmup`, so what they
    leave in the cache is what the tests would have compiled; a test of the first-run notice or
    of the cache uses a cache folder of its own. A failure here is left to the tests to report.
    ``DCBRL_TEST_NO_PRECOMPILE=1`` skips it."""
    import os
    import subprocess
    import sys

    workers = getattr(config.option, "numprocesses", None)
    if (hasattr(config, "workerinput") or not workers or workers == 1
            or os.environ.get("DCBRL_TEST_NO_PRECOMPILE")):
        return
    # (three at once on this 2-core machine: no helper process each, `dcbrl._jit.aside`; so
    # the cache holds only what the kernels' own compiles saved, which test_loop checks)
    env = dict(os.environ, DCBRL_COMPILE_ASIDE="0")
    procs = [subprocess.Popen([sys.executable, "-W", "ignore", "-m", "dcbrl.cli", "warmup", *args],
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env)
             for args in SHARED_KERNELS]
    for proc in procs:
        proc.wait()
