"""`dcbrl export`: a results folder's runs, episodes and greedy evaluations in other tools' formats.

- ``csv``: ``runs.csv``, ``episodes.csv``, ``evaluations.csv``, the tidy tables of
  `dcbrl.results.ResultSet.table` (standard library `csv`; reals written with Python's shortest
  round-trip repr, so a value read back is the stored one).
- ``parquet``: the same three tables as Parquet files (pyarrow, the ``dcbrl[parquet]`` extra),
  each with the store's scenario and config hash in its schema metadata.
- ``marl-eval``: ``marl-eval.json``, the layout `instadeepai/marl-eval` reads (Gorsane et al.,
  NeurIPS 2022): environment -> task -> algorithm -> run -> ``step_k`` with the greedy evaluation
  episodes of the k-th evaluation point (SPEC 6.1) and ``absolute_metrics`` (see `marl_eval`).

The export goes into a folder (default ``FOLDER/export``) with a ``manifest.json`` naming each
file it wrote and its SHA-256: a second export replaces only files the manifest lists unchanged,
so a file dcbrl did not write, or one edited since, is never overwritten. Each file is written
to a temporary name and renamed, so an interrupted export leaves no half-written file.
"""

from __future__ import annotations

import csv
import hashlib
import io
import json
import os
import tempfile
from collections.abc import Callable, Iterator, Mapping, Sequence
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

import numpy as np

from dcbrl import ENV_ID, ROVER_ENV_ID
from dcbrl.errors import InputError
from dcbrl.results import RUN_KEYS, TABLES, ResultSet, StoredRun, Table, group_label

FORMATS = ("csv", "parquet", "marl-eval")
#: The export folder's record of what dcbrl wrote into it.
MANIFEST = "manifest.json"
#: The manifest's marker key and version.
MANIFEST_KEY = "dcbrl_export"
MANIFEST_VERSION = 1
#: The greedy evaluation fields marl-eval gets at each step, by their marl-eval names.
MARL_EVAL_METRICS = {"success": "success", "return": "team_return", "steps": "steps"}


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


_UMASK = _umask()


class ExportError(InputError):
    """The export cannot be written: names the file and why (exit status 2)."""


def files_of(fmt: str) -> list[str]:
    """The files an export of format `fmt` writes."""
    if fmt == "csv":
        return [f"{t}.csv" for t in TABLES]
    if fmt == "parquet":
        return [f"{t}.parquet" for t in TABLES]
    if fmt == "marl-eval":
        return ["marl-eval.json"]
    raise ExportError(f"unknown export format {fmt!r} (known: {', '.join(FORMATS)})")


def export(res: ResultSet, fmt: str, out: Path) -> list[Path]:
    """Write the result set `res` in format `fmt` into the folder `out`; the paths written."""
    names = files_of(fmt)
    writers: dict[str, Callable[[IO[bytes]], object]]
    if fmt == "csv":
        writers = {f"{t}.csv": _csv_writer(res.table(t)) for t in TABLES}
    elif fmt == "parquet":
        writers = {f"{t}.parquet": _parquet_writer(res, t) for t in TABLES}
    else:
        doc = marl_eval(res)
        writers = {"marl-eval.json": lambda f: f.write(json.dumps(doc).encode())}
    with _export_folder(out, names) as record:
        return [record(name, writers[name]) for name in names]


