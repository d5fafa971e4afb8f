"""One folder, one writer: a second dcbrl aimed at a folder being written is refused before it
trains, naming the holder; a killed holder's lock does not block the resume; a lock file that is
not dcbrl's is refused and left as it was."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest
from store_queries import stored_runs

from dcbrl.cli import main
from dcbrl.experiments.config import ExperimentConfig
from dcbrl.experiments.lock import LOCK_NAME, PREFIX, FolderBusy, command_line, writer_lock
from dcbrl.experiments.runner import Execution, Outcome, run_experiment
from dcbrl.experiments.store import StoreError

pytestmark = pytest.mark.skipif(sys.platform == "win32", reason="flock: POSIX only")

TINY = {"seeds": 2, "episodes": 5, "chunk": 1, "save_teams": 0, "algorithms": {"ma-ql": {}}}

#: A child that holds the folder's lock (argv[1]) until it is killed; argv[2] "fork": it forks
#: a grandchild first, which sleeps too, and prints the grandchild's pid before "ready".
HOLDER = """
import os, sys, time
from pathlib import Path
from dcbrl.experiments.lock import writer_lock
with writer_lock(Path(sys.argv[1]), "dcbrl run held.toml"):
    if sys.argv[2:] == ["fork"]:
        r, w = os.pipe()
        child = os.fork()
        if child == 0:  # past fork's after-in-child hooks (the lock's descriptor closed): say so
            os.write(w, b"x")
            time.sleep(600)
            os._exit(0)
        os.read(r, 1)  # (without it the test could race the child to the lock under load)
        print(child, flush=True)
    print("ready", flush=True)
    time.sleep(600)
