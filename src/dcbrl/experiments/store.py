"""The results store: one SQLite file per results folder (schema in docs/results-store.md).

Schema 3 stores each run's episodes as one little-endian array per `EpisodeRecords` field (a
BLOB column of `episode_arrays`, one row per run), so a job of 5 runs x 3000 episodes is 5
inserts instead of 15 000 and reading a run is one row; `episodes_sql` gives the one-row-per-
episode view (schema 2's `episodes` table) for SQL queries. Schema 2 stores are read (report,
`episodes_sql`) but not written into: `migrate` converts one, on request.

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
from typing import Any
from urllib.parse import quote

import numpy as np
from numpy.typing import NDArray

from dcbrl.errors import InputError
from dcbrl.experiments.records import COLUMNS, EVAL_COLUMNS

FILENAME = "results.sqlite"
#: The first bytes of every SQLite 3 database file.
SQLITE_MAGIC = b"SQLite format 3\x00"
#: 2: the `evaluations` table (greedy evaluation, SPEC 6.1); a version-1 store is refused.
#: 3: `episode_arrays` (one BLOB per run and field) instead of `episodes` (one row per episode).
SCHEMA_VERSION = "3"
#: Older schemas this dcbrl reads (and `migrate`s), but does not write into.
READ_ONLY_VERSIONS = (2,)
#: SQLite `PRAGMA application_id` of a dcbrl store: the bytes "dcbl".
APPLICATION_ID = 0x6463626C
#: SQLite `PRAGMA user_version` of a store of this schema (SCHEMA_VERSION as an integer).
USER_VERSION = int(SCHEMA_VERSION)
#: Seconds a write waits for another writer's lock before the store is reported as locked.
BUSY_TIMEOUT = 1.0
#: The range of an SQLite INTEGER (every stored integer must fit).
INT64 = np.iinfo(np.int64)


def _cols(spec: Mapping[str, str]) -> str:
    """The column list of a CREATE TABLE statement."""
    return ", ".join(f"{name} {kind}" for name, kind in spec.items())


RUN_COLUMNS: dict[str, str] = {
    "run_id": "TEXT PRIMARY KEY", "algorithm": "TEXT NOT NULL", "seed": "INTEGER NOT NULL",
    "params": "TEXT NOT NULL", "variant": "TEXT NOT NULL", "channel": "TEXT NOT NULL",
    "episodes": "INTEGER NOT NULL", "status": "TEXT NOT NULL", "wall_seconds": "REAL NOT NULL",
    "package_version": "TEXT NOT NULL", "git_revision": "TEXT NOT NULL",
    "finished_at": "TEXT NOT NULL",
}
#: How each `EpisodeRecords` field is stored in `episode_arrays`: its dtype, little-endian (a
#: bool as one byte, 0 or 1).
ARRAY_DTYPES: dict[str, np.dtype[Any]] = {
    name: np.dtype(np.uint8) if dt.kind == "b" else dt.newbyteorder("<")
    for name, dt in COLUMNS.items()
}
#: The `episode_arrays` table (schema 3): the run, its episode count, one BLOB per field.
ARRAY_COLUMNS: dict[str, str] = {
    "run_id": "TEXT PRIMARY KEY", "algorithm": "TEXT NOT NULL", "seed": "INTEGER NOT NULL",
    "episodes": "INTEGER NOT NULL", **{name: "BLOB NOT NULL" for name in COLUMNS},
}
#: Schema 2's `episodes` table, one row per episode: the run's key columns, then one column per
#: `EpisodeRecords` field; what `episodes_sql` presents for queries.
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
#: The optional `senders` table (SPEC 6.4): each run's final reputation per (receiver, sender)
#: (`dcbrl.experiments.faults.sender_table`). Not part of `SCHEMAS`: made by the first write
#: that carries it, so stores without it stay valid and readable.
SENDERS_COLUMNS: dict[str, str] = {
    "run_id": "TEXT NOT NULL", "receiver": "INTEGER NOT NULL", "sender": "INTEGER NOT NULL",
    "trust_up": "REAL NOT NULL", "trust_down": "REAL NOT NULL",
    "distrusted_at": "INTEGER NOT NULL", "cases": "INTEGER NOT NULL",
}
SENDERS_SQL = (f"CREATE TABLE IF NOT EXISTS senders ({_cols(SENDERS_COLUMNS)}, "
               "PRIMARY KEY (run_id, receiver, sender)) WITHOUT ROWID")
#: Every table of each schema this dcbrl reads, and its columns, in order (docs/results-store.md).
SCHEMAS: dict[int, dict[str, tuple[str, ...]]] = {
    3: {"meta": ("key", "value"), "runs": tuple(RUN_COLUMNS),
        "episode_arrays": tuple(ARRAY_COLUMNS), "evaluations": tuple(EVALUATION_COLUMNS)},
    2: {"meta": ("key", "value"), "runs": tuple(RUN_COLUMNS),
        "episodes": tuple(EPISODE_COLUMNS), "evaluations": tuple(EVALUATION_COLUMNS)},
}
#: The tables of the schema this dcbrl writes.
TABLES = SCHEMAS[USER_VERSION]


#: Schema 2's `episodes` table (what `episodes_sql` makes, as a TEMP table, for schema 3).
EPISODES_TABLE_SQL = (f"CREATE TABLE episodes ({_cols(EPISODE_COLUMNS)}, "
                      "PRIMARY KEY (run_id, episode)) WITHOUT ROWID")


def _create_sql(version: int = USER_VERSION) -> list[str]:
    """The statements that create a store of schema `version` (3; 2 for tests of reading it)."""
    episodes = (f"CREATE TABLE episode_arrays ({_cols(ARRAY_COLUMNS)})" if version == 3
                else EPISODES_TABLE_SQL)
    return [
        "CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)",
        f"CREATE TABLE runs ({_cols(RUN_COLUMNS)})",
        episodes,
        f"CREATE TABLE evaluations ({_cols(EVALUATION_COLUMNS)})",
        "CREATE INDEX evaluations_run ON evaluations (run_id)",
    ]


def encode(arrays: Mapping[str, NDArray[np.generic]], run: str = "") -> list[bytes]:
    """The BLOBs of one run's episode arrays, in `COLUMNS` order (`ARRAY_DTYPES`); StoreError
    if a value does not fit its stored type."""
    blobs = []
    for name, dtype in ARRAY_DTYPES.items():
        a = np.asarray(arrays[name])
        stored = np.ascontiguousarray(a, dtype=dtype)
        if a.dtype != dtype and not np.array_equal(stored, a):
            raise StoreError(f"run {run}: episode column {name} holds values outside {dtype}")
        blobs.append(stored.tobytes())
    return blobs


def decode(blob: object, name: str, n: int) -> NDArray[np.generic] | None:
    """The array of field `name` from its BLOB of `n` episodes; None if it is not one (the
    caller names the corruption)."""
    dtype = ARRAY_DTYPES[name]
    if not isinstance(blob, bytes) or len(blob) != n * dtype.itemsize:
        return None
    return np.frombuffer(blob, dtype=dtype)


class StoreError(InputError):
    """The store cannot be used: foreign, corrupt, read-only, locked or of another experiment."""


def schema_version(db: sqlite3.Connection) -> int:
    """The store's schema version: `user_version`, or meta's schema_version in a store from
    before the identity pragmas (0 when there is none)."""
    version = int(db.execute("PRAGMA user_version").fetchone()[0])
    if version == 0 and int(db.execute("PRAGMA application_id").fetchone()[0]) == 0:
        try:
            row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except sqlite3.Error:
            return 0
        if row is not None and str(row[0]).isdigit():
            return int(row[0])
    return version


def schema_problem(db: sqlite3.Connection, *, read: bool = False) -> str | None:
    """Why the database is not a dcbrl store this dcbrl writes into (with `read`: one it reads,
    of `READ_ONLY_VERSIONS` too), or None if it is one.

    Positive identity: `application_id` and `user_version` as dcbrl sets them, and the tables
    and columns of `SCHEMAS`. A store from before the identity pragmas (application_id 0) is
    recognised by its exact tables and meta's schema_version.
    """
    app_id = int(db.execute("PRAGMA application_id").fetchone()[0])
    if app_id not in (0, APPLICATION_ID):
        return f"not a dcbrl results store (SQLite application_id {app_id:#x})"
    version = int(db.execute("PRAGMA user_version").fetchone()[0])
    if app_id == 0 and version == 0:  # from before the pragmas: the tables and meta decide
        version = schema_version(db) if schema_version(db) in SCHEMAS else USER_VERSION
    if version not in SCHEMAS:
        older = (" (made by an older dcbrl: run the experiment again into a new folder, or "
                 "report it with the dcbrl that made it)" if version < USER_VERSION else "")
        readable = ", ".join(str(v) for v in SCHEMAS)
        return (f"a dcbrl store of schema version {version}; "
                f"this dcbrl reads {readable} and writes {USER_VERSION}{older}")
    tables = {str(r[0]) for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    for table, columns in SCHEMAS[version].items():
        if table not in tables:
            return f"not a dcbrl results store (no table {table!r})"
        have = tuple(str(r[1]) for r in db.execute(f"PRAGMA table_info({table})"))
        if have != columns:
            return (f"not a dcbrl results store (table {table} has columns {', '.join(have)}; "
                    "see docs/results-store.md)")
    row = db.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
    if row is None or str(row[0]) != str(version):
        found = "none" if row is None else repr(row[0])
        return f"store schema_version {found}, this dcbrl reads {', '.join(map(str, SCHEMAS))}"
    if version != USER_VERSION and not read:
        return OLDER_SCHEMA.format(version=version)
    return None


#: Why dcbrl does not write into a (valid) store of an older schema, and what to do.
OLDER_SCHEMA = (f"a dcbrl store of schema version {{version}} (one row per episode); this dcbrl "
                f"reads it but writes only schema {USER_VERSION} (one array per run and field, "
                "docs/results-store.md): convert it with `dcbrl migrate FOLDER`, or run into "
                "a new folder")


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
    #: its final sender reputation (`faults.sender_table`: columns of `SENDERS_COLUMNS`), or None
    senders: Mapping[str, NDArray[np.generic]] | None = None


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
            older = problem is not None and schema_problem(self.db, read=True) is None
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: not a dcbrl results store ({err})") from None
        if older:  # a valid store of an older schema: say how to convert it
            raise StoreError(f"{self.path}: {problem}")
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

        Each run's episode arrays go in as one row of BLOBs (`encode`); its few evaluation
        rows straight from the arrays (`tolist` per column, zipped). Values that the store
        cannot hold are refused before anything is written.
        """
        for run in runs:
            _check_run(run)
        finished = datetime.now(UTC).isoformat(timespec="seconds")
        marks = ", ".join("?" for _ in ARRAY_COLUMNS)
        eval_marks = ", ".join("?" for _ in EVALUATION_COLUMNS)
        sender_marks = ", ".join("?" for _ in SENDERS_COLUMNS)
        blobs = [encode(run.episodes, run.run_id) for run in runs]
        try:
            with self.transaction() as db:
                for run, arrays in zip(runs, blobs, strict=True):
                    n = len(run.episodes["success"])
                    db.execute(
                        "INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?, 'done', ?, ?, ?, ?)",
                        (run.run_id, run.algorithm, run.seed, run.params, run.variant,
                         run.channel, n, run.wall_seconds, run.version, run.revision, finished),
                    )
                    db.execute(f"INSERT INTO episode_arrays VALUES ({marks})",
                               (run.run_id, run.algorithm, run.seed, n, *arrays))
                    if run.evaluations is not None:
                        ev = [run.evaluations[name].tolist() for name in EVAL_COLUMNS]
                        db.executemany(f"INSERT INTO evaluations VALUES ({eval_marks})",
                                       zip(repeat(run.run_id), *ev, strict=False))
                    if run.senders is not None:
                        db.execute(SENDERS_SQL)
                        cols = [run.senders[name].tolist() for name in list(SENDERS_COLUMNS)[1:]]
                        db.executemany(f"INSERT INTO senders VALUES ({sender_marks})",
                                       zip(repeat(run.run_id), *cols, strict=False))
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


