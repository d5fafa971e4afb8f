"""The real kernels under numba's runtime allocation statistics: what they allocate they free.

`dcbrl._jit.passes.BorrowingLower` takes no reference count for values that live as long as
the call; a wrong borrow would free memory still in use (or leak it). Here the whole training
loop (`run_world`, with greedy evaluation) runs for the four learners, with safety, a lying
teammate, vector cases and the rover world, and numba's allocation and free counts must
balance around each call (issue 26). The records must also be the same on a second call:
memory freed early and reused would show as different numbers.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from numba.core.runtime import _nrt_python as nrt
from numba.core.runtime import rtsys

from dcbrl.envs.resolve import AnyScenario
from dcbrl.envs.rover.scenario import load_rover_scenario
from dcbrl.envs.scenario import load_scenario, parse_scenario, read_scenario_toml
from dcbrl.experiments.loop import train
from dcbrl.experiments.records import EvalSchedule
from dcbrl.learners import ALGORITHMS, make_params


def _features() -> AnyScenario:
    data = read_scenario_toml("paper")
    data["options"]["observation"] = "features"
    return parse_scenario(data)


CASES: list[tuple[str, str, dict[str, Any], tuple[tuple[tuple[int, ...], str, int], ...]]] = [
    *[("paper", alg, {}, ()) for alg in ALGORITHMS],
    ("paper", "dcbrl", {"safety": "learned"}, (((1,), "inverted", 0),)),
    ("paper", "ma-hql", {"safety": "sensed"}, (((0,), "inflated", 5),)),
    ("features", "dcbrl", {"theta": 1.0}, ()),
    ("rover-crater", "dcbrl", {"safety": "sensed"}, ()),
    ("rover-crater", "ma-ql", {}, ()),
]


def _scenario(name: str) -> AnyScenario:
    if name == "features":
        return _features()
    if name == "rover-crater":
        return load_rover_scenario(name)
    return load_scenario(name)


@pytest.mark.parametrize("case", CASES, ids=lambda c: f"{c[0]}-{c[1]}-{c[2]}-{len(c[3])}faults")
def test_the_training_kernel_frees_what_it_allocates(
        case: tuple[str, str, dict[str, Any], tuple[Any, ...]]) -> None:
    name, algorithm, values, faults = case
    scenario = _scenario(name)

    def run() -> Any:
        return train(scenario, algorithm, make_params(algorithm, values), [3, 4], 30,
                     evaluation=EvalSchedule(10, 2), faults=faults)

    first = run()  # compiles (or loads) the kernel outside the counted call
    was_on = nrt.memsys_stats_enabled()
    nrt.memsys_enable_stats()
    try:
        before = rtsys.get_allocation_stats()
        again = run()
        after = rtsys.get_allocation_stats()
    finally:
        if not was_on:
            nrt.memsys_disable_stats()
    assert after.alloc - before.alloc > 0  # the kernel did allocate (its buffers)
    assert after.alloc - before.alloc == after.free - before.free
    assert after.mi_alloc - before.mi_alloc == after.mi_free - before.mi_free
    for field in ("success", "team_return", "steps", "messages", "hits"):
        np.testing.assert_array_equal(getattr(again.records, field),
                                      getattr(first.records, field), err_msg=field)
