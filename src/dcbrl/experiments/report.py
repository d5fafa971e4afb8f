"""The report of an experiment folder: figures and ``report.md``, made from ``results.sqlite``.

Everything in the report is computed from the store (schema: ``docs/results-store.md``), opened
read-only, so a report can be made while an experiment is still running, and again at any time.
The paper's success rates are shown beside ours, labelled as the paper's, only when the stored
scenario is the paper preset.
"""

from __future__ import annotations

import contextlib
import json
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dcbrl.experiments import aggregate, stats
from dcbrl.experiments.faults import fault_lines
from dcbrl.experiments.html import write_html
from dcbrl.experiments.plots import (
    BAND_POINTS,
    Figure2Frame,
    GroupData,
    RunData,
    draw_figure2,
    start_saving,
    sweep_figure,
)
from dcbrl.experiments.records import COLUMNS
from dcbrl.experiments.store import FILENAME as STORE
from dcbrl.learners.params import LABELS
from dcbrl.results import ResultsError, Scalar, StoredRun, read_store

#: The paper's reported success rates over its 3000 episodes (fractions) [paper].
PAPER_RATES = {"dcbrl": 0.9030, "ma-ql": 0.7993, "ma-lql": 0.5083, "ma-hql": 0.4080}
PAPER_EPISODES = 3000


#: The store cannot be reported on (`dcbrl.results.ResultsError`: the same class).
ReportError = ResultsError


@dataclass(frozen=True)
class Results:
    """A results store read into memory: meta, the finished runs and their episodes by group."""

    path: Path
    meta: dict[str, str]
    scenario: dict[str, Any]
    shortest_paths: list[list[int | None]] | None
    runs: list[StoredRun]
    groups: list[GroupData]
    n_phases: int
    #: run_ids whose stored episode rows differ in number from `runs.episodes`.
    incomplete: list[str]

    @property
    def scenario_name(self) -> str:
        return str(self.scenario.get("name", "unknown"))

    @property
    def is_paper(self) -> bool:
        """True when the stored scenario is the paper preset (the paper's rates apply)."""
        return self.scenario_name == "paper"

    @property
    def is_sweep(self) -> bool:
        return len({json.dumps(g.variant, sort_keys=True) for g in self.groups}) > 1

    def group_runs(self, g: GroupData) -> list[StoredRun]:
        key = json.dumps(g.variant, sort_keys=True)
        return [r for r in self.runs
                if r.algorithm == g.algorithm and json.dumps(r.variant, sort_keys=True) == key]


def _sort_key(g: GroupData) -> tuple[int, str, list[tuple[str, int, float, str]]]:
    order = list(LABELS)
    rank = order.index(g.algorithm) if g.algorithm in order else len(order)
    vals = []
    for k, v in sorted(g.variant.items()):
        if isinstance(v, int | float) and not isinstance(v, bool):
            vals.append((k, 0, float(v), ""))
        else:
            vals.append((k, 1, 0.0, json.dumps(v)))
    return rank, g.algorithm, vals


def load_results(path: Path) -> Results:
    """Read a results store (read-only, `dcbrl.results.read_store`) into the report's groups:
    one `GroupData` per (algorithm, variant), its runs by seed, the arrays as float64."""
    stored = read_store(path)
    data: dict[tuple[str, str], list[RunData]] = {}
    for run in stored.runs:
        if run.episodes is None:
            continue
        floats = {name: a.astype(np.float64) for name, a in run.episodes.items()}  # (writable)
        ev = (None if run.evaluations is None else
              {name: a.astype(np.float64) for name, a in run.evaluations.items()})
        key = (run.algorithm, json.dumps(run.variant, sort_keys=True))
        data.setdefault(key, []).append(RunData(run.seed, floats, ev))
    groups = sorted(
        (GroupData(a, json.loads(v), sorted(rs, key=lambda r: r.seed))
         for (a, v), rs in data.items()),
        key=_sort_key,
    )
    return Results(stored.path, stored.meta, stored.scenario, stored.shortest_paths,
                   stored.runs, groups, stored.n_phases, stored.incomplete)


