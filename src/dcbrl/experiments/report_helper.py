"""The report of `dcbrl run` and `dcbrl reproduce`, built in a helper process forked before the
command imports the kernels (`ReportHelper`, `started`).

This module imports only the standard library: the command imports it first, and the helper
forks from a process that has imported neither NumPy nor the kernels.
"""

from __future__ import annotations

import atexit
import contextlib
import os
import signal
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any


class ReportHelper:
    """`build_report` in a helper process forked before this one imports the kernels.

    The helper imports the report's modules (matplotlib, the figures', the learners' labels;
    no kernel) on the second core while this process imports, loads the kernels (one core) and
    trains; then it reads the store and draws. Only on Linux and only from a process without
    other threads (a fork copies the calling thread alone): `start` returns None otherwise and
    the report is built in this process, as it is whenever the helper fails (so that a bad
    store's error is this process's own, with its traceback)."""

    def __init__(self, process: Any, conn: Any) -> None:
        self.process, self.conn = process, conn

    @classmethod
    def start(cls) -> ReportHelper | None:
        import threading

        if not sys.platform.startswith("linux") or threading.active_count() > 1:
            return None
        import multiprocessing as mp

        try:
            ctx = mp.get_context("fork")
            conn, child_conn = ctx.Pipe()
        except (ValueError, OSError):
            return None
        try:
            # not a daemon: the helper forks a child of its own for the SVG (plots.save_figure)
            process = ctx.Process(target=_report_helper_main,
                                  args=(child_conn, conn, os.getpid()), name="dcbrl-report")
            process.start()
        except (AssertionError, OSError):
            conn.close()
            return None
        finally:
            child_conn.close()
        helper = cls(process, conn)
        # stopped at the latest when this process exits (before multiprocessing's own exit
        # handler, which would otherwise wait for the helper while it waits for a message)
        atexit.register(helper.close)
        return helper

    def prepare(self, groups: int) -> None:
        """Tell the helper the report will have `groups` groups: it makes Figure 2's frame
        (axes, tick objects: `plots.figure2_frame`) while the runs train."""
        with contextlib.suppress(OSError):
            self.conn.send(("prepare", groups))

    def __call__(self, out_dir: Path) -> list[Path]:
        """The report of `out_dir`, built by the helper (here if the helper fails)."""
        status, paths = "failed", []
        try:
            self.conn.send(("build", str(out_dir)))
            while not self.conn.poll(1.0):  # (its SVG child holds the pipe too: no EOF alone)
                if not self.process.is_alive():
                    break
            else:
                status, paths = self.conn.recv()
        except (EOFError, OSError):
            pass
        if status == "done":
            return [Path(p) for p in paths]
        from dcbrl.experiments.runner import build_report

        return build_report(out_dir)

    def close(self) -> None:
        """Stop the helper (it holds nothing open but its end of the pipe)."""
        self.conn.close()
        self.process.kill()
        self.process.join()


def _report_helper_main(conn: Any, parents_end: Any, parent: int) -> None:
    """The helper's work: import the report's modules, then do what `ReportHelper` sends:
    ("prepare", groups) makes Figure 2's frame for the next report; ("build", folder) builds
    its report, replying ("done", paths) or ("failed", []). SIGINT is the parent's; the helper
    ends when the parent does (its end of the pipe closed here, so that the parent's exit is
    an end of file, and `background.die_with_parent`)."""
    import importlib

    from dcbrl.experiments.background import die_with_parent

    parents_end.close()
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent)
    try:
        report: Any = importlib.import_module("dcbrl.experiments.report")
        plots: Any = importlib.import_module("dcbrl.experiments.plots")
    except Exception:
        report = plots = None
    frame = None
    while True:
        try:
            what, arg = conn.recv()
        except EOFError:
            return
        if what == "prepare":
            with contextlib.suppress(Exception):
                if frame is not None:
                    plots.plt.close(frame.fig)
                frame = plots.figure2_frame(arg)
            continue
        reply: tuple[str, list[str]] = ("failed", [])
        with contextlib.suppress(Exception):
            reply = ("done", [str(p) for p in report.build_report(Path(arg), frame=frame)])
        frame = None  # a frame is drawn once
        conn.send(reply)


@contextlib.contextmanager
def started() -> Iterator[ReportHelper | None]:
    """A `ReportHelper` for the command's run (None where none can start), closed after it."""
    helper = ReportHelper.start()
    try:
        yield helper
    finally:
        if helper is not None:
            helper.close()
