"""One folder, one writer: the lock a dcbrl takes on a results folder while it writes into it.

`writer_lock(folder)` holds an exclusive `flock` on ``folder/.dcbrl-writer.lock`` while the
`with` block runs (`runner.run_experiment`: the store's check, the training, the storing and the
report; `dcbrl migrate`). A second dcbrl aimed at the same folder, even by another path to it,
is refused at once with `FolderBusy`, naming the holder from the small JSON record the holder
wrote into the file: its pid, host, command line and start time (UTC), and the dcbrl version.

The kernel releases a flock when the last descriptor of its open file is closed, so also when
its process dies, however it dies: the file a killed dcbrl leaves behind never blocks the run
that resumes its work, and no pid has to be guessed alive or dead. A holder's record is read
only to name it; a truncated or garbled record of dcbrl's format (a crash while it was written)
names "another dcbrl". The lock's descriptor is closed in every child this process forks
(`os.register_at_fork`; children started by exec do not inherit it anyway), so that a child
outliving a killed dcbrl does not keep its folder locked.

dcbrl writes only into a lock file it made: a `.dcbrl-writer.lock` that is not a regular file,
or that holds anything but dcbrl's record (or the empty or truncated start of one), is refused
with `StoreError` and left byte-identical.

Release: the holder removes the file, then unlocks and closes it, so that a finished folder
holds no trace of the lock. Removing is safe because an acquirer checks, once it holds the lock,
that the path still names the file it locked, and starts again if the holder removed it in the
meantime; without that check, a process that opened the file just before it was removed would
lock a file no one else can find while a third creates and locks a new one. A killed holder's
file stays until the next writer of the folder takes it over (and removes it when done).

Linux and other POSIX systems only (`fcntl.flock`); on Windows the lock is a no-op. On a network
file system a flock is only as good as the system's lock support (Linux NFS maps it to a POSIX
lock on the server; a file system without locks is reported as such).
"""

from __future__ import annotations

import contextlib
import errno
import json
import os
import shlex
import socket
import stat
import sys
from collections.abc import Iterator
from datetime import UTC, datetime
from importlib.metadata import PackageNotFoundError, version
from pathlib import Path
from typing import Any

from dcbrl.experiments.store import StoreError

if sys.platform != "win32":
    import fcntl

#: The lock file in a results folder.
LOCK_NAME = ".dcbrl-writer.lock"
#: The record's first key, and the version of its format (its value).
MARKER = "dcbrl_writer_lock"
FORMAT = 1
#: Every record starts with these bytes (the marker is written first), so that even a record
#: cut short is known as dcbrl's.
PREFIX = b'{"' + MARKER.encode() + b'": '
#: The most of a lock file read (a record is a few hundred bytes).
READ_LIMIT = 1 << 16
#: The longest command line shown in a refusal.
SHOWN = 200

#: The descriptors of the locks this process holds, closed in a forked child.
_held: set[int] = set()


class FolderBusy(StoreError):
    """The folder is being written by another dcbrl (the `holder`'s record, if readable)."""

    def __init__(self, message: str, holder: dict[str, Any] | None) -> None:
        super().__init__(message)
        self.holder = holder


def _close_in_child() -> None:
    """After a fork, in the child: close the inherited descriptors of the parent's locks (the
    parent's own stay open, so its locks stay held; only a LOCK_UN would release them)."""
    for fd in list(_held):
        with contextlib.suppress(OSError):
            os.close(fd)
    _held.clear()


if sys.platform != "win32":
    os.register_at_fork(after_in_child=_close_in_child)


def command_line(argv: list[str] | None = None) -> str:
    """The process's command line as a user typed it: ``dcbrl run exp.toml`` for the console
    script and ``python -m dcbrl.cli``; otherwise the program's name and its arguments
    (``python -c ...`` for a program given as text)."""
    argv = list(sys.argv if argv is None else argv) or ["python"]
    if argv[0] == "-c":
        argv = ["python", *argv]
    program = Path(argv[0])
    dcbrl = program.name == "dcbrl" or (program.name in ("cli.py", "__main__.py")
                                        and program.parent.name == "dcbrl")
    return shlex.join(["dcbrl" if dcbrl else program.name or argv[0], *argv[1:]])


def _dcbrl_version() -> str:
    try:
        return version("dcbrl")
    except PackageNotFoundError:
        return "unknown"


def record(command: str | None = None) -> dict[str, Any]:
    """This process's record, as written into the lock file (the marker first)."""
    return {
        MARKER: FORMAT,
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "command": command_line() if command is None else command,
        "cwd": os.getcwd(),
        "started": datetime.now(UTC).isoformat(timespec="seconds"),
        "version": _dcbrl_version(),
    }


def is_ours(data: bytes) -> bool:
    """Whether a lock file's bytes are dcbrl's: empty, a record, or the start of one (a record
    cut short, or the NUL bytes a crash can leave of it)."""
    return data.startswith(PREFIX) or PREFIX.startswith(data) or not data.strip(b"\0")


def parse_record(data: bytes) -> dict[str, Any] | None:
    """The record in a lock file's bytes, or None if they are not a whole one."""
    try:
        value = json.loads(data.decode("utf-8"))
    except (UnicodeDecodeError, ValueError):
        return None
    if not isinstance(value, dict) or value.get(MARKER) is None:
        return None
    return value


