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
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn
from urllib.parse import quote

import numpy as np
from numpy.typing import NDArray

from dcbrl.errors import InputError
from dcbrl.experiments import stats
from dcbrl.experiments.faults import fault_lines
from dcbrl.experiments.plots import (
    BAND_POINTS,
    Figure2Frame,
    GroupData,
    RunData,
    Scalar,
    draw_figure2,
    start_saving,
    sweep_figure,
)
from dcbrl.experiments.records import COLUMNS, EVAL_COLUMNS
from dcbrl.experiments.store import ARRAY_DTYPES, decode, schema_problem, schema_version
from dcbrl.experiments.store import FILENAME as STORE
from dcbrl.learners.params import LABELS

#: The paper's reported success rates over its 3000 episodes (fractions) [paper].
PAPER_RATES = {"dcbrl": 0.9030, "ma-ql": 0.7993, "ma-lql": 0.5083, "ma-hql": 0.4080}
PAPER_EPISODES = 3000
#: The most phases a stored episode may name when the stored scenario does not list its phases.
MAX_PHASES = 1000


class ReportError(InputError):
    """The results store cannot be reported on; the message names the file and the problem."""


@dataclass(frozen=True)
class RunInfo:
    """The descriptive columns of one stored run (everything but its episodes)."""

    run_id: str
    algorithm: str
    seed: int
    params: dict[str, Any]
    variant: dict[str, Scalar]
    channel: dict[str, Any]
    episodes: int
    wall_seconds: float
    package_version: str
    git_revision: str


@dataclass(frozen=True)
class Results:
    """A results store read into memory: meta, the finished runs and their episodes by group."""

    path: Path
    meta: dict[str, str]
    scenario: dict[str, Any]
    shortest_paths: list[list[int | None]] | None
    runs: list[RunInfo]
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

    def group_runs(self, g: GroupData) -> list[RunInfo]:
        key = json.dumps(g.variant, sort_keys=True)
        return [r for r in self.runs
                if r.algorithm == g.algorithm and json.dumps(r.variant, sort_keys=True) == key]


# ---- reading the store -----------------------------------------------------------------------


def _connect(path: Path) -> sqlite3.Connection:
    if not path.exists():
        raise ReportError(f"{path}: no results store here (run the experiment first)")
    if not path.is_file():
        raise ReportError(f"{path}: not a file")
    try:
        con = sqlite3.connect(f"file:{quote(str(path.resolve()))}?mode=ro", uri=True)
        con.execute("SELECT name FROM sqlite_master").fetchall()
    except sqlite3.DatabaseError as err:
        raise ReportError(f"{path}: not an SQLite database ({err})") from None
    return con


def _check_schema(con: sqlite3.Connection, path: Path) -> None:
    problem = schema_problem(con, read=True)
    if problem is not None:
        raise ReportError(f"{path}: {problem}")


_NUMBER, _INTEGER = ("real", "integer"), ("integer",)


def _check_types(con: sqlite3.Connection, path: Path, table: str,
                 cols: Sequence[tuple[str, tuple[str, ...]]]) -> None:
    """Refuse a value of the wrong SQLite type (a corrupt or hand-edited store), naming it."""
    kinds_sql = {c: ", ".join(repr(k) for k in kinds) for c, kinds in cols}
    wrong = [f"sum(typeof({c}) NOT IN ({kinds_sql[c]}))" for c, _ in cols]
    counts = con.execute(f"SELECT {', '.join(wrong)} FROM {table}").fetchone()
    for (col, kinds), count in zip(cols, counts, strict=True):
        if count:
            (bad,) = con.execute(f"SELECT {col} FROM {table} WHERE typeof({col}) NOT IN "
                                 f"({kinds_sql[col]}) LIMIT 1").fetchone()
            raise ReportError(f"{path}: corrupt store: {table}.{col} holds {bad!r}, "
                              f"not {' or '.join(kinds)}")


