"""The results store: one SQLite file per results folder (schema in docs/results-store.md).

Only the parent process writes. Each finished job (its runs and all their episodes) goes in one
transaction, so a store is never half-written: an experiment killed at any moment keeps its
finished runs, and the same command resumes. dcbrl writes only into a store it recognises as its
own (SQLite's `application_id` and `user_version`, set when dcbrl creates the file): a foreign
database, a store of another experiment (another config hash), a read-only or locked store is
refused with `StoreError` before anything is trained or written.

The store owns the schema; `EpisodeRecords` and `EvalRecords` (experiments/records.py) give the
columns of the `episodes` and `evaluations` tables.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator, Mapping, Sequence
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from itertools import repeat
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from dcbrl.errors import InputError
from dcbrl.experiments.records import COLUMNS, EVAL_COLUMNS

FILENAME = "results.sqlite"
#: The first bytes of every SQLite 3 database file.
SQLITE_MAGIC = b"SQLite format 3\x00"
#: 2: the `evaluations` table (greedy evaluation, SPEC 6.1); a version-1 store is refused.
SCHEMA_VERSION = "2"
#: SQLite `PRAGMA application_id` of a dcbrl store: the bytes "dcbl".
APPLICATION_ID = 0x6463626C
#: SQLite `PRAGMA user_version` of a store of this schema (SCHEMA_VERSION as an integer).
USER_VERSION = int(SCHEMA_VERSION)
#: Seconds a write waits for another writer's lock before the store is reported as locked.
BUSY_TIMEOUT = 1.0
#: The range of an SQLite INTEGER (every stored integer must fit).
INT64 = np.iinfo(np.int64)

RUN_COLUMNS: dict[str, str] = {
    "run_id": "TEXT PRIMARY KEY", "algorithm": "TEXT NOT NULL", "seed": "INTEGER NOT NULL",
    "params": "TEXT NOT NULL", "variant": "TEXT NOT NULL", "channel": "TEXT NOT NULL",
    "episodes": "INTEGER NOT NULL", "status": "TEXT NOT NULL", "wall_seconds": "REAL NOT NULL",
    "package_version": "TEXT NOT NULL", "git_revision": "TEXT NOT NULL",
    "finished_at": "TEXT NOT NULL",
}
#: The `episodes` table: the run's key columns, then one column per `EpisodeRecords` field.
EPISODE_COLUMNS: dict[str, str] = {
    "run_id": "TEXT NOT NULL", "algorithm": "TEXT NOT NULL", "seed": "INTEGER NOT NULL",
    "episode": "INTEGER NOT NULL",
    **{name: ("REAL" if dt.kind == "f" else "INTEGER") + " NOT NULL"
       for name, dt in COLUMNS.items()},
}
#: The `evaluations` table (SPEC 6.1): the run, then one column per `EvalRecords` field; a run's
#: rows in the order they were played (rowid order), `eval_every`-th episode by episode.
EVALUATION_COLUMNS: dict[str, str] = {
    "run_id": "TEXT NOT NULL",
    **{name: ("REAL" if dt.kind == "f" else "INTEGER") + " NOT NULL"
       for name, dt in EVAL_COLUMNS.items()},
}
#: Every table and its columns, in order (docs/results-store.md).
TABLES: dict[str, tuple[str, ...]] = {
    "meta": ("key", "value"),
    "runs": tuple(RUN_COLUMNS),
    "episodes": tuple(EPISODE_COLUMNS),
    "evaluations": tuple(EVALUATION_COLUMNS),
}


def _create_sql() -> list[str]:
    def cols(spec: Mapping[str, str]) -> str:
        return ", ".join(f"{name} {kind}" for name, kind in spec.items())

    return [
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
        f"CREATE TABLE runs ({cols(RUN_COLUMNS)})",
        f"CREATE TABLE episodes ({cols(EPISODE_COLUMNS)}, PRIMARY KEY (run_id, episode)) "
        "WITHOUT ROWID",
        f"CREATE TABLE evaluations ({cols(EVALUATION_COLUMNS)})",
        "CREATE INDEX evaluations_run ON evaluations (run_id)",
    ]


class StoreError(InputError):
    """The store cannot be used: foreign, corrupt, read-only, locked or of another experiment."""


def schema_problem(db: sqlite3.Connection) -> str | None:
    """Why the database is not a dcbrl store (of this schema), or None if it is one.

    Positive identity: `application_id` and `user_version` as dcbrl sets them, and the tables
    and columns of `TABLES`. A store from before the identity pragmas (application_id 0) is
    recognised by its exact tables and meta's schema_version.
    """
    app_id = int(db.execute("PRAGMA application_id").fetchone()[0])
    version = int(db.execute("PRAGMA user_version").fetchone()[0])
    if app_id not in (0, APPLICATION_ID):
        return f"not a dcbrl results store (SQLite application_id {app_id:#x})"
    if app_id == APPLICATION_ID and version != USER_VERSION:
        older = (" (made by an older dcbrl: run the experiment again into a new folder, or "
                 "report it with the dcbrl that made it)" if version < USER_VERSION else "")
        return (f"a dcbrl store of schema version {version}; "
                f"this dcbrl reads and writes {USER_VERSION}{older}")
    tables = {str(r[0]) for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    for table, columns in TABLES.items():
        if table not in tables:
            return f"not a dcbrl results store (no table {table!r})"
        have = tuple(str(r[1]) for r in db.execute(f"PRAGMA table_info({table})"))
        if have != columns:
            return (f"not a dcbrl results store (table {table} has columns {', '.join(have)}; "
                    "see docs/results-store.md)")
    row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    if row is None or str(row[0]) != SCHEMA_VERSION:
        found = "none" if row is None else repr(row[0])
        return f"store schema_version {found}, this dcbrl reads and writes {SCHEMA_VERSION!r}"
    return None


@dataclass(frozen=True)
class RunRow:
    """One finished run to store: its `runs` row, its episode arrays (`EpisodeRecords.world`) and
    its greedy evaluation arrays (`EvalRecords.world`, None without evaluation)."""

    run_id: str
    algorithm: str
    seed: int
    params: str
    variant: str
    channel: str
    wall_seconds: float
    version: str
    revision: str
    episodes: Mapping[str, NDArray[np.generic]]
    evaluations: Mapping[str, NDArray[np.generic]] | None = None


class ResultsStore:
    """The store in `folder`, opened for writing (`bind` checks or creates it first)."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / FILENAME
        if self.path.exists() and not self.path.is_file():
            raise StoreError(f"{self.path}: not a file")
        if self.path.is_file() and self.path.stat().st_size:
            with self.path.open("rb") as f:
                if f.read(len(SQLITE_MAGIC)) != SQLITE_MAGIC:
                    raise StoreError(f"{self.path}: not an SQLite database, so not a dcbrl "
                                     "results store; dcbrl writes only into stores it made, "
                                     "choose another output folder")
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None, timeout=BUSY_TIMEOUT)
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: cannot open the results store ({err})") from None

    def close(self) -> None:
        self.db.close()

    def _error(self, err: sqlite3.Error, doing: str) -> StoreError:
        text = str(err)
        if "locked" in text or "busy" in text:
            return StoreError(f"{self.path}: locked by another process (another dcbrl run or an "
                              f"open SQLite client?); waited {BUSY_TIMEOUT:g} s while {doing}")
        if "readonly" in text or "read-only" in text:
            return StoreError(f"{self.path}: read-only, cannot {doing} (check the file's and "
                              "the folder's permissions)")
        return StoreError(f"{self.path}: cannot {doing} ({text})")

    def meta(self) -> dict[str, str]:
        return {str(k): str(v) for k, v in self.db.execute("SELECT key, value FROM meta")}

    def bind(self, config_json: str, config_hash: str, extra: dict[str, str]) -> None:
        """Create the store for this experiment, or check that it is this experiment's.

        Refuses (StoreError, the file left byte-identical) a foreign database, a store of
        another experiment, and a store that cannot be written now (read-only, locked).
        """
        try:
            empty = self.db.execute("SELECT count(*) FROM sqlite_master").fetchone()[0] == 0
            blank = empty and all(
                int(self.db.execute(f"PRAGMA {pragma}").fetchone()[0]) == 0
                for pragma in ("application_id", "user_version")
            )
            problem = None if blank else schema_problem(self.db)
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: not a dcbrl results store ({err})") from None
        if problem is not None:
            raise StoreError(f"{self.path}: {problem}; dcbrl writes only into stores it made, "
                             "choose another output folder")
        if not blank:
            meta = self.meta()
            if meta.get("config_hash") != config_hash:
                raise StoreError(
                    f"{self.path} holds the results of a different experiment (config hash "
                    f"{meta.get('config_hash', '?')[:12]}, this one {config_hash[:12]}); "
                    "choose another output folder or remove that one"
                )
            self._probe_write()
            return
        rows = {
            "schema_version": SCHEMA_VERSION,
            "config": config_json,
            "config_hash": config_hash,
            "created": datetime.now(UTC).isoformat(timespec="seconds"),
            **extra,
        }
        try:
            with self.transaction() as db:
                for stmt in _create_sql():
                    db.execute(stmt)
                db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                db.execute(f"PRAGMA user_version = {USER_VERSION}")
                db.executemany("INSERT INTO meta VALUES (?, ?)", rows.items())
        except sqlite3.Error as err:
            raise self._error(err, "create the store") from None

    def _probe_write(self) -> None:
        """Check that the store can be written now (not read-only, not locked by another
        writer) with a write that is rolled back, so the file stays byte-identical."""
        try:
            self.db.execute("BEGIN IMMEDIATE")
            try:
                self.db.execute(f"PRAGMA user_version = {USER_VERSION}")
            finally:
                self.db.execute("ROLLBACK")
        except sqlite3.Error as err:
            raise self._error(err, "write to the store") from None

    @contextmanager
    def transaction(self) -> Iterator[sqlite3.Connection]:
        self.db.execute("BEGIN IMMEDIATE")
        try:
            yield self.db
        except BaseException:
            self.db.execute("ROLLBACK")
            raise
        self.db.execute("COMMIT")

    def finished(self) -> set[str]:
        """run_ids of the runs already stored."""
        return {r[0] for r in self.db.execute("SELECT run_id FROM runs WHERE status = 'done'")}

    def write_runs(self, runs: Sequence[RunRow]) -> None:
        """Store finished runs (one job's), their episodes and evaluations in one transaction.

        Rows go to SQLite straight from the arrays (`tolist` per column, zipped), so writing
        costs about a microsecond per episode. Values that SQLite cannot hold are refused.
        """
        for run in runs:
            _check_run(run)
        finished = datetime.now(UTC).isoformat(timespec="seconds")
        names = tuple(COLUMNS)
        marks = ", ".join("?" for _ in EPISODE_COLUMNS)
        eval_marks = ", ".join("?" for _ in EVALUATION_COLUMNS)
        try:
            with self.transaction() as db:
                for run in runs:
                    n = len(run.episodes["success"])
                    db.execute(
                        "INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?, 'done', ?, ?, ?, ?)",
                        (run.run_id, run.algorithm, run.seed, run.params, run.variant,
                         run.channel, n, run.wall_seconds, run.version, run.revision, finished),
                    )
                    cols = [run.episodes[name].tolist() for name in names]
                    db.executemany(
                        f"INSERT INTO episodes VALUES ({marks})",
                        zip(repeat(run.run_id), repeat(run.algorithm), repeat(run.seed),
                            range(n), *cols, strict=False),
                    )
                    if run.evaluations is not None:
                        ev = [run.evaluations[name].tolist() for name in EVAL_COLUMNS]
                        db.executemany(f"INSERT INTO evaluations VALUES ({eval_marks})",
                                       zip(repeat(run.run_id), *ev, strict=False))
        except sqlite3.Error as err:
            raise self._error(err, "store the finished runs") from None


def _check_run(run: RunRow) -> None:
    """Refuse a run whose values do not fit the store's columns (nothing is written)."""
    if not INT64.min <= run.seed <= INT64.max:
        raise StoreError(f"seed {run.seed} does not fit an SQLite INTEGER (64-bit)")
    tables = [("episode", run.episodes, COLUMNS)]
    if run.evaluations is not None:
        tables.append(("evaluation", run.evaluations, EVAL_COLUMNS))
    for what, arrays, columns in tables:
        lengths = {name: len(arrays[name]) for name in columns}
        if len(set(lengths.values())) != 1:
            raise StoreError(f"run {run.run_id}: {what} columns of unequal lengths {lengths}")
        for name, dtype in columns.items():
            kind = np.asarray(arrays[name]).dtype.kind
            if (kind == "f") != (dtype.kind == "f") or kind not in "biuf":
                raise StoreError(f"run {run.run_id}: {what} column {name} is {kind!r}, "
                                 f"expected {dtype}")


def dump_json(obj: object) -> str:
    return json.dumps(obj, sort_keys=True)
