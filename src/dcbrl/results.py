"""Results for analysis: a results folder's runs, episodes and greedy evaluations as NumPy arrays.

``dcbrl.results.load(folder)`` reads the folder's ``results.sqlite`` (docs/results-store.md)
read-only and checks it as the report does: a foreign, corrupt or hand-edited store is refused with
`ResultsError`, naming the file and the column. Every array keeps the stored values exactly (the
integer fields as int64, the returns as float64), so what a notebook, an export or the report reads
is what the store holds::

    from dcbrl.results import load

    res = load("results/paper")
    for run in res.runs:
        print(run.algorithm, run.seed, run.episodes["success"].mean())
    df = res.frame("episodes")        # one row per episode (needs pandas)

The tidy tables (`ResultSet.table`) have one row per run, per training episode or per greedy
evaluation episode, with the run's key columns (run id, scenario, algorithm, its label, seed and
one ``variant.KEY`` column per swept value) first; `dcbrl export` writes exactly these.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any, Literal, NoReturn

import numpy as np
from numpy.typing import NDArray

from dcbrl.errors import InputError
from dcbrl.experiments.records import COLUMNS, EVAL_COLUMNS
from dcbrl.experiments.store import (
    ARRAY_DTYPES,
    decode,
    open_read_only,
    schema_problem,
    schema_version,
)
from dcbrl.experiments.store import FILENAME as STORE
from dcbrl.learners.params import LABELS

if TYPE_CHECKING:
    import pandas

#: The most phases a stored episode may name when the stored scenario does not list its phases.
MAX_PHASES = 1000
#: A swept value (a variant's value of one parameter).
Scalar = bool | int | float | str | None
#: The tidy tables of a result set.
TableName = Literal["runs", "episodes", "evaluations"]
TABLES: tuple[TableName, ...] = ("runs", "episodes", "evaluations")
#: The first columns of every table, the run's keys (then one ``variant.KEY`` per swept value).
RUN_KEYS = ("run_id", "scenario", "algorithm", "label", "seed")
#: A table: its columns in order, one NumPy array each (integers int64, reals float64, text
#: object arrays of str; a variant value a run does not have is None).
Table = dict[str, NDArray[Any]]


class ResultsError(InputError):
    """The results store cannot be read; the message names the file and the problem."""


@dataclass(frozen=True)
class StoredRun:
    """One finished run: its `runs` row and its arrays as stored (SPEC section 5, 6.1).

    `episodes` maps each `records.COLUMNS` name to the run's per-episode values (None when the
    run stored none); `evaluations` each `records.EVAL_COLUMNS` name to its greedy evaluation
    episodes (None without evaluation). `n_episodes` is the count the `runs` row states.
    """

    run_id: str
    algorithm: str
    seed: int
    params: dict[str, Any]
    variant: dict[str, Scalar]
    channel: dict[str, Any]
    n_episodes: int
    wall_seconds: float
    package_version: str
    git_revision: str
    episodes: Mapping[str, NDArray[Any]] | None = None
    evaluations: Mapping[str, NDArray[Any]] | None = None

    @property
    def label(self) -> str:
        """Display name, e.g. ``DCBRL`` or ``DCBRL p_cb=0.5 channel.delay=2``."""
        return group_label(self.algorithm, self.variant)


def group_label(algorithm: str, variant: Mapping[str, Scalar]) -> str:
    """The paper's display name of the algorithm, followed by the swept values, if any."""
    name = LABELS.get(algorithm, algorithm)
    parts = [f"{k}={format_value(v)}" for k, v in sorted(variant.items())]
    return " ".join([name, *parts])


def format_value(v: Scalar) -> str:
    return json.dumps(v) if isinstance(v, str | bool) or v is None else f"{v:g}"