def _episode_types(con: sqlite3.Connection, path: Path) -> NoReturn:
    """The slow, naming check of the episodes' types: run only once a fast read has failed."""
    _check_types(con, path, "episodes", [("episode", _INTEGER)] + [
        (name, _NUMBER if dt.kind == "f" else _INTEGER) for name, dt in COLUMNS.items()])
    raise ReportError(f"{path}: corrupt store: the episodes table holds non-numeric values")


def _check_ranges(arrays: dict[str, NDArray[Any]], run_id: str, path: Path,
                  n_phases: int) -> None:
    """Refuse stored episode values outside their range (success 0/1, phase < n_phases, ...);
    the arrays as stored (schema 3's integer BLOBs hold whole numbers by their type)."""
    for name, dt in COLUMNS.items():
        a = arrays[name]
        if dt.kind == "f":
            if not np.all(np.isfinite(a)):
                raise ReportError(f"{path}: corrupt store: run {run_id}: episodes.{name} holds "
                                  "non-finite values")
            continue
        high = 1 if dt.kind == "b" else (n_phases - 1 if name == "phase" else None)
        lo, hi = float(a.min()), float(a.max())
        fraction = a.dtype.kind == "f" and bool(np.any(a != np.floor(a)))  # (schema 2's REALs)
        if lo < 0 or (high is not None and hi > high) or fraction:
            bound = f"whole numbers in [0, {high}]" if high is not None else "whole numbers >= 0"
            raise ReportError(f"{path}: corrupt store: run {run_id}: episodes.{name} ranges "
                              f"over [{lo:g}, {hi:g}], must be {bound}")


_EVAL_SQL = f"SELECT {', '.join(EVAL_COLUMNS)} FROM evaluations WHERE run_id = ? ORDER BY rowid"
_ALL_EVAL_SQL = f"SELECT run_id, {', '.join(EVAL_COLUMNS)} FROM evaluations ORDER BY rowid"


def _eval_problem(arr: NDArray[np.float64], n_phases: int) -> tuple[str, float] | None:
    """The first column of evaluation rows arr [K, columns] with a value out of its range, and
    that value; None when every value is in range."""
    limits = {"success": 1.0, "phase": float(n_phases - 1)}
    for i, (name, dt) in enumerate(EVAL_COLUMNS.items()):
        a = arr[:, i]
        bad = (~np.isfinite(a)) if dt.kind == "f" else (
            (a < 0) | (a > limits.get(name, np.inf)) | (a != np.floor(a)))
        if np.any(bad):
            return name, float(a[bad][0])
    return None


def _eval_columns(arr: NDArray[np.float64]) -> dict[str, NDArray[np.float64]]:
    """Evaluation rows arr [K, columns] as one array per `EVAL_COLUMNS` name."""
    return {name: arr[:, i] for i, name in enumerate(EVAL_COLUMNS)}


def _all_evaluations(con: sqlite3.Connection, n_phases: int
                     ) -> dict[str, dict[str, NDArray[np.float64]]] | None:
    """Every run's greedy evaluation episodes (`_eval_columns`) by run id, read in one query
    (one per run cost more than the rows); None when a value is not a number or out of its
    range, for the caller to read run by run (`_evaluations`), which names the run and the
    column."""
    rows = con.execute(_ALL_EVAL_SQL).fetchall()
    if not rows:
        return {}
    try:
        arr = np.array([r[1:] for r in rows], dtype=np.float64)
    except (TypeError, ValueError):
        return None
    if _eval_problem(arr, n_phases) is not None:
        return None
    index: dict[str, list[int]] = {}
    for i, r in enumerate(rows):
        index.setdefault(str(r[0]), []).append(i)
    return {run_id: _eval_columns(arr[at]) for run_id, at in index.items()}


def _evaluations(con: sqlite3.Connection, path: Path, run_id: str,
                 n_phases: int) -> dict[str, NDArray[np.float64]] | None:
    """The run's greedy evaluation episodes (SPEC 6.1) as arrays, None when it has none;
    refuses values of the wrong type or range as `_check_ranges` does for the episodes."""
    rows = con.execute(_EVAL_SQL, (run_id,)).fetchall()
    if not rows:
        return None
    try:
        arr = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise ReportError(f"{path}: corrupt store: run {run_id}: the evaluations table holds "
                          "non-numeric values") from None
    problem = _eval_problem(arr, n_phases)
    if problem is not None:
        raise ReportError(f"{path}: corrupt store: run {run_id}: evaluations.{problem[0]} holds "
                          f"{problem[1]:g}, out of its range")
    return _eval_columns(arr)