# ---- the summary -----------------------------------------------------------------------------


@dataclass(frozen=True)
class SummaryRow:
    """One (algorithm, variant) of the report: its seeds and each metric over seeds.

    `metrics` maps each name of `stats.seed_metrics` (``success``, ``success_phase_0``, ...) to
    its mean and 95 % bootstrap interval over seeds; rates are fractions in [0, 1].
    `paper_success` is the paper's reported rate (a fraction) when the scenario is the paper's.
    `success_iqm` is the interquartile mean of the seeds' success rates with its bootstrap
    interval (`aggregate.iqm`, Agarwal et al. 2021), robust to a few outlying seeds.
    """

    group: GroupData
    seeds: int
    paper_success: float | None
    metrics: dict[str, stats.Interval]
    success_iqm: stats.Interval

    @property
    def success_per_seed(self) -> list[float]:
        return [stats.success_rate(r.arrays["success"]) for r in self.group.runs]

    @property
    def algorithm(self) -> str:
        return self.group.algorithm

    @property
    def variant(self) -> dict[str, Scalar]:
        return dict(self.group.variant)

    @property
    def label(self) -> str:
        return self.group.label


def summary_rows(res: Results) -> list[SummaryRow]:
    """One typed row per (algorithm, variant), in the order of `res.groups`."""
    return [
        SummaryRow(g, len(g.runs), PAPER_RATES.get(g.algorithm) if res.is_paper else None,
                   stats.summarize([r.metrics(res.n_phases) for r in g.runs]),
                   aggregate.stratified_bootstrap(
                       aggregate.iqm, [[stats.success_rate(r.arrays["success"]) for r in g.runs]]))
        for g in res.groups
    ]


def improvement_rows(rows: Sequence[SummaryRow]) -> list[tuple[SummaryRow, SummaryRow,
                                                               stats.Interval]]:
    """(reference, other, P(reference > other)) for every other group: the probability that a
    seed of the reference (the first DCBRL group, else the first) has a higher success rate
    than a seed of the other, ties half (`aggregate.probability_of_improvement_interval`)."""
    if len(rows) < 2:
        return []
    ref = next((r for r in rows if r.algorithm == "dcbrl"), rows[0])
    return [(ref, r, aggregate.probability_of_improvement_interval(
        [ref.success_per_seed], [r.success_per_seed], resamples=stats.CURVE_RESAMPLES))
        for r in rows if r is not ref]


# ---- formatting ------------------------------------------------------------------------------


def format_interval(iv: stats.Interval, *, scale: float = 1.0, digits: int = 1,
                    unit: str = "", seeds: int | None = None) -> str:
    """``mean [low, high]`` scaled (e.g. 100 for %), ``n/a`` without a value; when `seeds` is
    given and fewer seeds had a value, says how many did."""
    if not math.isfinite(iv.mean):
        return "n/a"
    text = (f"{scale * iv.mean:.{digits}f}{unit} [{scale * iv.low:.{digits}f}, "
            f"{scale * iv.high:.{digits}f}]")
    return text if seeds is None or iv.n == seeds else f"{text} ({iv.n} seeds)"


def _pct_iv(row: SummaryRow, key: str) -> str:
    return format_interval(row.metrics[key], scale=100, digits=2, unit=" %")


def _greedy_iv(row: SummaryRow, key: str) -> str:
    """A greedy success cell: ``n/a`` for a group without evaluations."""
    iv = row.metrics.get(key)
    if iv is None:
        return "n/a"
    return format_interval(iv, scale=100, digits=2, unit=" %", seeds=row.seeds)


def _num_iv(row: SummaryRow, key: str, digits: int = 1) -> str:
    return format_interval(row.metrics[key], digits=digits, seeds=row.seeds)


def markdown_table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    """A Markdown table's lines."""
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(r) + " |" for r in body),
    ]


