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