def open_read_only(path: Path) -> sqlite3.Connection:
    """A read-only connection to the store at `path` (nothing a reader does can change it)."""
    return sqlite3.connect(f"file:{quote(str(path.resolve()))}?mode=ro", uri=True)


def evaluation_rates(path: Path, run_ids: Sequence[str]) -> list[float] | None:
    """Each run's greedy success rate from the store's `evaluations` table (SPEC 6.1), in
    run_id order; None when the store has no such table."""
    con = open_read_only(path)
    try:
        has = con.execute("SELECT 1 FROM sqlite_master WHERE type = 'table' "
                          "AND name = 'evaluations'").fetchone()
        if has is None:
            return None
        ids = list(run_ids)
        marks = ", ".join("?" for _ in ids)
        return [float(r[0]) for r in con.execute(
            f"SELECT AVG(success) FROM evaluations WHERE run_id IN ({marks}) GROUP BY run_id",
            ids)]
    finally:
        con.close()


def sender_rows(path: Path, columns: Sequence[str]) -> list[tuple[Any, ...]]:
    """The store's `senders` table (each run's final reputation, `experiments.faults`):
    (run_id, *columns) per row, by run, receiver and sender; sqlite3.Error if it has none."""
    con = open_read_only(path)
    try:
        return con.execute(f"SELECT run_id, {', '.join(columns)} FROM senders "
                           "ORDER BY run_id, receiver, sender").fetchall()
    finally:
        con.close()