# ---- the export folder -----------------------------------------------------------------------


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with path.open("rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _read_manifest(out: Path) -> dict[str, str]:
    """The files a previous export wrote into `out` and their hashes ({} when none)."""
    path = out / MANIFEST
    if not path.exists():
        return {}
    try:
        doc = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ExportError(f"{path}: not a dcbrl export manifest ({err}); dcbrl writes only into "
                          "files it made: choose another --out") from None
    files = doc.get("files") if isinstance(doc, dict) else None
    if (not isinstance(doc, dict) or doc.get(MANIFEST_KEY) != MANIFEST_VERSION
            or not isinstance(files, dict)
            or not all(isinstance(k, str) and isinstance(v, str) for k, v in files.items())):
        raise ExportError(f"{path}: not a dcbrl export manifest; dcbrl writes only into files it "
                          "made: choose another --out")
    return dict(files)


def claim(out: Path, names: list[str]) -> dict[str, str]:
    """Check, before anything is written, that the folder `out` may take the files `names`: a
    name that exists must be one a dcbrl export (or compare) wrote and left unchanged (its
    manifest says so); ExportError naming it otherwise. Makes `out`; returns the manifest."""
    if out.exists() and not out.is_dir():
        raise ExportError(f"{out}: not a folder (dcbrl writes a folder of files)")
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise ExportError(f"{out}: cannot make the folder ({err.strerror or err})") from None
    known = _read_manifest(out)
    for name in names:
        path = out / name
        if path.is_symlink() or (path.exists() and not path.is_file()):
            raise ExportError(f"{path}: not a regular file; choose another --out")
        if path.exists() and (name not in known or _sha256(path) != known[name]):
            why = "changed since dcbrl wrote it" if name in known else "not written by dcbrl"
            raise ExportError(f"{path}: exists and was {why}; it is left as it is: move it "
                              "away or choose another --out")
    return known


def seal(out: Path, known: Mapping[str, str], written: Sequence[Path]) -> None:
    """Record the files `written` into `out` (and those `known` before) in its manifest."""
    doc = {MANIFEST_KEY: MANIFEST_VERSION,
           "files": {**known, **{p.name: _sha256(p) for p in written}}}
    _atomic(out / MANIFEST, lambda f: f.write(json.dumps(doc, indent=1, sort_keys=True).encode()))


@contextmanager
def _export_folder(out: Path, names: list[str]
                   ) -> Iterator[Callable[[str, Callable[[IO[bytes]], object]], Path]]:
    """`claim` `out`, then give a function that writes one file atomically; `seal` what was
    written (even when a later file failed)."""
    known = claim(out, names)
    written: list[Path] = []

    def record(name: str, write: Callable[[IO[bytes]], object]) -> Path:
        _atomic(out / name, write)
        written.append(out / name)
        return out / name

    try:
        yield record
    except OSError as err:
        raise ExportError(f"{err.filename or out}: cannot write the export "
                          f"({err.strerror or err})") from None
    finally:
        if written:
            seal(out, known, written)


def _atomic(path: Path, write: Callable[[IO[bytes]], object]) -> None:
    """Write `path` through a temporary file in its folder, renamed over it when complete."""
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)  # as open() would make it (mkstemp makes it 0600)
        with os.fdopen(fd, "wb") as f:
            write(f)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


# ---- CSV -------------------------------------------------------------------------------------


def _text(a: np.ndarray[Any, Any]) -> list[Any]:
    """A column as the values csv writes: numbers as Python numbers (repr: exact), a missing
    variant value as "", booleans as true/false (JSON's spelling)."""
    if a.dtype != object:
        return a.tolist()  # type: ignore[no-any-return]
    return ["" if v is None else json.dumps(v) if isinstance(v, bool) else v for v in a]


def _csv_writer(table: Table) -> Callable[[IO[bytes]], object]:
    """Write `table` as CSV: a header, then one row per table row.

    The run's key columns (`RUN_KEYS`, then ``variant.*``) are the same on every row of a run,
    so each run's are formatted once by `csv` and its numbers joined after them (numbers need
    no quoting; `repr` is what `csv` writes): 0.6 s instead of 0.9 s for the 360 000 episodes
    of the paper's 30 seeds.
    """
    names = list(table)
    n_keys = len(RUN_KEYS) + sum(n.startswith("variant.") for n in names)
    numeric = all(table[n].dtype != object for n in names[n_keys:])

    def write(f: IO[bytes]) -> None:
        text = io.TextIOWrapper(f, encoding="utf-8", newline="")
        w = csv.writer(text, lineterminator="\n")
        w.writerow(names)
        if not numeric or names[:len(RUN_KEYS)] != list(RUN_KEYS):
            w.writerows(zip(*(_text(a) for a in table.values()), strict=True))
        else:
            run = table["run_id"]
            starts: list[int] = (np.flatnonzero(np.r_[True, run[1:] != run[:-1]]).tolist()
                                 if len(run) else [])
            ends = [*starts[1:], len(run)] if starts else []
            values = [table[n].tolist() for n in names[n_keys:]]
            prefix = io.StringIO()
            keys = csv.writer(prefix, lineterminator=",")
            for a, b in zip(starts, ends, strict=True):
                prefix.seek(0)
                prefix.truncate()
                keys.writerow(_text(np.array([table[n][a] for n in names[:n_keys]],
                                             dtype=object)))
                head = prefix.getvalue()
                text.write("".join(head + ",".join(map(repr, row)) + "\n"
                                   for row in zip(*(v[a:b] for v in values), strict=True)))
        text.flush()
        text.detach()

    return write


# ---- Parquet ---------------------------------------------------------------------------------


