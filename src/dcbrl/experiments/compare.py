"""`dcbrl compare`: the evaluation protocol's aggregate metrics across result folders.

Each results store found in the folders given (a folder with ``results.sqlite``, or a study's
folder, searched for them) is a *task*, one per swept channel value within it; each algorithm
(with its swept learner parameters) has one score per run (seed) on each task: a per-seed metric
of `stats.seed_metrics` (default the training success rate). Per algorithm, over its tasks, the
aggregates of Agarwal et al. (NeurIPS 2021) as rliable computes them (`aggregate`): IQM, mean,
median and optimality gap with stratified bootstrap intervals, the performance profile (score
distribution) with its band, and the probability of improvement of the reference algorithm
(DCBRL) over each other on their common tasks. Written: ``compare.md``, ``compare.html``,
``compare.png``/``.svg`` and ``compare.json`` (``{"study": "compare", "rows": [...]}``).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from dcbrl.errors import InputError
from dcbrl.experiments import aggregate, stats
from dcbrl.experiments.export import algorithm_name, claim, seal, task_name
from dcbrl.experiments.html import write_html
from dcbrl.experiments.plots import colors, save_figure
from dcbrl.experiments.report import format_interval, load_results, markdown_table
from dcbrl.experiments.store import FILENAME
from dcbrl.learners.params import LABELS

#: The per-seed metrics that are rates in [0, 1], so the optimality gap (gamma = 1) and the
#: performance profile's thresholds apply to them.
METRICS = ("success", "success_last", "greedy_success")
#: Thresholds of the performance profile.
TAUS = np.linspace(0.0, 1.0, 101)
#: Resamples of the probability of improvement's and the profile's bootstrap (rliable's
#: default reps for both, 2000; the scalar aggregates use `stats.RESAMPLES`).
PAIR_RESAMPLES = stats.CURVE_RESAMPLES
#: The files `compare` writes into its output folder.
FILES = ["compare.md", "compare.html", "compare.png", "compare.svg", "compare.json"]


class CompareError(InputError):
    """The folders cannot be compared: names the folder or the metric and why."""


@dataclass
class Scores:
    """Each algorithm's per-run scores on each task: scores[algorithm][task] -> [runs]."""

    metric: str
    tasks: list[str] = field(default_factory=list)
    by_algorithm: dict[str, dict[str, NDArray[np.float64]]] = field(default_factory=dict)
    #: the base algorithm (``dcbrl``, ``ma-ql``, ...) of each algorithm name
    base: dict[str, str] = field(default_factory=dict)

    @property
    def algorithms(self) -> list[str]:
        order = list(LABELS)
        return sorted(self.by_algorithm, key=lambda a: (
            order.index(self.base[a]) if self.base[a] in order else len(order), a))

    def of(self, algorithm: str, tasks: Sequence[str]) -> list[NDArray[np.float64]]:
        return [self.by_algorithm[algorithm][t] for t in tasks]

    def tasks_of(self, *algorithms: str) -> list[str]:
        """The tasks every one of `algorithms` has a score on, in task order."""
        return [t for t in self.tasks if all(t in self.by_algorithm[a] for a in algorithms)]


def stores(folders: Sequence[Path]) -> list[Path]:
    """The results stores of `folders`: a folder's own ``results.sqlite``, else every one below
    it (a study), sorted; CompareError for a folder with none."""
    found: list[Path] = []
    for folder in folders:
        if not folder.is_dir():
            raise CompareError(f"{folder}: not a folder")
        own = folder / FILENAME
        below = [own] if own.is_file() else sorted(folder.rglob(FILENAME))
        if not below:
            raise CompareError(f"{folder}: no results store ({FILENAME}) in it or below it")
        found += [p for p in below if p not in found]
    return found


def _task_prefixes(paths: Sequence[Path]) -> list[str]:
    """Each store's folder named relative to the folders' common parent (its scenario name when
    there is one store)."""
    folders = [p.parent.resolve() for p in paths]
    if len(folders) == 1:
        return [""]
    common = Path(*[parts[0] for parts in zip(*(f.parts for f in folders), strict=False)
                    if len(set(parts)) == 1])
    return [str(f.relative_to(common)) or f.name for f in folders]