def _code(v: Any) -> str:
    return f"`{json.dumps(v, sort_keys=True)}`"


def _parameters(res: Results) -> list[str]:
    out: list[str] = []
    for algo in dict.fromkeys(g.algorithm for g in res.groups):
        runs = [r for r in res.runs if r.algorithm == algo]
        names = list(dict.fromkeys(k for r in runs for k in r.params))
        body = []
        for name in names:
            vals = list(dict.fromkeys(json.dumps(r.params.get(name)) for r in runs))
            body.append([f"`{name}`", ", ".join(f"`{v}`" for v in vals)
                         + (" (swept)" if len(vals) > 1 else "")])
        out += [f"### {LABELS.get(algo, algo)} (`{algo}`)", ""]
        out += (markdown_table(["parameter", "value(s)"], body) if body
                else ["(no parameters stored)"])
        out.append("")
    return out


def _markdown(res: Results, rows: list[SummaryRow], window: int, figures: list[Path]) -> str:
    n_ph = res.n_phases
    greedy = any(r.evaluations is not None for g in res.groups for r in g.runs)
    episodes = sorted({r.n_episodes for r in res.runs})
    lines = [
        f"# Experiment report: scenario `{res.scenario_name}`",
        "",
        f"Made from `{res.path.name}` (created {res.meta.get('created', 'unknown')}): "
        f"{len(res.runs)} finished runs, {len(res.groups)} algorithm/variant group(s). "
        "Every number below is computed from the store.",
        "",
        f"Scenario: `{res.scenario_name}`"
        + (f": {res.scenario['description']}" if res.scenario.get("description") else "")
        + f"; {n_ph} phase(s); episodes per run: {', '.join(map(str, episodes))}.",
        "",
        "## Method",
        "",
        "Each metric is computed per seed (one run) from its episodes, then summarised over "
        f"seeds by its mean and a {int(100 * stats.LEVEL)} % percentile bootstrap interval: the "
        f"per-seed values are resampled with replacement {stats.RESAMPLES} times "
        f"(`numpy.random.default_rng({stats.BOOTSTRAP_SEED})`) and the "
        f"{100 * (1 - stats.LEVEL) / 2:g}th and {100 * (1 + stats.LEVEL) / 2:g}th percentiles of "
        "the resample means are the interval. Episodes are not resampled (they are not "
        "independent within a run). Success rate = successful episodes / all episodes. Steps to "
        "success = mean total steps (sum over agents) of the successful episodes only; a seed "
        "without any success has no value and is left out (the cell then says how many seeds "
        "had one).",
        "",
        f"Figure curves are smoothed per seed by a trailing moving average of {window} episodes "
        "that restarts at each phase change, then averaged over seeds with a pointwise "
        f"{int(100 * stats.LEVEL)} % percentile bootstrap band ({stats.CURVE_RESAMPLES} "
        f"resamples of the seeds, computed at every k-th episode so at most about "
        f"{BAND_POINTS} per curve, and at each phase change)."
        + (" Greedy success curves: per seed the share of successful evaluation episodes at "
           "each evaluation point, then the mean over seeds with the same band."
           if greedy else ""),
        "",
        "## Success rate and costs",
        "",
    ]
    extra = [name for name in stats.EXTRA_COUNTS if name in COLUMNS]
    header = ["algorithm", "seeds", "success rate [95 % CI]", "success IQM [95 % CI]"]
    if greedy:
        header.append("greedy success [95 % CI]")
    if res.is_paper:
        header.append("paper's success rate")
    header += ["steps to success", "messages / episode", "bytes / episode",
               "messages / successful ep.", "bytes / successful ep.", "case base final",
               "case base mean"]
    body = []
    for row in rows:
        cells = [row.label, str(row.seeds), _pct_iv(row, "success"),
                 format_interval(row.success_iqm, scale=100, digits=2, unit=" %")]
        if greedy:
            cells.append(_greedy_iv(row, "greedy_success"))
        if res.is_paper:
            p = row.paper_success
            cells.append(f"{100 * p:.2f} % (paper)" if p is not None else "n/a")
        cells += [_num_iv(row, "steps_to_success"), _num_iv(row, "messages_per_episode"),
                  _num_iv(row, "bytes_per_episode", 0), _num_iv(row, "messages_per_success"),
                  _num_iv(row, "bytes_per_success", 0), _num_iv(row, "cb_final"),
                  _num_iv(row, "cb_mean")]
        body.append(cells)
    lines += markdown_table(header, body)
    lines += ["", "Success IQM: the interquartile mean of the seeds' success rates (the mean of "
              "the middle half, Agarwal et al., NeurIPS 2021), with the same bootstrap interval; "
              "`dcbrl compare` aggregates it over several folders.", ""]
    gains = improvement_rows(rows)
    if gains:
        ref = gains[0][0].label
        lines += [f"Probability of improvement P({ref} > X): the probability that a seed of "
                  f"{ref} has a higher success rate than a seed of X (ties count half; the "
                  "Mann-Whitney U over the seeds / (n_ref n_X)), with a 95 % bootstrap interval "
                  f"({stats.CURVE_RESAMPLES} resamples of both groups' seeds):", ""]
        lines += markdown_table(["X", f"P({ref} > X) [95 % CI]"],
                                [[other.label, format_interval(iv, digits=3)]
                                 for _, other, iv in gains])
        lines.append("")
    if greedy:
        lines += ["Greedy success (SPEC 6.1): the share of the greedy evaluation episodes "
                  "(epsilon = 0, p_cb = 1, nothing learned) that succeeded, per seed, then the "
                  "mean over seeds with the same bootstrap interval; the evaluation episodes are "
                  "not training episodes and do not count in any other column.", ""]
    if extra:
        lines += ["Per episode, mean over seeds [95 % CI]: obstacle hits (`hits`) and choices "
                  "the safety mask changed (`interventions`, SPEC 6.3).", ""]
        lines += markdown_table(
            ["algorithm", *(f"{name} / episode" for name in extra)],
            [[row.label, *(_num_iv(row, f"{name}_per_episode", 3) for name in extra)]
             for row in rows])
        lines.append("")
    if res.is_paper:
        note = (f"The paper's rates are those it reports over its {PAPER_EPISODES} episodes "
                "(the paper does not state how many seeds); they are shown for comparison, "
                "not recomputed.")
        if episodes != [PAPER_EPISODES]:
            note += (f" These runs played {', '.join(map(str, episodes))} episodes, so the "
                     "comparison is not like for like.")
        lines += [note, ""]
    else:
        lines += [f"The scenario is `{res.scenario_name}`, not the paper preset, so the paper's "
                  "success rates are not shown.", ""]

    lines += ["## Per phase", "", "Success rate per phase [95 % CI]:", ""]
    lines += markdown_table(["algorithm", *(f"phase {k + 1}" for k in range(n_ph))],
                    [[row.label, *(_pct_iv(row, f"success_phase_{k}") for k in range(n_ph))]
                     for row in rows])
    if greedy:
        lines += ["", "Greedy success per phase [95 % CI] (evaluation episodes played in that "
                  "phase):", ""]
        lines += markdown_table(
            ["algorithm", *(f"phase {k + 1}" for k in range(n_ph))],
            [[row.label, *(_greedy_iv(row, f"greedy_success_phase_{k}") for k in range(n_ph))]
             for row in rows])
    lines += ["", "Steps to success per phase [95 % CI] (successful episodes only):", ""]
    lines += markdown_table(["algorithm", *(f"phase {k + 1}" for k in range(n_ph))],
                    [[row.label,
                      *(_num_iv(row, f"steps_to_success_phase_{k}") for k in range(n_ph))]
                     for row in rows])
    lines += ["", "## Shortest-path floor", ""]
    if res.shortest_paths:
        n_agents = max(len(p) for p in res.shortest_paths)
        body = []
        for k, ph in enumerate(res.shortest_paths):
            known = all(d is not None for d in ph)
            body.append([f"phase {k + 1}", *("n/a" if d is None else str(d) for d in ph),
                         str(sum(d or 0 for d in ph)) if known else "n/a"])
        lines += ["BFS shortest path length of each agent to its target; their sum is the "
                  "fewest total steps a successful episode of that phase can take.", ""]
        lines += markdown_table(
            ["phase", *(f"agent {i}" for i in range(n_agents)), "floor (sum)"], body)
    else:
        lines.append("The store's meta has no `shortest_paths`.")
    lines += ["", "## Parameters", ""]
    lines += _parameters(res)
    channels = list(dict.fromkeys(json.dumps(r.channel, sort_keys=True) for r in res.runs))
    lines += ["### Channel", ""]
    lines += [f"- `{c}`" for c in channels]
    lines += fault_lines(res.meta.get("config"))  # SPEC 6.4: which agents lied, and how
    if res.is_sweep:
        lines += ["", "Swept values per group:", ""]
        lines += [f"- {g.label}: {_code(dict(g.variant))}" for g in res.groups]
    versions = sorted({r.package_version for r in res.runs})
    revisions = sorted({r.git_revision for r in res.runs})
    wall = sum(r.wall_seconds for r in res.runs)
    lines += [
        "", "## Provenance", "",
        f"- package version(s): {', '.join(f'`{v}`' for v in versions)}",
        f"- git revision(s): {', '.join(f'`{v}`' for v in revisions)}",
        f"- total wall time of the runs: {wall:.1f} s",
        f"- config hash: `{res.meta.get('config_hash', 'unknown')}`",
    ]
    if res.incomplete:
        lines.append(f"- warning: {len(res.incomplete)} run(s) store another number of episode "
                     f"rows than `runs.episodes` says: {', '.join(res.incomplete)}")
    lines += ["", "## Figures", ""]
    lines += [f"![{p.stem}]({p.name})" for p in figures if p.suffix == ".png"]
    lines.append("")
    return "\n".join(lines)


