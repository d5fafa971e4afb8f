"""`dcbrl.experiments.interrupts.catch_interrupts`: Ctrl-C remembered, other errors passed on,
an ignored Ctrl-C left ignored (the command line's use of it: tests/test_cli.py)."""

from __future__ import annotations

import signal
import sys

import pytest

from dcbrl.experiments.interrupts import catch_interrupts


def test_other_unraisable_errors_are_still_passed_on(monkeypatch: pytest.MonkeyPatch) -> None:
    """Only a swallowed KeyboardInterrupt is taken: another finalizer's error still reaches
    the previous unraisable hook."""
    seen: list[type[BaseException]] = []
    monkeypatch.setattr(sys, "unraisablehook", lambda info: seen.append(type(info.exc_value)))

    class Failing:
        def __del__(self) -> None:
            raise ValueError("a finalizer's own error")

    with catch_interrupts() as interrupts:
        Failing()
    assert seen == [ValueError] and not interrupts.seen


def test_an_ignored_ctrl_c_stays_ignored() -> None:
    """A process started with SIGINT ignored (a background job) keeps ignoring it."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        with catch_interrupts():
            assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, previous)