def collect(folders: Sequence[Path], metric: str = "success") -> Scores:
    """Every run's `metric` from the stores of `folders`, by algorithm and task."""
    if metric not in METRICS:
        raise CompareError(f"unknown metric {metric!r} (known: {', '.join(METRICS)})")
    paths = stores(folders)
    out = Scores(metric)
    for path, prefix in zip(paths, _task_prefixes(paths), strict=True):
        res = load_results(path)
        info = {(r.algorithm, r.seed, json.dumps(r.variant, sort_keys=True)): r
                for r in res.runs}
        for g in res.groups:
            for run in g.runs:
                r = info[(g.algorithm, run.seed, json.dumps(dict(g.variant), sort_keys=True))]
                task = task_name(res.scenario_name, r)
                task = f"{prefix} {task}" if prefix else task
                if task not in out.tasks:
                    out.tasks.append(task)
                name = algorithm_name(r)
                out.base[name] = r.algorithm
                value = run.metrics(res.n_phases).get(metric, math.nan)
                per_task = out.by_algorithm.setdefault(name, {})
                per_task[task] = np.append(per_task.get(task, np.zeros(0)), value)
    for per_task in out.by_algorithm.values():  # a task without any value is left out
        for task in [t for t, v in per_task.items() if not np.isfinite(v).any()]:
            del per_task[task]
    out.by_algorithm = {a: t for a, t in out.by_algorithm.items() if t}
    if not out.by_algorithm:
        raise CompareError(f"no run has a value of {metric!r}"
                           + (" (no greedy evaluations stored)" if "greedy" in metric else ""))
    return out


@dataclass(frozen=True)
class AlgorithmRow:
    """One algorithm's aggregates over its tasks, or on one task."""

    algorithm: str
    base: str
    task: str
    runs: int
    tasks: int
    iqm: stats.Interval
    mean: stats.Interval
    median: stats.Interval
    optimality_gap: stats.Interval

    def to_json(self, metric: str) -> dict[str, Any]:
        def pair(iv: stats.Interval) -> dict[str, Any]:
            return {"value": _finite(iv.mean), "ci": [_finite(iv.low), _finite(iv.high)]}

        return {"algorithm": self.base, "label": self.algorithm, "task": self.task,
                "metric": metric, "runs": self.runs, "tasks": self.tasks,
                "iqm": pair(self.iqm), "mean": pair(self.mean), "median": pair(self.median),
                "optimality_gap": pair(self.optimality_gap)}


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def algorithm_rows(s: Scores) -> list[AlgorithmRow]:
    """Per algorithm: the row over all its tasks (task "all"), then one per task."""
    rows = []
    for a in s.algorithms:
        tasks = s.tasks_of(a)
        groups = [("all", tasks)] + ([(t, [t]) for t in tasks] if len(tasks) > 1 else [])
        for label, ts in groups:
            scores = s.of(a, ts)
            ivs = {name: aggregate.stratified_bootstrap(f, scores) for name, f in
                   (("iqm", aggregate.iqm), ("mean", aggregate.mean),
                    ("median", aggregate.median), ("optimality_gap", aggregate.optimality_gap))}
            rows.append(AlgorithmRow(a, s.base[a], label, sum(int(np.isfinite(x).sum())
                                                              for x in scores), len(ts), **ivs))
    return rows


def reference_of(s: Scores, reference: str | None = None) -> str:
    """The algorithm the others are compared with: `reference` (an algorithm's name or base
    name), else the first DCBRL, else the first algorithm."""
    algos = s.algorithms
    if reference is not None:
        named = [a for a in algos if reference in (a, s.base[a])]
        if not named:
            raise CompareError(f"--reference {reference!r}: no such algorithm in the folders "
                               f"(they hold {', '.join(algos)})")
        return named[0]
    return next((a for a in algos if s.base[a] == "dcbrl"), algos[0])


@dataclass(frozen=True)
class Improvement:
    """P(reference > other) on their common tasks, with its interval."""

    reference: str
    other: str
    tasks: int
    probability: stats.Interval


def improvements(s: Scores, reference: str) -> list[Improvement]:
    out = []
    for other in s.algorithms:
        tasks = s.tasks_of(reference, other)
        if other == reference or not tasks:
            continue
        iv = aggregate.probability_of_improvement_interval(
            s.of(reference, tasks), s.of(other, tasks), resamples=PAIR_RESAMPLES)
        out.append(Improvement(reference, other, len(tasks), iv))
    return out


def _pct(iv: stats.Interval) -> str:
    return format_interval(iv, scale=100, digits=1, unit=" %")