@dataclass(frozen=True)
class ResultSet:
    """A results store read into memory: its meta, scenario and finished runs (in the order
    algorithm, variant, seed)."""

    path: Path
    meta: dict[str, str]
    scenario: dict[str, Any]
    shortest_paths: list[list[int | None]] | None
    runs: list[StoredRun]
    #: phases of the scenario (or of the episodes, if they name more)
    n_phases: int
    #: run_ids whose stored episodes differ in number from `runs.episodes`
    incomplete: list[str]

    @property
    def folder(self) -> Path:
        return self.path.parent

    @property
    def scenario_name(self) -> str:
        return str(self.scenario.get("name", "unknown"))

    @property
    def variant_keys(self) -> list[str]:
        """The swept parameters of the experiment, sorted (empty without a sweep)."""
        return sorted({k for r in self.runs for k in r.variant})

    def table(self, name: TableName) -> Table:
        """The tidy table `name`: ``runs`` (one row per run), ``episodes`` (per training
        episode, numbered from 0) or ``evaluations`` (per greedy evaluation episode, in the
        order played)."""
        if name == "runs":
            return self._runs_table()
        if name not in ("episodes", "evaluations"):
            raise ValueError(f"unknown table {name!r} (known: {', '.join(TABLES)})")
        columns = COLUMNS if name == "episodes" else EVAL_COLUMNS
        parts = [(r, getattr(r, name)) for r in self.runs]
        parts = [(r, a) for r, a in parts if a is not None]
        lengths = [len(a["success"]) for _, a in parts]
        out = self._key_columns([r for r, _ in parts], lengths)
        if name == "episodes":
            out["episode"] = np.concatenate(
                [np.arange(n, dtype=np.int64) for n in lengths] or [np.zeros(0, np.int64)])
        for col, dt in columns.items():
            kind = np.float64 if dt.kind == "f" else np.int64
            out[col] = np.concatenate([np.asarray(a[col], dtype=kind) for _, a in parts]
                                      or [np.zeros(0, kind)])
        return out

    def _key_columns(self, runs: Sequence[StoredRun], lengths: Sequence[int]) -> Table:
        """The run's key columns repeated over its rows: run_id, scenario, algorithm, label,
        seed, then ``variant.KEY`` for each swept parameter."""
        def rep(values: Sequence[Any], dtype: Any = object) -> NDArray[Any]:
            a = np.empty(len(values), dtype=dtype)
            a[:] = values
            return np.repeat(a, lengths)

        out: Table = {
            "run_id": rep([r.run_id for r in runs]),
            "scenario": rep([self.scenario_name] * len(runs)),
            "algorithm": rep([r.algorithm for r in runs]),
            "label": rep([r.label for r in runs]),
            "seed": rep([r.seed for r in runs], np.int64),
        }
        for key in self.variant_keys:
            out[f"variant.{key}"] = rep([r.variant.get(key) for r in runs])
        return out

    def _runs_table(self) -> Table:
        out = self._key_columns(self.runs, [1] * len(self.runs))
        out["episodes"] = np.array([r.n_episodes for r in self.runs], dtype=np.int64)
        out["evaluation_episodes"] = np.array(
            [0 if r.evaluations is None else len(r.evaluations["success"]) for r in self.runs],
            dtype=np.int64)
        out["wall_seconds"] = np.array([r.wall_seconds for r in self.runs], dtype=np.float64)
        for col in ("params", "channel"):
            out[col] = _objects([json.dumps(getattr(r, col), sort_keys=True) for r in self.runs])
        out["package_version"] = _objects([r.package_version for r in self.runs])
        out["git_revision"] = _objects([r.git_revision for r in self.runs])
        return out

    def frame(self, name: TableName = "episodes") -> pandas.DataFrame:
        """The tidy table `name` as a pandas DataFrame (pandas is an optional dependency:
        ``pip install 'dcbrl[pandas]'``)."""
        try:
            import pandas
        except ImportError:
            raise ImportError("ResultSet.frame needs pandas: pip install 'dcbrl[pandas]' (or use "
                              "ResultSet.table, the same columns as NumPy arrays)") from None
        return pandas.DataFrame(self.table(name))


def _objects(values: Sequence[Any]) -> NDArray[Any]:
    a = np.empty(len(values), dtype=object)
    a[:] = values
    return a


def load(folder: str | Path) -> ResultSet:
    """The finished runs of the results folder `folder` (or of the store file itself), read
    read-only; `ResultsError` when there is no store, it is not dcbrl's, or it is corrupt."""
    path = Path(folder)
    if path.is_dir() or not path.suffix:
        path = path / STORE
    return read_store(path)


# ---- reading the store -----------------------------------------------------------------------