def build_report(out_dir: Path, *, window: int = stats.WINDOW,
                 frame: Figure2Frame | None = None) -> list[Path]:
    """Read ``out_dir/results.sqlite`` and write the figures and ``report.md`` into `out_dir`.

    Returns the written paths: ``figure2.png``, ``figure2.svg``, with a sweep also ``sweep.png``
    and ``sweep.svg``, ``report.md`` and ``report.html`` (the same page, self-contained,
    `html.write_html`). Raises `ReportError` when the store is missing, not SQLite, not of the
    documented schema, or has no finished runs. Figure 2 is drawn into `frame`
    (`plots.figure2_frame`, made ahead) if it is one for as many groups.
    """
    out_dir = Path(out_dir)
    res = load_results(out_dir / STORE)
    title = f"Scenario: {res.scenario_name}"
    try:
        # Figure 2 is written while the summary is computed (its SVG in a child, its PNG's
        # encoding on a thread: `plots.start_saving`)
        figure = start_saving(draw_figure2(
            res.groups, shortest_paths=res.shortest_paths,
            paper_rates=PAPER_RATES if res.is_paper else None, window=window, title=title,
            frame=frame,
        ), out_dir, "figure2")
        try:
            rows = summary_rows(res)
        except BaseException:  # the summary's error is the one to report
            with contextlib.suppress(Exception):
                figure.wait()
            raise
        written = figure.wait()
        if res.is_sweep:
            written += sweep_figure(res.groups, out_dir)
        md = out_dir / "report.md"
        md.write_text(_markdown(res, rows, window, written), encoding="utf-8")
        html = write_html(md)  # the same page, self-contained, for a browser
    except OSError as err:
        where = err.filename or out_dir
        raise ReportError(f"{where}: cannot write the report ({err.strerror or err}); the "
                          "results are stored, run `dcbrl report` on the folder later") from None
    return [*written, md, html]
