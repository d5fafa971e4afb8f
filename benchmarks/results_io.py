"""`dcbrl export` and `dcbrl compare` as a user runs them: wall seconds of the whole command
(interpreter start, imports, reading the store, writing), the median and the fastest of a few
repeats, and the in-process share of each phase.

    python benchmarks/results_io.py STORE_DIR [COMPARE_DIR ...] [--repeats 5]

STORE_DIR is a results folder (issue 29's target: the 30-seed paper store of `dcbrl
reproduce`); COMPARE_DIR are the further folders `dcbrl compare` is given beside it (issue 29:
three folders in all). Exports go to a temporary folder; nothing is written into STORE_DIR.
"""

from __future__ import annotations

import argparse
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

DCBRL = [sys.executable, "-m", "dcbrl.cli"]


def timed(cmd: list[str], repeats: int) -> tuple[float, float]:
    """(median, min) wall seconds of `cmd` over `repeats` runs."""
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        subprocess.run(cmd, check=True, capture_output=True)
        times.append(time.perf_counter() - t)
    return statistics.median(times), min(times)


def phases(store: Path, folders: list[Path], out: Path) -> dict[str, float]:
    """In-process seconds of each phase (imports first, as the command pays them)."""
    t = time.perf_counter()
    from dcbrl.experiments.export import export
    from dcbrl.results import load
    got = {"import export": time.perf_counter() - t}
    t = time.perf_counter()
    res = load(store)
    got["load the store"] = time.perf_counter() - t
    for fmt in ("csv", "marl-eval", "parquet"):
        t = time.perf_counter()
        export(res, fmt, out / fmt)
        got[f"write {fmt}"] = time.perf_counter() - t
    t = time.perf_counter()
    import scipy.stats  # noqa: F401

    from dcbrl.experiments import compare
    got["import compare (scipy.stats, matplotlib)"] = time.perf_counter() - t
    t = time.perf_counter()
    compare.compare([store, *folders], out / "compare")
    got["compare"] = time.perf_counter() - t
    return got


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("store", type=Path)
    ap.add_argument("folders", type=Path, nargs="*")
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        print("| command | median s | fastest s |\n| --- | --- | --- |")
        for fmt in ("csv", "marl-eval", "parquet"):
            med, low = timed([*DCBRL, "export", str(args.store), "--format", fmt,
                              "--out", str(out / f"cli-{fmt}")], args.repeats)
            print(f"| dcbrl export --format {fmt} | {med:.2f} | {low:.2f} |")
        med, low = timed([*DCBRL, "compare", str(args.store), *map(str, args.folders),
                          "--out", str(out / "cli-compare")], args.repeats)
        print(f"| dcbrl compare ({1 + len(args.folders)} folders) | {med:.2f} | {low:.2f} |")
        print("\n| phase (in process) | s |\n| --- | --- |")
        for name, s in phases(args.store, args.folders, out).items():
            print(f"| {name} | {s:.3f} |")


if __name__ == "__main__":
    main()
