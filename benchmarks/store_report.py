"""The store's write rate and the report's time, on a synthetic store the size of the paper run.

Writes 4 algorithms x --seeds runs x --episodes episodes with `ResultsStore.write_runs`, one
transaction per job of --chunk seeds (as the runner does), and prints episode rows per second;
then times `build_report` on that store (read, summary, figures, report.md) in this process,
with the import of the report's modules (matplotlib) timed apart.

    python benchmarks/store_report.py                 # 30 seeds x 3000 episodes
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

t_import = time.perf_counter()
import numpy as np  # noqa: E402

from dcbrl.envs.scenario import load_scenario  # noqa: E402
from dcbrl.experiments import report  # noqa: E402
from dcbrl.experiments.records import EpisodeRecords  # noqa: E402
from dcbrl.experiments.store import ResultsStore, RunRow  # noqa: E402

t_import = time.perf_counter() - t_import
ALGORITHMS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")


def synthetic(seeds: int, episodes: int, seed: int) -> EpisodeRecords:
    """Plausible episode records [seeds, episodes] (3 phases; values as a run would store)."""
    rng = np.random.default_rng(seed)
    rec = EpisodeRecords.empty(seeds, episodes)
    rec.phase[:] = np.minimum(np.arange(episodes) * 3 // episodes, 2)
    rec.success[:] = rng.random((seeds, episodes)) < 0.85
    rec.steps[:] = np.where(rec.success, 14, 0) + rng.integers(0, 20, (seeds, episodes))
    rec.team_return[:] = np.where(rec.success, 200.0, -100.0) - rec.steps
    rec.messages[:] = rec.steps
    rec.bytes[:] = 24 * rec.messages
    rec.cb_size[:] = np.minimum(np.arange(episodes) // 100, 25)
    return rec


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=3000)
    ap.add_argument("--chunk", type=int, default=5, help="seeds per job = per transaction")
    args = ap.parse_args()
    sc = load_scenario("paper")
    with tempfile.TemporaryDirectory() as tmp:
        out = Path(tmp)
        store = ResultsStore(out)
        store.bind("{}", "x" * 64, {"name": "bench", "scenario": json.dumps(
            sc.model_dump(mode="json")), "shortest_paths": json.dumps(sc.shortest_paths())})
        jobs = []
        for k, algorithm in enumerate(ALGORITHMS):
            rec = synthetic(args.seeds, args.episodes, k)
            for start in range(0, args.seeds, args.chunk):
                jobs.append([RunRow(f"{algorithm}-{s}", algorithm, s, "{}", "{}", "{}", 1.0,
                                    "bench", "bench", rec.world(s))
                             for s in range(start, min(start + args.chunk, args.seeds))])
        t0 = time.perf_counter()
        for job in jobs:
            store.write_runs(job)
        t_write = time.perf_counter() - t0
        store.close()
        rows = len(ALGORITHMS) * args.seeds * args.episodes
        t0 = time.perf_counter()
        res = report.load_results(out / "results.sqlite")
        t_load = time.perf_counter() - t0
        t0 = time.perf_counter()
        report.build_report(out)
        t_report = time.perf_counter() - t0
        svg = (out / "figure2.svg").stat().st_size
    print("| step | seconds | rate |\n| --- | ---: | ---: |")
    print(f"| write {rows:,} episode rows ({len(jobs)} transactions) | {t_write:.3f} | "
          f"{rows / t_write:,.0f} rows/s |")
    print(f"| import numpy, matplotlib, the report (once per process) | {t_import:.3f} | |")
    print(f"| read the store (load_results, {len(res.runs)} runs) | {t_load:.3f} | "
          f"{rows / t_load:,.0f} rows/s |")
    print(f"| build_report (read, summary, figure2.png/svg, report.md) | {t_report:.3f} | "
          f"SVG {svg / 1e6:.2f} MB |")


if __name__ == "__main__":
    main()
