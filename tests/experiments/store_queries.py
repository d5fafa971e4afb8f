"""Read-only queries on a results folder's store, shared by the runner and backend tests."""

from __future__ import annotations

import sqlite3
from pathlib import Path

from dcbrl.experiments.store import episodes_sql


def episodes_table(folder: Path) -> list[tuple[object, ...]]:
    """Every episode row of the folder's store, in a fixed order."""
    with episodes_sql(folder / "results.sqlite") as db:
        return db.execute("SELECT * FROM episodes ORDER BY run_id, episode").fetchall()


def stored_runs(folder: Path) -> int:
    """How many runs the store holds (0 while it does not exist yet, or stays locked for a
    second: a poller that gave up at once missed the runs of a loaded machine's short writes)."""
    try:
        with sqlite3.connect(folder / "results.sqlite", timeout=1.0) as db:
            return int(db.execute("SELECT COUNT(*) FROM runs").fetchone()[0])
    except sqlite3.Error:
        return 0