def _markdown(s: Scores, folders: Sequence[Path], rows: list[AlgorithmRow],
              gains: list[Improvement], figure: str) -> str:
    lines = [
        "# Comparison", "",
        f"Folders: {', '.join(f'`{f}`' for f in folders)}; {len(s.tasks)} task(s), "
        f"{len(s.algorithms)} algorithm(s); score of a run: its `{s.metric}` (a fraction, shown "
        "in %).", "",
        "Aggregates over runs and tasks as Agarwal et al. (NeurIPS 2021) define them and "
        "rliable computes them: the interquartile mean (IQM, the mean of the middle 50 % of all "
        "runs' scores), the mean and the median of the per-task means, the optimality gap "
        "(1 minus the mean score, no credit above 1); 95 % stratified bootstrap intervals (the "
        f"runs of each task resampled, {stats.RESAMPLES} times, seed {stats.BOOTSTRAP_SEED}).",
        "", "## Aggregates over all tasks", "",
    ]
    overall = [r for r in rows if r.task == "all"]
    lines += markdown_table(
        ["algorithm", "tasks", "runs", "IQM", "mean", "median", "optimality gap"],
        [[r.algorithm, str(r.tasks), str(r.runs), _pct(r.iqm), _pct(r.mean), _pct(r.median),
          _pct(r.optimality_gap)] for r in overall])
    lines.append("")
    if gains:
        lines += ["## Probability of improvement", "",
                  f"P({gains[0].reference} > X): the probability that a random run of "
                  f"{gains[0].reference} scores above a random run of X on a task (ties count "
                  "half), averaged over their common tasks; 95 % interval from "
                  f"{PAIR_RESAMPLES} stratified resamples of both algorithms' runs.", ""]
        lines += markdown_table(
            ["X", "tasks", f"P({gains[0].reference} > X)"],
            [[g.other, str(g.tasks), format_interval(g.probability, digits=3)] for g in gains])
        lines.append("")
    per_task = [r for r in rows if r.task != "all"]
    if per_task:
        lines += ["## Per task", ""]
        lines += markdown_table(["task", "algorithm", "runs", "IQM", "mean"],
                                [[r.task, r.algorithm, str(r.runs), _pct(r.iqm), _pct(r.mean)]
                                 for r in sorted(per_task, key=lambda r: s.tasks.index(r.task))])
        lines.append("")
    lines += ["## Figure", "",
              "IQM and optimality gap with their intervals; the performance profile (the "
              "fraction of runs scoring above each threshold, with its band); the probability "
              "of improvement.", "", f"![compare]({figure})", ""]
    return "\n".join(lines)


def _figure(s: Scores, rows: list[AlgorithmRow], gains: list[Improvement], out: Path) -> None:
    import matplotlib.pyplot as plt

    overall = [r for r in rows if r.task == "all"]
    cols = dict(zip(s.algorithms, colors(len(s.algorithms)), strict=True))
    # fixed margins: constrained layout measured 0.9 s of the 1.5 s this figure takes
    fig, axes = plt.subplots(1, 4, figsize=(17, 3.8))
    fig.subplots_adjust(left=0.07, right=0.99, bottom=0.16, top=0.9, wspace=0.45)
    y = np.arange(len(overall))
    for ax, what, title in ((axes[0], "iqm", "IQM"), (axes[1], "optimality_gap",
                                                      "optimality gap (lower is better)")):
        for i, r in enumerate(overall):
            iv = getattr(r, what)
            ax.errorbar([100 * iv.mean], [i], xerr=[[100 * (iv.mean - iv.low)],
                                                     [100 * (iv.high - iv.mean)]],
                        fmt="o", capsize=4, color=cols[r.algorithm])
        ax.set_yticks(y, [r.algorithm for r in overall])
        ax.invert_yaxis()
        ax.set_xlabel(f"{s.metric} (%)")
        ax.set_title(title)
        ax.grid(axis="x", alpha=0.3)
    ax = axes[2]
    for a in s.algorithms:
        point, low, high = aggregate.score_distribution_band(
            s.of(a, s.tasks_of(a)), TAUS, resamples=PAIR_RESAMPLES)
        ax.plot(100 * TAUS, point, color=cols[a], label=a)
        ax.fill_between(100 * TAUS, low, high, color=cols[a], alpha=0.2, linewidth=0)
    ax.set_xlabel(f"threshold tau on {s.metric} (%)")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_title("performance profile")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3)
    ax = axes[3]
    for i, g in enumerate(gains):
        iv = g.probability
        ax.errorbar([iv.mean], [i], xerr=[[iv.mean - iv.low], [iv.high - iv.mean]], fmt="o",
                    capsize=4, color=cols[g.other])
    ax.axvline(0.5, color="grey", linestyle=":")
    ax.set_yticks(range(len(gains)), [g.other for g in gains])
    ax.invert_yaxis()
    ax.set_xlim(0, 1)
    ax.set_xlabel(f"P({gains[0].reference} > X)" if gains else "no other algorithm")
    ax.set_title("probability of improvement")
    save_figure(fig, out, "compare")


def compare(folders: Sequence[Path], out: Path, *, metric: str = "success",
            reference: str | None = None) -> list[Path]:
    """Compare the stores of `folders` into the folder `out` (module docstring); the files
    written. Nothing is written when a folder, the metric or `out` is refused."""
    s = collect(folders, metric)
    ref = reference_of(s, reference)
    known = claim(out, FILES)
    rows = algorithm_rows(s)
    gains = improvements(s, ref)
    _figure(s, rows, gains, out)
    md = out / "compare.md"
    md.write_text(_markdown(s, folders, rows, gains, "compare.png"), encoding="utf-8")
    doc = {"study": "compare", "rows": [
        {**r.to_json(metric),
         "probability_of_improvement": {
             g.other: {"value": g.probability.mean,
                       "ci": [g.probability.low, g.probability.high], "tasks": g.tasks}
             for g in gains} if r.algorithm == ref and r.task == "all" else None}
        for r in rows]}
    js = out / "compare.json"
    js.write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    html = write_html(md)
    written = [md, html, out / "compare.png", out / "compare.svg", js]
    seal(out, known, written)
    return written

