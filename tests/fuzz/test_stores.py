"""Fuzzing the results store: foreign, corrupt, locked and read-only stores, and `teams` a file.

Every case goes through the CLI's entry point in-process (`dcbrl run` or `dcbrl report`) and must
end with exit status 0 or 2, no traceback, and, after a refusal, the store byte-identical.
Hypothesis draws the foreign databases (tables, columns, rows, identity pragmas) and the
corruptions (column, value); one real store, made once per module, is the base of the latter.
"""

from __future__ import annotations

import contextlib
import io
import os
import shutil
import sqlite3
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dcbrl.cli import main

EXPERIMENT = "seeds = 1\nepisodes = 4\nsave_teams = 0\n[algorithms.ma-ql]\n"
FUZZ = settings(max_examples=15, deadline=None, derandomize=True,
                suppress_health_check=[HealthCheck.function_scoped_fixture,
                                       HealthCheck.too_slow])
NAMES = st.sampled_from(["meta", "runs", "episodes", "episode_arrays", "data", "evaluations"])
COLUMN = st.sampled_from(["key", "value", "name", "val", "id", "note", "run_id", "seed"])
VALUES = st.one_of(st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=True),
                   st.text(max_size=8), st.binary(max_size=8), st.none())


def cli(argv: list[str]) -> tuple[int, str]:
    """Run the CLI in-process: (exit status, stderr); argparse's SystemExit counts as status."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as exc:
            code = int(exc.code or 0)
    return code, err.getvalue()


def run_into(folder: Path, exp: Path) -> tuple[int, str]:
    return cli(["run", str(exp), "--out", str(folder), "--workers", "1", "--no-progress"])


def check(code: int, err: str) -> None:
    assert code in (0, 2), err
    assert "Traceback" not in err, err


@pytest.fixture(scope="module")
def experiment(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("exp") / "e.toml"
    path.write_text(EXPERIMENT)
    return path


@pytest.fixture(scope="module")
def good_store(tmp_path_factory: pytest.TempPathFactory, experiment: Path) -> Path:
    """A real results folder of `EXPERIMENT` (trained once)."""
    out = tmp_path_factory.mktemp("good")
    assert run_into(out, experiment)[0] == 0
    return out / "results.sqlite"


def fresh(tmp_path: Path) -> Path:
    folder = tmp_path / f"o{len(list(tmp_path.iterdir()))}"
    folder.mkdir()
    return folder


@FUZZ
@given(tables=st.dictionaries(NAMES, st.lists(COLUMN, min_size=1, max_size=4, unique=True),
                              min_size=1, max_size=3),
       rows=st.lists(VALUES, max_size=4),
       app_id=st.sampled_from([0, 1, 0x6463626C, -5]), user_version=st.sampled_from([0, 1, 7]))
def test_a_foreign_database_is_refused_and_left_byte_identical(
    tmp_path: Path, experiment: Path, tables: dict[str, list[str]], rows: list[object],
    app_id: int, user_version: int,
) -> None:
    folder = fresh(tmp_path)
    store = folder / "results.sqlite"
    con = sqlite3.connect(store)
    for name, cols in tables.items():
        con.execute(f"CREATE TABLE {name} ({', '.join(cols)})")
        for v in rows:
            con.execute(f"INSERT INTO {name} ({cols[0]}) VALUES (?)", (v,))
    con.execute(f"PRAGMA application_id = {app_id}")
    con.execute(f"PRAGMA user_version = {user_version}")
    con.commit()
    con.close()
    before = store.read_bytes()
    code, err = run_into(folder, experiment)
    check(code, err)
    assert code == 2 and "dcbrl writes only into stores it made" in err, err
    assert store.read_bytes() == before
    check(*cli(["report", str(folder)]))
    assert store.read_bytes() == before


@FUZZ
@given(data=st.binary(min_size=1, max_size=300))
def test_a_file_that_is_not_sqlite_is_refused(
    tmp_path: Path, experiment: Path, data: bytes
) -> None:
    folder = fresh(tmp_path)
    store = folder / "results.sqlite"
    store.write_bytes(data)
    code, err = run_into(folder, experiment)
    check(code, err)
    assert code == 2
    assert store.read_bytes() == data


CORRUPTIBLE = [("runs", c) for c in ("seed", "episodes", "wall_seconds", "variant", "params")] + [
    ("episode_arrays", c) for c in ("episodes", "phase", "success", "team_return", "steps",
                                    "messages", "bytes", "cb_size")]


@settings(FUZZ, max_examples=10)
@given(target=st.sampled_from(CORRUPTIBLE),
       value=st.one_of(st.integers(-(2**63), 2**63 - 1), st.floats(allow_nan=False),
                       st.text(max_size=6), st.sampled_from(["abc", "yes", 10**9, -1, 1.5]),
                       st.binary(max_size=40)),
       every_row=st.booleans())
def test_a_corrupt_store_gives_a_clear_error_not_a_crash_or_a_hang(
    tmp_path: Path, experiment: Path, good_store: Path, target: tuple[str, str], value: object,
    every_row: bool,
) -> None:
    folder = fresh(tmp_path)
    store = folder / "results.sqlite"
    shutil.copy(good_store, store)
    table, col = target
    with sqlite3.connect(store) as con:
        where = "" if every_row else f" WHERE rowid IN (SELECT rowid FROM {table} LIMIT 1)"
        # OR IGNORE: a corruption the schema's own constraints refuse leaves that row as it
        # was; the report must then succeed or refuse just the same
        con.execute(f"UPDATE OR IGNORE {table} SET {col} = ?{where}", (value,))
    before = store.read_bytes()
    code, err = cli(["report", str(folder)])
    check(code, err)
    assert store.read_bytes() == before  # the report opens the store read-only


def test_a_locked_store_is_refused_before_training(
    tmp_path: Path, experiment: Path, good_store: Path
) -> None:
    folder = fresh(tmp_path)
    store = folder / "results.sqlite"
    shutil.copy(good_store, store)
    with sqlite3.connect(store) as con:  # a new run (another seed) would have to be trained
        con.execute("DELETE FROM episode_arrays")
        con.execute("DELETE FROM runs")
    before = store.read_bytes()
    other = sqlite3.connect(store, isolation_level=None)
    other.execute("BEGIN IMMEDIATE")  # another writer holds the lock
    try:
        code, err = run_into(folder, experiment)
    finally:
        other.execute("ROLLBACK")
        other.close()
    assert code == 2 and "locked by another process" in err, err
    assert store.read_bytes() == before


def test_teams_a_regular_file_is_refused_before_training(tmp_path: Path) -> None:
    folder = fresh(tmp_path)
    (folder / "teams").write_text("not a folder")
    exp = tmp_path / "teams.toml"
    exp.write_text("seeds = 1\nepisodes = 4\nsave_teams = 1\n[algorithms.ma-ql]\n")
    code, err = run_into(folder, exp)
    assert code == 2 and "teams: not a folder" in err, err
    assert not (folder / "results.sqlite").exists()


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes through read-only permissions")
def test_a_read_only_store_and_folder_are_refused(
    tmp_path: Path, experiment: Path, good_store: Path
) -> None:
    folder = fresh(tmp_path)
    store = folder / "results.sqlite"
    shutil.copy(good_store, store)
    with sqlite3.connect(store) as con:
        con.execute("DELETE FROM runs")
    store.chmod(0o444)
    before = store.read_bytes()
    code, err = run_into(folder, experiment)
    assert code == 2 and "read-only" in err, err
    assert store.read_bytes() == before
    folder.chmod(0o555)
    try:
        check(*cli(["report", str(folder)]))
    finally:
        folder.chmod(0o755)