def _connect(path: Path) -> sqlite3.Connection:
    if not path.exists():
        raise ResultsError(f"{path}: no results store here (run the experiment first)")
    if not path.is_file():
        raise ResultsError(f"{path}: not a file")
    try:
        con = open_read_only(path)
        con.execute("SELECT name FROM sqlite_master").fetchall()
    except sqlite3.DatabaseError as err:
        raise ResultsError(f"{path}: not an SQLite database ({err})") from None
    return con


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
            raise ResultsError(f"{path}: corrupt store: {table}.{col} holds {bad!r}, "
                               f"not {' or '.join(kinds)}")


def _episode_types(con: sqlite3.Connection, path: Path) -> NoReturn:
    """The slow, naming check of the episodes' types: run only once a fast read has failed."""
    _check_types(con, path, "episodes", [("episode", _INTEGER)] + [
        (name, _NUMBER if dt.kind == "f" else _INTEGER) for name, dt in COLUMNS.items()])
    raise ResultsError(f"{path}: corrupt store: the episodes table holds non-numeric values")


def _check_ranges(arrays: Mapping[str, NDArray[Any]], run_id: str, path: Path,
                  n_phases: int) -> None:
    """Refuse stored episode values outside their range (success 0/1, phase < n_phases, ...);
    the arrays as stored (schema 3's integer BLOBs hold whole numbers by their type)."""
    for name, dt in COLUMNS.items():
        a = arrays[name]
        if dt.kind == "f":
            if not np.all(np.isfinite(a)):
                raise ResultsError(f"{path}: corrupt store: run {run_id}: episodes.{name} holds "
                                   "non-finite values")
            continue
        high = 1 if dt.kind == "b" else (n_phases - 1 if name == "phase" else None)
        lo, hi = float(a.min()), float(a.max())
        fraction = a.dtype.kind == "f" and bool(np.any(a != np.floor(a)))  # (schema 2's REALs)
        if lo < 0 or (high is not None and hi > high) or fraction:
            bound = f"whole numbers in [0, {high}]" if high is not None else "whole numbers >= 0"
            raise ResultsError(f"{path}: corrupt store: run {run_id}: episodes.{name} ranges "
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


def _eval_columns(arr: NDArray[np.float64]) -> dict[str, NDArray[Any]]:
    """Evaluation rows arr [K, columns] (checked) as one array per `EVAL_COLUMNS` name, the
    integer fields as int64 (the values as stored: whole numbers)."""
    return {name: arr[:, i] if dt.kind == "f" else arr[:, i].astype(np.int64)
            for i, (name, dt) in enumerate(EVAL_COLUMNS.items())}


def _all_evaluations(con: sqlite3.Connection, n_phases: int
                     ) -> dict[str, dict[str, NDArray[Any]]] | None:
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
                 n_phases: int) -> dict[str, NDArray[Any]] | None:
    """The run's greedy evaluation episodes (SPEC 6.1) as arrays, None when it has none;
    refuses values of the wrong type or range as `_check_ranges` does for the episodes."""
    rows = con.execute(_EVAL_SQL, (run_id,)).fetchall()
    if not rows:
        return None
    try:
        arr = np.asarray(rows, dtype=np.float64)
    except (TypeError, ValueError):
        raise ResultsError(f"{path}: corrupt store: run {run_id}: the evaluations table holds "
                           "non-numeric values") from None
    problem = _eval_problem(arr, n_phases)
    if problem is not None:
        raise ResultsError(f"{path}: corrupt store: run {run_id}: evaluations.{problem[0]} "
                           f"holds {problem[1]:g}, out of its range")
    return _eval_columns(arr)


Stored = dict[str, tuple[dict[str, NDArray[Any]] | None, int]]


def _run_arrays(con: sqlite3.Connection, path: Path, runs: Sequence[StoredRun]) -> Stored:
    """Schema 3: each run's episode arrays (their stored types) and episode count, from
    `episode_arrays`; a BLOB that is not its run's `episodes` values of its field's type is
    refused, named."""
    cols = ", ".join(COLUMNS)
    out: Stored = {}
    for run_id, n, *blobs in con.execute(f"SELECT run_id, episodes, {cols} FROM episode_arrays"):
        if not isinstance(n, int) or n < 0:
            raise ResultsError(f"{path}: corrupt store: episode_arrays.episodes holds {n!r}, "
                               "not a count")
        arrays: dict[str, NDArray[Any]] = {}
        for name, blob in zip(COLUMNS, blobs, strict=True):
            a = decode(blob, name, n)
            if a is None:
                what = f"{len(blob)} bytes" if isinstance(blob, bytes) else repr(blob)[:40]
                raise ResultsError(
                    f"{path}: corrupt store: run {run_id}: episode_arrays.{name} holds {what}, "
                    f"not a BLOB of {n} {ARRAY_DTYPES[name].str} values")
            arrays[name] = a
        out[str(run_id)] = (arrays if n else None, n)
    return out


