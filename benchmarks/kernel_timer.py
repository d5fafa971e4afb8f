"""`run_world`'s own time inside `train`, for the benchmarks that time the kernel alone.

`KernelTimer()` puts itself in place of `dcbrl.experiments.loop.run_world`, so `train` calls it
for every world (`_jit.compiled_for` passes a non-dispatcher through); it looks up the compiled
code for the world's arguments before its clock starts (numba's typing of them, about 1 ms a
world, is `train`'s fixed cost, which it pays once per call) and adds up the time of the
compiled calls alone in `seconds`.
"""

from __future__ import annotations

import time
from typing import Any

from dcbrl._jit import compiled_for
from dcbrl.experiments import loop


class KernelTimer:
    """Seconds spent in `run_world`'s compiled code since it was made (or `seconds` reset)."""

    def __init__(self) -> None:
        self.seconds = 0.0
        self._run_world = loop.run_world
        loop.run_world = self  # type: ignore[assignment]

    def __call__(self, *args: Any) -> None:
        entry = compiled_for(self._run_world, *args)  # the dispatcher until compiled
        t = time.perf_counter()
        entry(*args)
        self.seconds += time.perf_counter() - t