def _episode_rows(run_id: str, algorithm: str, seed: int,
                  arrays: Mapping[str, NDArray[np.generic]]) -> Iterator[tuple[Any, ...]]:
    """One run's rows of schema 2's `episodes` table: key columns, episode, then the fields."""
    n = len(arrays["success"])
    cols = [arrays[name].tolist() for name in COLUMNS]
    return zip(repeat(run_id), repeat(algorithm), repeat(seed), range(n), *cols, strict=False)


def episodes_sql(path: Path) -> sqlite3.Connection:
    """A read-only connection to the store at `path` where `episodes` has one row per episode,
    as in schema 2 (docs/results-store.md), for SQL queries: in a schema-3 store it is a TEMP
    table filled from `episode_arrays` (about 4 us per episode), in a schema-2 one the table.
    StoreError if the store is not one this dcbrl reads or an array is not what it says."""
    try:
        con = open_read_only(path)
        problem = schema_problem(con, read=True)
    except sqlite3.Error as err:
        raise StoreError(f"{path}: not a dcbrl results store ({err})") from None
    if problem is not None:
        con.close()
        raise StoreError(f"{path}: {problem}")
    if schema_version(con) == 3:
        con.execute(EPISODES_TABLE_SQL.replace("CREATE TABLE", "CREATE TEMP TABLE", 1))
        marks = ", ".join("?" for _ in EPISODE_COLUMNS)
        for run_id, algorithm, seed, n, *blobs in con.execute(
                "SELECT * FROM episode_arrays").fetchall():
            arrays = {name: decode(blob, name, int(n)) for name, blob in zip(COLUMNS, blobs,
                                                                              strict=True)}
            if any(a is None for a in arrays.values()):
                con.close()
                raise StoreError(f"{path}: corrupt store: run {run_id}: an episode array is "
                                 f"not {n} values")
            con.executemany(f"INSERT INTO temp.episodes VALUES ({marks})",
                            _episode_rows(run_id, algorithm, seed, arrays))  # type: ignore[arg-type]
    return con


