"""`train` runs worlds on parallel threads with the same records and teams as one thread."""

from __future__ import annotations

from dataclasses import fields

import numpy as np
import pytest

from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params


@pytest.mark.parametrize("algorithm", ["ma-ql", "dcbrl"])
def test_threads_do_not_change_results(algorithm: str) -> None:
    sc = load_scenario("paper")
    seeds = [3, 1, 4, 1, 5]
    one = train(sc, algorithm, make_params(algorithm), seeds, episodes=40, threads=1)
    many = train(sc, algorithm, make_params(algorithm), seeds, episodes=40, threads=3)
    for f in fields(one.records):
        np.testing.assert_array_equal(getattr(one.records, f.name), getattr(many.records, f.name))
    for name, array in one.learner.state().items():
        np.testing.assert_array_equal(array, many.learner.state()[name])
    assert one.records.steps.sum() > 0


@pytest.mark.parametrize("threads", [1, 2])
def test_the_worlds_arguments_are_typed_once_per_call(threads: int,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    """numba types a NamedTuple argument in Python (`_jit.compiled_for`): `train` has the
    first world's arguments typed, then calls the compiled code for every world, so a call's
    typing does not grow with its worlds; each world's records are those it has alone."""
    from dcbrl.experiments import loop

    sc, params = load_scenario("paper"), make_params("ma-ql")
    train(sc, "ma-ql", params, [0], episodes=2)  # compiled or loaded before counting
    typed = [0]
    typeof = loop.run_world.typeof_pyval  # type: ignore[attr-defined]

    def counting(value: object) -> object:
        typed[0] += 1
        return typeof(value)

    monkeypatch.setattr(loop.run_world, "typeof_pyval", counting)
    counts, runs = [], []
    for seeds in ([7, 8], [7, 8, 9, 10, 11, 12]):
        typed[0] = 0
        runs.append(train(sc, "ma-ql", params, seeds, episodes=5, threads=threads))
        counts.append(typed[0])
    assert counts[0] > 0
    if threads == 1:  # (on threads the first worlds may start before the first one is typed)
        assert counts[1] == counts[0]
    else:
        assert counts[1] < 3 * counts[0]
    for f in fields(runs[0].records):
        np.testing.assert_array_equal(getattr(runs[0].records, f.name),
                                      getattr(runs[1].records, f.name)[:2])
