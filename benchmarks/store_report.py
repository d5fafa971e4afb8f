"""The store's write rate and the report's time, on a synthetic store the size of the paper run.

Writes 4 algorithms x --seeds runs x --episodes episodes with `ResultsStore.write_runs`, one
transaction per job of --chunk seeds (as the runner does), each run with the greedy evaluation
episodes of `dcbrl reproduce` (5 after every 100), and prints episode rows per second; then
times `build_report` on that store (read, summary, figures, report.md) in this process, with
the import of the report's modules (matplotlib) timed apart and its steps timed one by one.

    python benchmarks/store_report.py                 # 30 seeds x 3000 episodes
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

t_import = time.perf_counter()
import numpy as np  # noqa: E402

from dcbrl.envs.scenario import load_scenario  # noqa: E402
from dcbrl.experiments import plots, report  # noqa: E402
from dcbrl.experiments.records import EpisodeRecords, EvalRecords, EvalSchedule  # noqa: E402
from dcbrl.experiments.store import ResultsStore, RunRow  # noqa: E402

t_import = time.perf_counter() - t_import
ALGORITHMS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")


class Clock:
    """Wall and CPU seconds since it was made (CPU: `time.process_time`, this process)."""

    def __init__(self) -> None:
        self.wall, self.cpu = time.perf_counter(), time.process_time()

    def stop(self) -> tuple[float, float]:
        return time.perf_counter() - self.wall, time.process_time() - self.cpu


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


def evaluations(seeds: int, episodes: int, seed: int) -> EvalRecords:
    """Greedy evaluation records [seeds, K] as `dcbrl reproduce` stores them (5 per 100)."""
    schedule = EvalSchedule()
    rng = np.random.default_rng(seed + 100)
    ev = EvalRecords.empty(seeds, schedule.count(episodes))
    ev.episode[:] = np.repeat(np.arange(1, episodes // schedule.every + 1) * schedule.every,
                              schedule.episodes)
    ev.phase[:] = np.minimum(ev.episode * 3 // (episodes + 1), 2)
    ev.success[:] = rng.random(ev.success.shape) < 0.9
    ev.steps[:] = 14 + rng.integers(0, 5, ev.steps.shape)
    ev.team_return[:] = np.where(ev.success, 200.0, -100.0) - ev.steps
    return ev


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
            ev = evaluations(args.seeds, args.episodes, k)
            for start in range(0, args.seeds, args.chunk):
                jobs.append([RunRow(f"{algorithm}-{s}", algorithm, s, "{}", "{}", "{}", 1.0,
                                    "bench", "bench", rec.world(s), ev.world(s))
                             for s in range(start, min(start + args.chunk, args.seeds))])
        clock = Clock()
        for job in jobs:
            store.write_runs(job)
        t_write, c_write = clock.stop()
        store.close()
        rows = len(ALGORITHMS) * args.seeds * args.episodes
        clock = Clock()
        res = report.load_results(out / "results.sqlite")
        t_load, c_load = clock.stop()
        clock = Clock()
        rows_ = report.summary_rows(res)
        t_summary, c_summary = clock.stop()
        clock = Clock()
        plots.figure2(res.groups, out, shortest_paths=res.shortest_paths,
                      paper_rates=report.PAPER_RATES)
        t_figure, c_figure = clock.stop()
        clock = Clock()
        report.build_report(out)
        t_report, c_report = clock.stop()
        svg = (out / "figure2.svg").stat().st_size
        png = (out / "figure2.png").stat().st_size
        assert len(rows_) == len(ALGORITHMS)
    print(f"# load (1/5/15 min): {' / '.join(f'{x:.2f}' for x in os.getloadavg())}")
    print("| step | wall s | CPU s | rate (wall; CPU) |\n| --- | ---: | ---: | ---: |")
    print(f"| write {rows:,} episode rows ({len(jobs)} transactions) | {t_write:.3f} | "
          f"{c_write:.3f} | {rows / t_write:,.0f}; {rows / c_write:,.0f} rows/s |")
    print(f"| import numpy, matplotlib, the report (once per process) | {t_import:.3f} | | |")
    print(f"| read the store (load_results, {len(res.runs)} runs) | {t_load:.3f} | "
          f"{c_load:.3f} | {rows / t_load:,.0f}; {rows / c_load:,.0f} rows/s |")
    print(f"| the summary (summary_rows: every metric's bootstrap interval) | {t_summary:.3f} | "
          f"{c_summary:.3f} | |")
    print(f"| figure2.png and figure2.svg (bands, drawing, saving) | {t_figure:.3f} | "
          f"{c_figure:.3f} | |")
    print(f"| build_report (read, summary, figure2.png/svg, report.md) | {t_report:.3f} | "
          f"{c_report:.3f} | PNG {png / 1e6:.2f} MB, SVG {svg / 1e6:.2f} MB |")


if __name__ == "__main__":
    main()
