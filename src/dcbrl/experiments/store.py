"""The results store: one SQLite file per results folder (schema in docs/results-store.md).

Only the parent process writes. Each finished run goes in one transaction, so a store is never
half-written: an experiment killed at any moment keeps its finished runs, and the same command
resumes. A store made for another experiment (another config hash) is refused.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Iterator
from contextlib import contextmanager
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

SCHEMA_VERSION = "1"
FILENAME = "results.sqlite"
EPISODE_COLUMNS = ("phase", "success", "team_return", "steps", "messages", "bytes", "cb_size")

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS runs (
    run_id TEXT PRIMARY KEY, algorithm TEXT NOT NULL, seed INTEGER NOT NULL,
    params TEXT NOT NULL, variant TEXT NOT NULL, channel TEXT NOT NULL,
    episodes INTEGER NOT NULL, status TEXT NOT NULL, wall_seconds REAL NOT NULL,
    package_version TEXT NOT NULL, git_revision TEXT NOT NULL, finished_at TEXT NOT NULL
);
CREATE TABLE IF NOT EXISTS episodes (
    run_id TEXT NOT NULL, algorithm TEXT NOT NULL, seed INTEGER NOT NULL,
    episode INTEGER NOT NULL, phase INTEGER NOT NULL, success INTEGER NOT NULL,
    team_return REAL NOT NULL, steps INTEGER NOT NULL, messages INTEGER NOT NULL,
    bytes INTEGER NOT NULL, cb_size INTEGER NOT NULL,
    PRIMARY KEY (run_id, episode)
) WITHOUT ROWID;
"""


class StoreError(ValueError):
    """The store cannot be used: unreadable, foreign, or made for another experiment."""


class ResultsStore:
    """Open (or create) the store in `folder` for the experiment with `config_hash`."""

    def __init__(self, folder: Path) -> None:
        self.path = folder / FILENAME
        try:
            self.db = sqlite3.connect(self.path, isolation_level=None)
        except sqlite3.Error as err:
            raise StoreError(f"{self.path}: cannot open the results store ({err})") from None

    def close(self) -> None:
        self.db.close()

    def meta(self) -> dict[str, str]:
        try:
            return dict(self.db.execute("SELECT key, value FROM meta").fetchall())
        except sqlite3.Error:
            return {}

    def bind(self, config_json: str, config_hash: str, extra: dict[str, str]) -> None:
        """Create the schema for this experiment, or check that the store belongs to it.

        Refuses (StoreError, nothing written) a store of another experiment or a foreign file.
        """
        try:
            tables = {r[0] for r in self.db.execute("SELECT name FROM sqlite_master")}
        except sqlite3.DatabaseError as err:
            raise StoreError(f"{self.path}: not a dcbrl results store ({err})") from None
        if tables and "meta" not in tables:
            raise StoreError(f"{self.path}: not a dcbrl results store (no meta table)")
        meta = self.meta() if tables else {}
        if meta:
            if meta.get("schema_version") != SCHEMA_VERSION:
                raise StoreError(
                    f"{self.path}: store schema version {meta.get('schema_version')!r}, "
                    f"this dcbrl writes {SCHEMA_VERSION!r}"
                )
            if meta.get("config_hash") != config_hash:
                raise StoreError(
                    f"{self.path} holds the results of a different experiment (config hash "
                    f"{meta.get('config_hash', '?')[:12]}, this one {config_hash[:12]}); "
                    "choose another output folder or remove that one"
                )
            return
        with self.transaction() as db:
            for stmt in _SCHEMA.strip().split(";"):
                if stmt.strip():
                    db.execute(stmt)
            rows = {
                "schema_version": SCHEMA_VERSION,
                "config": config_json,
                "config_hash": config_hash,
                "created": datetime.now(UTC).isoformat(timespec="seconds"),
                **extra,
            }
            db.executemany("INSERT INTO meta VALUES (?, ?)", rows.items())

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

    def write_run(
        self,
        run_id: str,
        algorithm: str,
        seed: int,
        params: str,
        variant: str,
        channel: str,
        wall_seconds: float,
        version: str,
        revision: str,
        episodes: dict[str, NDArray[np.generic]],
    ) -> None:
        """Store one finished run and all its episodes in a single transaction."""
        n = len(episodes["success"])
        cols = [episodes[c].tolist() for c in EPISODE_COLUMNS]
        rows = [
            (run_id, algorithm, seed, e, *(int(c[e]) if k != 2 else float(c[e])
                                           for k, c in enumerate(cols)))
            for e in range(n)
        ]
        with self.transaction() as db:
            db.execute(
                "INSERT INTO runs VALUES (?, ?, ?, ?, ?, ?, ?, 'done', ?, ?, ?, ?)",
                (run_id, algorithm, seed, params, variant, channel, n, wall_seconds, version,
                 revision, datetime.now(UTC).isoformat(timespec="seconds")),
            )
            db.executemany(
                "INSERT INTO episodes VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?, ?, ?)", rows
            )


def dump_json(obj: object) -> str:
    return json.dumps(obj, sort_keys=True)
