"""`dcbrl.experiments.background`: a forked child only where one can be started and only from a
process without other threads; a thread's error raised where it is waited for. (The figures'
use of them: tests/experiments/test_plots.py; a child ends with its parent:
tests/experiments/test_report_helper.py.)"""

from __future__ import annotations

import multiprocessing
import threading
from typing import Any

import pytest

from dcbrl.experiments import background


def test_no_child_where_one_cannot_be_started(monkeypatch: pytest.MonkeyPatch) -> None:
    def refuse(*_: Any, **__: Any) -> Any:
        raise ValueError("cannot find context for 'fork'")

    monkeypatch.setattr(multiprocessing, "get_context", refuse)
    assert background.start_child(print) is None
    assert background.joined(None) is False


def test_no_fork_beside_another_thread(monkeypatch: pytest.MonkeyPatch) -> None:
    """A fork copies only the calling thread: with another one running, no child is made."""
    monkeypatch.setattr(threading, "active_count", lambda: 1)
    assert background.may_fork()
    monkeypatch.undo()
    stop = threading.Event()
    other = threading.Thread(target=stop.wait)
    other.start()
    try:
        assert not background.may_fork()
    finally:
        stop.set()
        other.join()


def test_a_background_threads_error_is_raised_where_it_is_waited_for() -> None:
    def failing() -> None:
        raise ValueError("in the thread")

    task = background.Background(failing)
    task.join()  # waits without raising
    with pytest.raises(ValueError, match="in the thread"):
        task.result()
    done: list[int] = []
    background.Background(done.append, 1).result()
    assert done == [1]


def test_a_child_that_fails_or_runs_too_long_is_not_joined() -> None:
    if not background.FORK:
        pytest.skip("no fork on this platform")
    import time

    ok = background.start_child(time.sleep, 0)
    assert ok is not None and background.joined(ok)
    failed = background.start_child(time.sleep, "not a number")
    assert failed is not None and not background.joined(failed) and failed.exitcode == 1
    slow = background.start_child(time.sleep, 60)
    assert slow is not None and not background.joined(slow, timeout=0.2)
    assert not slow.is_alive()  # killed
