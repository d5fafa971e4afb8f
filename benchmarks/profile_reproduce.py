"""Where the whole `dcbrl reproduce` process spends its time: one run in this process, profiled.

Times the imports the CLI's `reproduce` needs (apart), then runs `dcbrl.cli.main(["reproduce",
...])` in this process under cProfile (default workers: the jobs' threads are not profiled,
only the caller's waiting for them) and prints the wall time of each step the runner takes
(plan and store checks, training, writing, the report) and the top of the profile by
cumulative time. Run it once with a warm numba cache (a first run compiles the kernels).

    python benchmarks/profile_reproduce.py --seeds 30           # the paper run
    python benchmarks/profile_reproduce.py --seeds 5 --top 40
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=None)
    ap.add_argument("--workers", type=int, default=None)
    ap.add_argument("--top", type=int, default=25)
    args = ap.parse_args()
    t0 = time.perf_counter()
    from dcbrl import cli
    from dcbrl.experiments import runner  # what `reproduce` imports: numba, kernels, matplotlib

    t_import = time.perf_counter() - t0
    steps: dict[str, float] = {}

    def timed(name: str, fn: object) -> object:
        def wrapper(*a: object, **k: object) -> object:
            t = time.perf_counter()
            try:
                return fn(*a, **k)  # type: ignore[operator]
            finally:
                steps[name] = steps.get(name, 0.0) + time.perf_counter() - t
        return wrapper

    runner.build_report = timed("report (build_report)", runner.build_report)  # type: ignore[assignment]
    runner.open_store = timed("plan checks (open_store)", runner.open_store)  # type: ignore[assignment]
    runner.ResultsStore.write_runs = timed(  # type: ignore[method-assign]
        "store (write_runs)", runner.ResultsStore.write_runs)
    runner.run_plan = timed("run_plan (training + store)", runner.run_plan)  # type: ignore[assignment]
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["reproduce", "--out", str(Path(tmp) / "paper"), "--seeds", str(args.seeds),
                "--no-progress"]
        if args.episodes:
            argv += ["--episodes", str(args.episodes)]
        if args.workers:
            argv += ["--workers", str(args.workers)]
        prof = cProfile.Profile()
        t0 = time.perf_counter()
        prof.enable()
        code = cli.main(argv)
        prof.disable()
        total = time.perf_counter() - t0
    print(f"imports (dcbrl.cli, dcbrl.experiments.runner): {t_import:.2f} s", file=sys.stderr)
    for name, seconds in steps.items():
        print(f"{name}: {seconds:.2f} s", file=sys.stderr)
    print(f"cli.main total (profiled): {total:.2f} s, exit {code}", file=sys.stderr)
    pstats.Stats(prof, stream=sys.stdout).sort_stats("cumulative").print_stats(args.top)


if __name__ == "__main__":
    main()