Stored = dict[str, tuple[dict[str, NDArray[Any]] | None, int]]


def _run_arrays(con: sqlite3.Connection, path: Path, runs: Sequence[RunInfo]) -> Stored:
    """Schema 3: each run's episode arrays (their stored types) and episode count, from
    `episode_arrays`; a BLOB that is not its run's `episodes` values of its field's type is
    refused, named."""
    cols = ", ".join(COLUMNS)
    out: Stored = {}
    for run_id, n, *blobs in con.execute(f"SELECT run_id, episodes, {cols} FROM episode_arrays"):
        if not isinstance(n, int) or n < 0:
            raise ReportError(f"{path}: corrupt store: episode_arrays.episodes holds {n!r}, "
                              "not a count")
        arrays: dict[str, NDArray[Any]] = {}
        for name, blob in zip(COLUMNS, blobs, strict=True):
            a = decode(blob, name, n)
            if a is None:
                what = f"{len(blob)} bytes" if isinstance(blob, bytes) else repr(blob)[:40]
                raise ReportError(
                    f"{path}: corrupt store: run {run_id}: episode_arrays.{name} holds {what}, "
                    f"not a BLOB of {n} {ARRAY_DTYPES[name].str} values")
            arrays[name] = a  # (as stored: checked by `_check_ranges`, then made float64)
        out[str(run_id)] = (arrays if n else None, n)
    return out


def _run_rows(con: sqlite3.Connection, path: Path, runs: Sequence[RunInfo]) -> Stored:
    """Schema 2: each run's episode rows from `episodes`, as arrays (float64) and their count;
    refuses non-numeric values and gaps in the episode indices."""
    cols = ", ".join(["episode", *COLUMNS])
    out: Stored = {}
    for info in runs:
        ep = con.execute(
            f"SELECT {cols} FROM episodes WHERE run_id = ? ORDER BY episode", (info.run_id,)
        ).fetchall()
        if not ep:
            out[info.run_id] = (None, 0)
            continue
        try:
            arr = np.asarray(ep, dtype=np.float64)
        except (TypeError, ValueError):
            _episode_types(con, path)
        idx = arr[:, 0].astype(int)
        if idx[0] != 0 or np.any(np.diff(idx) != 1):
            raise ReportError(f"{path}: run {info.run_id} has gaps in its episode indices")
        out[info.run_id] = ({name: arr[:, i + 1] for i, name in enumerate(COLUMNS)}, len(ep))
    return out