def _arrow_column(a: np.ndarray[Any, Any]) -> Any:
    """A column for pyarrow: NumPy numbers as they are; an object column (text, or a variant's
    values) typed by its values: all bool, all numbers (float64), else text (JSON for non-text),
    None as null."""
    import pyarrow as pa

    if a.dtype != object:
        return a
    values = [v for v in a if v is not None]
    if values and all(isinstance(v, bool) for v in values):
        return pa.array(list(a), type=pa.bool_())
    if values and all(isinstance(v, int | float) and not isinstance(v, bool) for v in values):
        return pa.array([None if v is None else float(v) for v in a], type=pa.float64())
    return pa.array([None if v is None else v if isinstance(v, str) else json.dumps(v)
                     for v in a], type=pa.string())


def _parquet_writer(res: ResultSet, name: str) -> Callable[[IO[bytes]], object]:
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ExportError("--format parquet needs pyarrow: pip install 'dcbrl[parquet]'") from None
    table = res.table(name)  # type: ignore[arg-type]
    meta = {"dcbrl": json.dumps({"table": name, "scenario": res.scenario_name,
                                 "config_hash": res.meta.get("config_hash", "")})}
    arrow = pa.table({k: _arrow_column(v) for k, v in table.items()}).replace_schema_metadata(meta)

    def write(f: IO[bytes]) -> None:
        pq.write_table(arrow, f)

    return write


# ---- marl-eval -------------------------------------------------------------------------------


def environment_name(res: ResultSet) -> str:
    """marl-eval's environment: dcbrl's PettingZoo id of the world the scenario is of."""
    return ROVER_ENV_ID if "rovers" in res.scenario else ENV_ID


def _split_variant(variant: Mapping[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    """A run's swept values as (the task's: channel and scenario values, the algorithm's:
    learner parameters)."""
    task = {k: v for k, v in variant.items() if k.split(".")[0] in ("channel", "scenario")}
    return task, {k: v for k, v in variant.items() if k not in task}


def task_name(scenario: str, run: StoredRun) -> str:
    """marl-eval's task: the scenario's name, with the run's swept channel values if any."""
    task, _ = _split_variant(run.variant)
    return group_label(scenario, task)


def algorithm_name(run: StoredRun) -> str:
    """marl-eval's algorithm: the paper's name with the run's swept learner parameters (commas,
    which marl-eval refuses in a name, become semicolons)."""
    _, algo = _split_variant(run.variant)
    return group_label(run.algorithm, algo).replace(",", ";")


def _best_point(points: list[dict[str, Any]]) -> int:
    """The evaluation point of the best greedy policy: highest mean success, then return; the
    later one on ties (it has trained longer)."""
    keys = [(float(np.mean(p["success"])), float(np.mean(p["return"])), k)
            for k, p in enumerate(points)]
    return max(keys)[2]


def marl_eval(res: ResultSet) -> dict[str, Any]:
    """The runs' greedy evaluations in marl-eval's JSON layout (module docstring).

    ``step_k`` holds ``step_count`` (the training episodes played before the k-th evaluation
    point: dcbrl's unit, not environment steps) and one value per evaluation episode of
    ``success`` (0/1), ``return`` (team return) and ``steps`` (total steps). marl-eval's
    ``absolute_metrics`` is the best joint policy's score over 10x the evaluation episodes
    (Gorsane et al. 2022); dcbrl keeps no policy per point, so it holds the episodes of the best
    point (`_best_point`), not 10x as many: an optimistic estimate, said in docs/results-store.md.
    Runs without evaluations are left out; ExportError when none has any.
    """
    env: dict[str, Any] = {}
    for run in res.runs:
        ev = run.evaluations
        if ev is None or not len(ev["success"]):
            continue
        at = ev["episode"]
        points: list[dict[str, Any]] = []
        for episode in dict.fromkeys(at.tolist()):
            mask = at == episode
            step: dict[str, Any] = {"step_count": int(episode)}
            for metric, column in MARL_EVAL_METRICS.items():
                step[metric] = ev[column][mask].tolist()
            points.append(step)
        steps: dict[str, Any] = {f"step_{k}": p for k, p in enumerate(points)}
        best = points[_best_point(points)]
        steps["absolute_metrics"] = {m: best[m] for m in MARL_EVAL_METRICS}
        algos = env.setdefault(task_name(res.scenario_name, run), {})
        algos.setdefault(algorithm_name(run), {})[f"seed_{run.seed}"] = steps
    if not env:
        raise ExportError(f"{res.path}: no run has greedy evaluations (SPEC 6.1), which the "
                          "marl-eval layout is made of; run with eval_episodes > 0, or export "
                          "--format csv")
    return {environment_name(res): env}
