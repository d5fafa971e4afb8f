"""Ctrl-C during a command: remembered, so that the command ends as interrupted even when
Python swallowed the KeyboardInterrupt (in a finalizer); `cli.main` runs each command inside
`catch_interrupts`."""

from __future__ import annotations

import contextlib
import signal
import sys
import threading
from collections.abc import Callable, Iterator
from typing import Any


class Interrupts:
    """Ctrl-C (SIGINT) as a KeyboardInterrupt, remembered while installed (`catch_interrupts`).

    Python raises it wherever the main thread is at the time; inside a finalizer (an object's
    ``__del__``, such as a progress bar's as the runs end) it cannot propagate: Python prints
    it as "Exception ignored ... Traceback" and goes on, and the command would then finish as
    if never interrupted (exit status 0). Remembered, it still ends the command as interrupted
    (once what it was doing is done: a second Ctrl-C stops it at once), and the finalizer's
    traceback is not printed."""

    def __init__(self) -> None:
        self.seen = False

    def handler(self, signum: int, frame: Any) -> None:
        self.seen = True
        raise KeyboardInterrupt

    def hook(self, previous: Callable[[Any], object]) -> Callable[[Any], object]:
        """An unraisable hook that takes a swallowed KeyboardInterrupt as seen, and passes
        anything else to `previous`."""
        def unraisable(info: Any) -> object:
            if isinstance(info.exc_value, KeyboardInterrupt):
                self.seen = True
                return None
            return previous(info)
        return unraisable


@contextlib.contextmanager
def catch_interrupts() -> Iterator[Interrupts]:
    """`Interrupts` installed for SIGINT and as `sys.unraisablehook` (the previous ones back on
    exit). Only over Python's default SIGINT handler: a process started with Ctrl-C ignored (a
    background job) keeps ignoring it, one with a handler of its embedder's keeps that, and in
    a thread other than the main one no handler can be set; there the interrupt is only
    remembered if it reaches `cli.main` as a KeyboardInterrupt."""
    interrupts = Interrupts()
    if (threading.current_thread() is not threading.main_thread()
            or signal.getsignal(signal.SIGINT) is not signal.default_int_handler):
        yield interrupts
        return
    previous_hook = sys.unraisablehook
    try:
        sys.unraisablehook = interrupts.hook(previous_hook)
        signal.signal(signal.SIGINT, interrupts.handler)
        yield interrupts
    finally:
        signal.signal(signal.SIGINT, signal.default_int_handler)
        sys.unraisablehook = previous_hook