def _json(text: str | None, what: str, path: Path, kind: type = dict) -> Any:
    """Parse a JSON field of the store, which must hold a `kind` (an object or a list)."""
    if text is None:
        return None
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ReportError(f"{path}: {what} is not valid JSON ({err})") from None
    if not isinstance(value, kind):
        raise ReportError(f"{path}: {what} is not a JSON {'object' if kind is dict else 'list'}")
    return value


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
    """Read a results store (read-only); raise `ReportError` if it is missing or unusable."""
    con = _connect(path)
    try:
        _check_schema(con, path)
        meta = {str(k): str(v) for k, v in con.execute("SELECT key, value FROM meta")}
        scenario = _json(meta.get("scenario"), "meta scenario", path) or {}
        sp = _json(meta.get("shortest_paths"), "meta shortest_paths", path, list)
        phases = scenario.get("phases")
        phase_limit = len(phases) if isinstance(phases, list) and phases else MAX_PHASES
        _check_types(con, path, "runs", [("seed", _INTEGER), ("episodes", _INTEGER),
                                         ("wall_seconds", _NUMBER)])
        rows = con.execute(
            "SELECT run_id, algorithm, seed, params, variant, channel, episodes, wall_seconds, "
            "package_version, git_revision FROM runs WHERE status = 'done' "
            "ORDER BY algorithm, variant, seed"
        ).fetchall()
        if not rows:
            raise ReportError(f"{path}: no finished runs in the store (status 'done')")
        runs = [
            RunInfo(
                run_id=str(r[0]), algorithm=str(r[1]), seed=int(r[2]),
                params=_json(r[3], f"runs.params of {r[0]}", path) or {},
                variant=_json(r[4], f"runs.variant of {r[0]}", path) or {},
                channel=_json(r[5], f"runs.channel of {r[0]}", path) or {},
                episodes=int(r[6] or 0), wall_seconds=float(r[7] or 0.0),
                package_version=str(r[8]), git_revision=str(r[9]),
            )
            for r in rows
        ]
        data: dict[tuple[str, str], list[RunData]] = {}
        incomplete: list[str] = []
        read = _run_arrays if schema_version(con) == 3 else _run_rows
        stored = read(con, path, runs)
        every_evaluation = _all_evaluations(con, phase_limit)
        for info in runs:
            arrays, n = stored.get(info.run_id, (None, 0))
            if n != info.episodes:
                incomplete.append(info.run_id)
            if arrays is None:
                continue
            _check_ranges(arrays, info.run_id, path, phase_limit)
            key = (info.algorithm, json.dumps(info.variant, sort_keys=True))
            if every_evaluation is None:  # a bad value somewhere: run by run, to name it
                evaluations = _evaluations(con, path, info.run_id, phase_limit)
            else:
                evaluations = every_evaluation.get(info.run_id)
            floats = {name: a.astype(np.float64) for name, a in arrays.items()}  # (writable)
            data.setdefault(key, []).append(RunData(info.seed, floats, evaluations))
    except sqlite3.DatabaseError as err:
        raise ReportError(f"{path}: cannot read the store ({err})") from None
    finally:
        con.close()
    if not data:
        raise ReportError(f"{path}: the finished runs have no episodes")
    groups = sorted(
        (GroupData(a, json.loads(v), sorted(rs, key=lambda r: r.seed))
         for (a, v), rs in data.items()),
        key=_sort_key,
    )
    max_phase = max(int(np.max(r.arrays["phase"])) for g in groups for r in g.runs)
    n_phases = max(len(phases) if isinstance(phases, list) else 0, max_phase + 1)
    return Results(path, meta, scenario, sp, runs, groups, n_phases, incomplete)


# ---- the summary -----------------------------------------------------------------------------


@dataclass(frozen=True)
class SummaryRow:
    """One (algorithm, variant) of the report: its seeds and each metric over seeds.

    `metrics` maps each name of `stats.seed_metrics` (``success``, ``success_phase_0``, ...) to
    its mean and 95 % bootstrap interval over seeds; rates are fractions in [0, 1].
    `paper_success` is the paper's reported rate (a fraction) when the scenario is the paper's.
    """

    group: GroupData
    seeds: int
    paper_success: float | None
    metrics: dict[str, stats.Interval]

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
                   stats.summarize([r.metrics(res.n_phases) for r in g.runs]))
        for g in res.groups
    ]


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
    episodes = sorted({r.episodes for r in res.runs})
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
    header = ["algorithm", "seeds", "success rate [95 % CI]"]
    if greedy:
        header.append("greedy success [95 % CI]")
    if res.is_paper:
        header.append("paper's success rate")
    header += ["steps to success", "messages / episode", "bytes / episode",
               "messages / successful ep.", "bytes / successful ep.", "case base final",
               "case base mean"]
    body = []
    for row in rows:
        cells = [row.label, str(row.seeds), _pct_iv(row, "success")]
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
    and ``sweep.svg``, and ``report.md``. Raises `ReportError` when the store is missing, not
    SQLite, not of the documented schema, or has no finished runs. Figure 2 is drawn into
    `frame` (`plots.figure2_frame`, made ahead) if it is one for as many groups.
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
    except OSError as err:
        where = err.filename or out_dir
        raise ReportError(f"{where}: cannot write the report ({err.strerror or err}); the "
                          "results are stored, run `dcbrl report` on the folder later") from None
    return [*written, md]