def _text(value: object, limit: int = SHOWN) -> str:
    """A record's value fit for one line of a message (control characters escaped, cut)."""
    text = "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(value))
    return text if len(text) <= limit else text[: limit - 3] + "..."


def describe(holder: dict[str, Any] | None) -> str:
    """Who holds the lock, from its record: pid, host, command and start, as far as known."""
    if holder is None:
        return "another dcbrl"
    parts = []
    if "pid" in holder:
        host = f" on host {_text(holder['host'], 80)}" if "host" in holder else ""
        parts.append(f"pid {_text(holder['pid'], 20)}{host}")
    if "command" in holder:
        parts.append(f"`{_text(holder['command'])}`")
    if "started" in holder:
        parts.append(f"since {_text(holder['started'], 40)}")
    return f"another dcbrl ({', '.join(parts)})" if parts else "another dcbrl"


def _foreign(path: Path, folder: Path) -> StoreError:
    return StoreError(
        f"{path}: not dcbrl's writer lock (dcbrl makes this file to keep two dcbrl processes "
        f"from writing into {folder} at once, and writes only into files it made); move it "
        "away or choose another output folder")


def _open(path: Path, folder: Path) -> int:
    """The lock file, opened for reading and writing (made if missing); StoreError if it is
    not a regular file or cannot be opened."""
    flags = os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_NONBLOCK | os.O_CLOEXEC
    try:
        fd = os.open(path, flags, 0o644)
    except OSError as err:
        if err.errno in (errno.EISDIR, errno.ELOOP, errno.ENXIO):  # a folder, link, socket
            raise StoreError(f"{path}: not a regular file, so not dcbrl's writer lock; move "
                             "it away or choose another output folder") from None
        raise StoreError(f"{path}: cannot open the folder's writer lock "
                         f"({err.strerror or err}); check the folder's and the file's "
                         "permissions") from None
    try:
        if not stat.S_ISREG(os.fstat(fd).st_mode):  # a FIFO or a device
            raise _foreign(path, folder)
    except BaseException:
        os.close(fd)
        raise
    return fd


def _read(fd: int, path: Path) -> bytes:
    try:
        return os.pread(fd, READ_LIMIT, 0)
    except OSError as err:
        raise StoreError(f"{path}: cannot read the folder's writer lock "
                         f"({err.strerror or err})") from None


def _names_it(fd: int, path: Path) -> bool:
    """Whether `path` still names the file open at `fd` (not removed or replaced since)."""
    try:
        return os.path.samestat(os.fstat(fd), os.lstat(path))
    except OSError:
        return False


def _acquire(folder: Path) -> int:
    """The descriptor of the folder's lock file, locked; FolderBusy naming the holder, or
    StoreError for a file that is not dcbrl's (left byte-identical)."""
    path = folder / LOCK_NAME
    for _ in range(100):  # again only when a holder removed the file just as it was opened
        fd = _open(path, folder)
        try:
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                data = _read(fd, path)
                if not is_ours(data):
                    raise _foreign(path, folder) from None
                holder = parse_record(data)
                raise FolderBusy(
                    f"{folder} is being written by {describe(holder)}; wait for it to finish "
                    "or choose another output folder", holder) from None
            except OSError as err:  # ENOLCK: a file system without locks
                raise StoreError(f"{path}: cannot lock the folder for writing "
                                 f"({err.strerror or err})") from None
            if not _names_it(fd, path):
                os.close(fd)
                continue
            if not is_ours(_read(fd, path)):
                raise _foreign(path, folder)
        except BaseException:
            with contextlib.suppress(OSError):
                os.close(fd)  # (closing releases a lock it took)
            raise
        return fd
    raise StoreError(f"{path}: cannot lock the folder for writing (the file keeps being "
                     "removed)")


def _release(fd: int, path: Path) -> None:
    """Remove the lock file (if it is still ours), then unlock and close it."""
    _held.discard(fd)
    try:
        if _names_it(fd, path):
            with contextlib.suppress(OSError):
                path.unlink()
        with contextlib.suppress(OSError):
            fcntl.flock(fd, fcntl.LOCK_UN)
    finally:
        os.close(fd)


@contextlib.contextmanager
def writer_lock(folder: Path, command: str | None = None) -> Iterator[dict[str, Any]]:
    """Hold the lock of `folder` (which must exist) while the block runs; yields the record
    written into the lock file (`command` defaults to this process's command line).

    FolderBusy, naming the holder, if another process holds it; StoreError if the folder's
    `.dcbrl-writer.lock` is not dcbrl's (left as it is) or the lock cannot be taken.
    """
    if sys.platform == "win32":  # no flock; the project targets Linux
        yield {}
        return
    path = folder / LOCK_NAME
    fd = _acquire(folder)
    _held.add(fd)
    try:
        mine = record(command)
        data = json.dumps(mine).encode()
        try:
            os.ftruncate(fd, 0)
            os.pwrite(fd, data, 0)
        except OSError as err:
            raise StoreError(f"{path}: cannot write the folder's writer lock "
                             f"({err.strerror or err})") from None
        yield mine
    finally:
        _release(fd, path)
