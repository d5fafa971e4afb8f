"""Seconds to compile the grid training kernels of DCBRL and MA-QL into an empty cache: the
paper preset, two episodes each, from a fresh process (set DCBRL_CACHE_DIR to an empty folder;
run two checkouts side by side to compare a change, each on its own core). With ``--events``
also each compiled function's own seconds (numba's compile events, callees' time taken out)
and the time LLVM held its lock: where the compile goes.

    DCBRL_CACHE_DIR=$(mktemp -d) python benchmarks/compile_probe.py [LABEL] [--events]
"""

from __future__ import annotations

import collections
import sys
import time
from typing import Any

from numba.core import event

#: Per compiled function: [own seconds, compiles]; and the open compiles' [name, start, callees].
OWN: dict[str, list[float]] = collections.defaultdict(lambda: [0.0, 0])
OPEN: list[list[Any]] = []
LLVM = [0.0, 0.0]  # seconds held, start of the current hold


class CompileEvents(event.Listener):  # type: ignore[misc]
    """Own time of every numba compile (a callee's compile is taken out of its caller's)."""

    def on_start(self, ev: Any) -> None:
        if ev.kind == "numba:llvm_lock":
            LLVM[1] = time.perf_counter()
            return
        fn = getattr(ev.data.get("dispatcher"), "py_func", None)
        name = getattr(fn, "__qualname__", "?")
        OPEN.append([f"{getattr(fn, '__module__', '?')}.{name}", time.perf_counter(), 0.0])

    def on_end(self, ev: Any) -> None:
        if ev.kind == "numba:llvm_lock":
            LLVM[0] += time.perf_counter() - LLVM[1]
            return
        if not OPEN:
            return
        name, start, callees = OPEN.pop()
        took = time.perf_counter() - start
        OWN[name][0] += took - callees
        OWN[name][1] += 1
        if OPEN:
            OPEN[-1][2] += took


events = "--events" in sys.argv
if events:
    listener = CompileEvents()
    event.register("numba:compile", listener)
    event.register("numba:llvm_lock", listener)

t = time.perf_counter()
from dcbrl.envs.scenario import load_scenario  # noqa: E402
from dcbrl.experiments.loop import train  # noqa: E402
from dcbrl.learners import make_params  # noqa: E402

for alg in ("dcbrl", "ma-ql"):
    train(load_scenario("paper"), alg, make_params(alg), [0], 2)
labels = [a for a in sys.argv[1:] if a != "--events"]
print(labels[0] if labels else "compile", f"{time.perf_counter() - t:.1f} s")
if events:
    print(f"LLVM held its lock {LLVM[0]:.1f} s; own seconds per compiled function:")
    for name, (own, count) in sorted(OWN.items(), key=lambda kv: -kv[1][0])[:15]:
        print(f"  {own:7.1f} s  x{count:.0f}  {name}")
