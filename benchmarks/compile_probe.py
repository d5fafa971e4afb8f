"""Seconds to compile the grid training kernels of DCBRL and MA-QL into an empty cache: the
paper preset, two episodes each, from a fresh process (set DCBRL_CACHE_DIR to an empty folder;
run two checkouts side by side to compare a change, each on its own core).

    DCBRL_CACHE_DIR=$(mktemp -d) python benchmarks/compile_probe.py LABEL
"""

from __future__ import annotations

import sys
import time

t = time.perf_counter()
from dcbrl.envs.scenario import load_scenario  # noqa: E402
from dcbrl.experiments.loop import train  # noqa: E402
from dcbrl.learners import make_params  # noqa: E402

for alg in ("dcbrl", "ma-ql"):
    train(load_scenario("paper"), alg, make_params(alg), [0], 2)
print(sys.argv[1] if len(sys.argv) > 1 else "compile", f"{time.perf_counter() - t:.1f} s")