"""

#: A child that only flocks the file argv[1] (whatever it holds) until it is killed.
FLOCKER = """
import fcntl, os, sys, time
fd = os.open(sys.argv[1], os.O_RDWR)
fcntl.flock(fd, fcntl.LOCK_EX)
print("ready", flush=True)
time.sleep(600)
"""


def _start(script: str, *args: str) -> tuple[subprocess.Popen[str], list[str]]:
    """`script` in a child Python, once it printed "ready"; with the lines it printed before."""
    proc = subprocess.Popen([sys.executable, "-c", script, *args], stdout=subprocess.PIPE,
                            text=True)
    assert proc.stdout is not None
    lines = []
    while (line := proc.stdout.readline().strip()) != "ready":
        if not line and proc.poll() is not None:
            pytest.fail(f"the holder ended ({proc.returncode}) before it was ready")
        lines.append(line)
    return proc, lines


@pytest.fixture
def holders() -> Iterator[list[subprocess.Popen[str]]]:
    """Child processes to kill at the end, whatever the test did."""
    procs: list[subprocess.Popen[str]] = []
    yield procs
    for proc in procs:
        if proc.poll() is None:
            proc.kill()
        proc.wait()


def _kill(proc: subprocess.Popen[str]) -> None:
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()


def _run(out: Path, **kw: object) -> Outcome:
    """The tiny experiment into `out`, no report (matplotlib is not what is tested here)."""
    config = ExperimentConfig.model_validate(TINY | kw)
    return run_experiment(config, out, Execution(workers=1, show_progress=False),
                          report=lambda folder: [])


def test_a_second_writer_is_refused_naming_the_first_and_a_killed_one_does_not_block(
        tmp_path: Path, holders: list[subprocess.Popen[str]]) -> None:
    out = tmp_path / "out"
    out.mkdir()
    proc, _ = _start(HOLDER, str(out))
    holders.append(proc)
    with pytest.raises(FolderBusy) as refused:
        _run(out)
    message = str(refused.value)
    assert f"{out} is being written by another dcbrl (pid {proc.pid} on host " in message
    assert "`dcbrl run held.toml`, since 20" in message and "choose another output" in message
    assert refused.value.holder is not None and refused.value.holder["pid"] == proc.pid
    assert not (out / "results.sqlite").exists()  # refused before the store was opened

    _kill(proc)
    assert (out / LOCK_NAME).is_file()  # the killed holder's file stays ...
    outcome = _run(out)  # ... and does not block
    assert (outcome.summary.stored, outcome.summary.skipped) == (2, 0)
    assert not (out / LOCK_NAME).exists()  # the run's own lock removed when done
    again = _run(out)  # a sequential second run resumes: everything stored, nothing trained
    assert (again.summary.stored, again.summary.skipped) == (0, 2)
    assert stored_runs(out) == 2


def test_the_cli_refuses_a_busy_folder_with_exit_2_and_no_traceback(
        tmp_path: Path, holders: list[subprocess.Popen[str]],
        capsys: pytest.CaptureFixture[str]) -> None:
    exp = tmp_path / "exp.toml"
    exp.write_text("seeds = 1\nepisodes = 5\nsave_teams = 0\n[algorithms.ma-ql]\n")
    out = tmp_path / "out"
    out.mkdir()
    proc, _ = _start(HOLDER, str(out))
    holders.append(proc)
    argv = ["run", str(exp), "--out", str(out), "--workers", "1", "--no-progress"]
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert f"is being written by another dcbrl (pid {proc.pid} " in err and "Traceback" not in err
    assert sorted(p.name for p in out.iterdir()) == [LOCK_NAME]  # nothing stored, no report
    (out / "old").mkdir()
    assert main(["migrate", str(out)]) == 2  # migrate is a writer too
    assert f"pid {proc.pid}" in capsys.readouterr().err


def test_a_forked_child_of_a_killed_holder_does_not_keep_the_lock(
        tmp_path: Path, holders: list[subprocess.Popen[str]]) -> None:
    proc, lines = _start(HOLDER, str(tmp_path), "fork")
    holders.append(proc)
    grandchild = int(lines[0])
    try:
        with pytest.raises(FolderBusy), writer_lock(tmp_path):
            pass
        _kill(proc)
        os.kill(grandchild, 0)  # still alive, with the holder's descriptors (but the lock's)
        with writer_lock(tmp_path) as mine:
            assert mine["pid"] == os.getpid()
    finally:
        os.kill(grandchild, signal.SIGKILL)


@pytest.mark.parametrize("content", [b"hello", b"", b'{"pid": 1}', b"\xff\xfe" * 10])
def test_a_lock_file_that_is_not_dcbrl_s_is_refused_and_left_as_it_was(
        tmp_path: Path, content: bytes) -> None:
    path = tmp_path / LOCK_NAME
    path.write_bytes(content)
    if not content:  # empty: dcbrl's (made, not yet written), taken over
        with writer_lock(tmp_path):
            assert json.loads(path.read_bytes())["pid"] == os.getpid()
        assert not path.exists()
        return
    with pytest.raises(StoreError, match=r"not dcbrl's writer lock.*move it away") as refused:
        _run(tmp_path)
    assert not isinstance(refused.value, FolderBusy)
    assert path.read_bytes() == content
    assert not (tmp_path / "results.sqlite").exists()


def test_a_lock_path_that_is_not_a_file_is_refused(tmp_path: Path) -> None:
    (tmp_path / "a" / LOCK_NAME).mkdir(parents=True)
    with pytest.raises(StoreError, match="not a regular file"):
        _run(tmp_path / "a")
    (tmp_path / "b").mkdir()
    target = tmp_path / "elsewhere"
    target.write_bytes(b"")
    (tmp_path / "b" / LOCK_NAME).symlink_to(target)
    with pytest.raises(StoreError, match="not a regular file"):
        _run(tmp_path / "b")
    assert target.read_bytes() == b"" and (tmp_path / "b" / LOCK_NAME).is_symlink()
    (tmp_path / "c").mkdir()
    os.mkfifo(tmp_path / "c" / LOCK_NAME)
    with pytest.raises(StoreError, match="not dcbrl's writer lock"):
        _run(tmp_path / "c")


@pytest.mark.skipif(os.geteuid() == 0, reason="root reads and writes any file")
def test_an_unwritable_lock_file_is_a_clear_error(tmp_path: Path) -> None:
    path = tmp_path / LOCK_NAME
    path.write_bytes(b"")
    path.chmod(0o400)
    with pytest.raises(StoreError, match="cannot open the folder's writer lock.*ermission"):
        _run(tmp_path)


def test_a_cut_short_record_of_a_holder_names_another_dcbrl_and_is_taken_over_later(
        tmp_path: Path, holders: list[subprocess.Popen[str]]) -> None:
    path = tmp_path / LOCK_NAME
    path.write_bytes(PREFIX + b'1, "pid": 12')  # a crash while the record was written
    proc, _ = _start(FLOCKER, str(path))
    holders.append(proc)
    with pytest.raises(FolderBusy, match=r"written by another dcbrl; wait") as refused:
        _run(tmp_path)
    assert refused.value.holder is None
    _kill(proc)
    with writer_lock(tmp_path, "test") as mine:
        assert json.loads(path.read_bytes()) == mine and mine["command"] == "test"


def test_the_lock_is_released_when_the_run_returns_or_raises(tmp_path: Path) -> None:
    _run(tmp_path)
    with writer_lock(tmp_path), pytest.raises(FolderBusy, match=f"pid {os.getpid()} "):
        _run(tmp_path)  # one writer, even in one process
    with pytest.raises(StoreError, match="different experiment"):  # raises holding the lock
        _run(tmp_path, episodes=6)
    with writer_lock(tmp_path):
        pass
    assert not (tmp_path / LOCK_NAME).exists()


def test_the_recorded_command_is_the_one_typed() -> None:
    assert command_line(["/venv/bin/dcbrl", "run", "my exp.toml"]) == "dcbrl run 'my exp.toml'"
    assert command_line(["/src/dcbrl/cli.py", "reproduce"]) == "dcbrl reproduce"
    assert command_line(["/usr/bin/pytest", "-x"]) == "pytest -x"
    assert command_line(["-c", "x"]) == "python -c x"
    assert command_line([]) == "python"
