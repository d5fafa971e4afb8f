"""Work beside the calling thread: a forked child process that dies with its parent, and a
thread whose error is raised in the thread that waits for it.

The figures use both (`plots.start_saving`: the SVG drawn in a child while this process draws
the PNG, whose encoding runs on a thread), and the report helper of `run` and `reproduce` dies
with its parent as the figures' children do (`report_helper.ReportHelper`). Only the standard
library: nothing here draws or imports the kernels.
"""

from __future__ import annotations

import contextlib
import ctypes
import multiprocessing as mp
import os
import signal
import sys
import threading
from collections.abc import Callable
from typing import Any

#: Whether a child is forked here: Linux, where a fork is cheap and copies what this process
#: has made (a finished figure); elsewhere the work is done in this process.
FORK = sys.platform.startswith("linux")
#: How long `joined` waits for a child before giving up on it (and killing it).
CHILD_TIMEOUT_S = 60.0


def may_fork() -> bool:
    """Whether this process may fork a child to draw: only while it runs no other thread (a
    fork copies the calling thread alone, so a lock another thread held stays held in the
    child: a progress bar's monitor, a Ray driver's gRPC threads), as in `dcbrl report` and
    the report helper of `run` and `reproduce` (`report_helper.ReportHelper`)."""
    return threading.active_count() == 1


def start_child(target: Callable[..., None], *args: Any) -> Any:
    """`target(*args)` in a forked child process, or None if one cannot be started here (no
    fork, or this process may not have children, as in a daemonic pool worker)."""
    try:
        ctx = mp.get_context("fork")
        child = ctx.Process(target=_child_main, args=(os.getpid(), target, *args), daemon=True)
        child.start()
    except (ValueError, AssertionError, OSError):
        return None
    return child


def _child_main(parent: int, target: Callable[..., None], *args: Any) -> None:
    """A forked child's work: `target(*args)`; a failure is its exit status 1 (no traceback:
    the parent then does the work itself). It dies with its parent (`die_with_parent`) and
    leaves SIGINT to it, so an interrupted report leaves no process drawing behind it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)
    try:
        target(*args)
    except Exception:
        raise SystemExit(1) from None


def die_with_parent(parent: int) -> None:
    """Have Linux kill this forked process when its parent (pid `parent`) ends
    (``prctl(PR_SET_PDEATHSIG, SIGKILL)``), and end now if it already has."""
    with contextlib.suppress(Exception):
        ctypes.CDLL(None).prctl(1, signal.SIGKILL)  # 1: PR_SET_PDEATHSIG
    if os.getppid() != parent:
        os._exit(1)


def stop(child: Any) -> None:
    """Kill `child` (from `start_child`, or None) and wait for it."""
    if child is not None:
        child.kill()
        child.join()


def joined(child: Any, timeout: float = CHILD_TIMEOUT_S) -> bool:
    """Whether `child` (from `start_child`, or None) finished its work within `timeout`
    seconds (killed if it did not)."""
    if child is None:
        return False
    child.join(timeout)
    if child.is_alive():
        stop(child)
    return bool(child.exitcode == 0)


class Background:
    """`target(*args)` on a thread of its own; `result` waits and raises what it raised."""

    def __init__(self, target: Callable[..., None], *args: Any) -> None:
        self._error: BaseException | None = None

        def run() -> None:
            try:
                target(*args)
            except BaseException as err:  # re-raised by result(), in the waiting thread
                self._error = err

        self._thread = threading.Thread(target=run, name="dcbrl-save", daemon=True)
        self._thread.start()

    def join(self) -> None:
        self._thread.join()

    def result(self) -> None:
        self._thread.join()
        if self._error is not None:
            raise self._error