def migrate(folder: Path) -> int:
    """Convert the schema-2 store in `folder` to schema 3 in place, in one transaction (an
    interrupted conversion leaves the store as it was); returns the runs converted.

    StoreError, the file unchanged, when it is not a valid dcbrl store of schema 2, or a run's
    episode rows are not whole episodes 0..n-1 of numbers that fit their arrays.
    """
    path = folder / FILENAME
    if not path.is_file():
        raise StoreError(f"{path}: no results store here")
    store = ResultsStore(folder)
    db = store.db
    try:
        try:
            problem = schema_problem(db, read=True)
            version = schema_version(db)
        except sqlite3.Error as err:
            raise StoreError(f"{path}: not a dcbrl results store ({err})") from None
        if problem is not None:
            raise StoreError(f"{path}: {problem}")
        if version == USER_VERSION:
            raise StoreError(f"{path}: already of schema {USER_VERSION}; nothing to convert")
        names = ", ".join(COLUMNS)
        try:
            with store.transaction():
                db.execute(_create_sql()[2])
                runs = db.execute("SELECT DISTINCT run_id, algorithm, seed FROM episodes "
                                  "ORDER BY run_id").fetchall()
                marks = ", ".join("?" for _ in ARRAY_COLUMNS)
                for run_id, algorithm, seed in runs:
                    rows = db.execute(f"SELECT episode, {names} FROM episodes WHERE run_id = ? "
                                      "ORDER BY episode", (run_id,)).fetchall()
                    arrays = _rows_to_arrays(rows, run_id, path)
                    db.execute(f"INSERT INTO episode_arrays VALUES ({marks})",
                               (run_id, algorithm, seed, len(rows), *encode(arrays, run_id)))
                db.execute("DROP TABLE episodes")
                db.execute("UPDATE meta SET value = ? WHERE key = 'schema_version'",
                           (SCHEMA_VERSION,))
                db.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                db.execute(f"PRAGMA user_version = {USER_VERSION}")
        except sqlite3.Error as err:
            raise store._error(err, "convert the store") from None
        db.execute("VACUUM")  # give back the old table's pages
        return len(runs)
    finally:
        store.close()


def _rows_to_arrays(rows: list[tuple[Any, ...]], run_id: str,
                    path: Path) -> dict[str, NDArray[np.generic]]:
    """A run's schema-2 episode rows (episode first) as its arrays, refusing gaps and values
    that are not numbers of their field's kind."""
    episode = [r[0] for r in rows]
    if episode != list(range(len(rows))):
        raise StoreError(f"{path}: run {run_id}: its episodes are not 0..{len(rows) - 1}")
    out: dict[str, NDArray[np.generic]] = {}
    for i, (name, dtype) in enumerate(COLUMNS.items(), start=1):
        values = [r[i] for r in rows]
        ok = float if dtype.kind == "f" else int
        if not all(type(v) is ok or (ok is float and type(v) is int) for v in values):
            raise StoreError(f"{path}: corrupt store: run {run_id}: episodes.{name} holds a "
                             f"value that is not {'a number' if ok is float else 'an integer'}")
        out[name] = np.asarray(values, dtype=np.float64 if ok is float else np.int64)
    return out
