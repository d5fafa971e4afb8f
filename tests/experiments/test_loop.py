"""The compiled loop's own structures (its behaviour: test_golden, test_train_threads)."""

from __future__ import annotations

from dataclasses import fields
from typing import Any

import pytest

from dcbrl._jit.cache import release
from dcbrl.envs.resolve import load_any_scenario
from dcbrl.experiments import loop
from dcbrl.experiments.loop import EvalRecs, Records
from dcbrl.experiments.records import EpisodeRecords, EvalRecords
from dcbrl.learners import make_params


def test_the_kernels_records_name_every_stored_column() -> None:
    """`train` fills a world's `Records` / `EvalRecs` from the columns of the same names:
    a column added to `EpisodeRecords` or `EvalRecords` alone would never be written."""
    assert set(Records._fields) == {f.name for f in fields(EpisodeRecords)}
    assert set(EvalRecs._fields) == {f.name for f in fields(EvalRecords)}


@pytest.mark.parametrize("scenario", ["paper", "rover-crater"])
def test_the_callees_compiled_aside_are_the_ones_run_world_compiles(
        monkeypatch: pytest.MonkeyPatch, scenario: str) -> None:
    """Each kernel `loop.callees` lists for a second process to compile while run_world
    compiles (`dcbrl._jit.aside`), with the argument types it lists, is in the cache that
    compiling run_world filled (the suite's precompile of the grid's and the rover's DCBRL
    kernels, with no helper process): a listed call whose types or arguments drifted from
    run_world's would have the helper compile code nobody loads."""
    runs: list[tuple[Any, ...]] = []
    real = loop.ensure_compiled

    def capture(kernel: Any, args: tuple[Any, ...], *rest: Any) -> float:
        runs.append(args)
        return real(kernel, args, *rest)

    monkeypatch.setattr(loop, "ensure_compiled", capture)
    loop.train(load_any_scenario(scenario), "dcbrl", make_params("dcbrl"), [0], 1)
    listed = loop.callees(runs[0])
    assert len(listed) >= 5
    for kernel, args in listed:
        sig = tuple(kernel.typeof_pyval(a) for a in args)
        found = kernel._cache.load_overload(sig, kernel.targetctx)
        release(kernel._cache.claim_path(sig))  # (a miss claims the compile: given back)
        assert found is not None, kernel.py_func.__qualname__