def _run_rows(con: sqlite3.Connection, path: Path, runs: Sequence[StoredRun]) -> Stored:
    """Schema 2: each run's episode rows from `episodes`, as arrays (float64, made their field's
    type once checked) and their count; refuses non-numeric values and gaps in the episodes."""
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
            raise ResultsError(f"{path}: run {info.run_id} has gaps in its episode indices")
        out[info.run_id] = ({name: arr[:, i + 1] for i, name in enumerate(COLUMNS)}, len(ep))
    return out


def _json(text: object, what: str, path: Path, kind: type = dict) -> Any:
    """Parse a JSON field of the store, which must hold a `kind` (an object or a list)."""
    if text is None:
        return None
    if not isinstance(text, str):  # (a BLOB or a number where the schema has TEXT)
        raise ResultsError(f"{path}: corrupt store: {what} holds {type(text).__name__} "
                           f"{repr(text)[:40]}, not JSON text")
    try:
        value = json.loads(text)
    except json.JSONDecodeError as err:
        raise ResultsError(f"{path}: {what} is not valid JSON ({err})") from None
    if not isinstance(value, kind):
        raise ResultsError(f"{path}: {what} is not a JSON {'object' if kind is dict else 'list'}")
    return value


def _as_stored(arrays: Mapping[str, NDArray[Any]]) -> dict[str, NDArray[Any]]:
    """Checked episode arrays in their exact types: integers (and success) int64, returns
    float64 (schema 3's BLOBs and schema 2's REAL/INTEGER columns alike)."""
    return {name: np.asarray(arrays[name], dtype=np.float64 if dt.kind == "f" else np.int64)
            for name, dt in COLUMNS.items()}


def read_store(path: Path) -> ResultSet:
    """Read the results store file `path` (read-only); `ResultsError` if it is missing or
    unusable (the checks of docs/results-store.md)."""
    con = _connect(path)
    try:
        problem = schema_problem(con, read=True)
        if problem is not None:
            raise ResultsError(f"{path}: {problem}")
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
            raise ResultsError(f"{path}: no finished runs in the store (status 'done')")
        infos = [
            StoredRun(
                run_id=str(r[0]), algorithm=str(r[1]), seed=int(r[2]),
                params=_json(r[3], f"runs.params of {r[0]}", path) or {},
                variant=_json(r[4], f"runs.variant of {r[0]}", path) or {},
                channel=_json(r[5], f"runs.channel of {r[0]}", path) or {},
                n_episodes=int(r[6] or 0), wall_seconds=float(r[7] or 0.0),
                package_version=str(r[8]), git_revision=str(r[9]),
            )
            for r in rows
        ]
        read = _run_arrays if schema_version(con) == 3 else _run_rows
        stored = read(con, path, infos)
        every_evaluation = _all_evaluations(con, phase_limit)
        runs: list[StoredRun] = []
        incomplete: list[str] = []
        for info in infos:
            arrays, n = stored.get(info.run_id, (None, 0))
            if n != info.n_episodes:
                incomplete.append(info.run_id)
            if arrays is None:
                runs.append(info)
                continue
            _check_ranges(arrays, info.run_id, path, phase_limit)
            if every_evaluation is None:  # a bad value somewhere: run by run, to name it
                evaluations = _evaluations(con, path, info.run_id, phase_limit)
            else:
                evaluations = every_evaluation.get(info.run_id)
            runs.append(replace(info, episodes=_as_stored(arrays), evaluations=evaluations))
    except sqlite3.DatabaseError as err:
        raise ResultsError(f"{path}: cannot read the store ({err})") from None
    finally:
        con.close()
    with_episodes = [r for r in runs if r.episodes is not None]
    if not with_episodes:
        raise ResultsError(f"{path}: the finished runs have no episodes")
    max_phase = max(int(np.max(r.episodes["phase"])) for r in with_episodes if r.episodes)
    n_phases = max(len(phases) if isinstance(phases, list) else 0, max_phase + 1)
    return ResultSet(path, meta, scenario, sp, runs, n_phases, incomplete)
