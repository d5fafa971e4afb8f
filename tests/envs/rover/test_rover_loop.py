"""The rover world in the compiled training loop (`dcbrl.envs.world`, `experiments.loop.train`):
o^p as a tile row and as a vector (keys), the sensed mask, determinism, batch independence."""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from dcbrl.envs.grid import StepOut
from dcbrl.envs.resolve import load_any_scenario
from dcbrl.envs.rover import RoverWorlds, position_coder, safe_headings
from dcbrl.envs.rover.dynamics import HEADINGS, OBS_DIM, OBS_HIGH, OBS_LOW, in_hazard
from dcbrl.envs.rover.scenario import RoverScenario, load_rover_scenario, parse_rover_scenario
from dcbrl.envs.scenario import read_scenario_toml
from dcbrl.envs.world import (
    draws,
    key_bounds,
    key_dim,
    n_observations,
    new_state,
    observe,
    positions,
    sensed_mask,
    step,
    world_spec,
)
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params


@pytest.fixture(scope="module")
def crater() -> RoverScenario:
    return load_rover_scenario("rover-crater")


def no_slip() -> RoverScenario:
    data = read_scenario_toml("rover-crater", "dcbrl.envs.rover")
    data["dynamics"]["slip"] = 0.0
    return parse_rover_scenario(data)


def test_rows_and_keys_are_the_tile_index_and_the_observation(crater: RoverScenario) -> None:
    """obs is position_coder's row of o^p, keys the float32 o^p itself, within the Box bounds,
    at the starts and after random steps."""
    spec = world_spec(crater)
    n = crater.n_agents
    s = new_state(spec)
    assert key_dim(spec) == OBS_DIM
    low, high = key_bounds(crater)
    assert np.array_equal(low, OBS_LOW) and np.array_equal(high, OBS_HIGH)
    ref = RoverWorlds(crater, 1)
    ref.reset()
    obs, keys = np.empty(n, np.int64), np.zeros((n, OBS_DIM), np.float32)
    rng = np.random.default_rng(3)
    coder = position_coder(crater)
    assert n_observations(crater) == coder.n_rows == 1024
    moved = StepOut(np.zeros(n), np.zeros(n, bool), np.zeros(n, bool), np.zeros(n, bool),
                    np.zeros(n, bool), np.zeros(n, np.int64))
    for _ in range(5):
        observe(spec, s, 0, obs, keys)
        vec = ref.observe()[0]
        assert np.array_equal(keys, vec.astype(np.float32))
        assert np.array_equal(obs, coder.row(vec))
        assert (keys >= OBS_LOW).all() and (keys <= OBS_HIGH).all()
        cells = positions(spec, s)
        assert np.array_equal(cells, np.floor(s.pos[:, 1]).astype(int) * 32
                              + np.floor(s.pos[:, 0]).astype(int))
        actions = rng.integers(0, 8, n)
        noise = rng.standard_normal((n, 2))
        step(spec, s, actions, 0, moved, noise)
        ref.rngs[0] = _Fixed(noise)
        ref.step(actions[None])
        assert np.array_equal(s.pos, ref.pos[0])


class _Fixed:
    """A stand-in generator that returns given normal draws (for the reference step)."""

    def __init__(self, noise: np.ndarray) -> None:
        self.noise = noise

    def standard_normal(self, shape: tuple[int, int]) -> np.ndarray:
        assert shape == self.noise.shape
        return self.noise


def _near(end: np.ndarray, margin: float, spec: Any) -> bool:
    """A plain reference: is `end` within margin of a crater's disc or a phase-0 storm box?"""
    for cx, cy, r in spec.craters:
        if np.hypot(end[0] - cx, end[1] - cy) < r + margin:
            return True
    for x0, y0, x1, y1 in spec.storm[0, :spec.storm_count[0]]:
        gap = np.hypot(max(x0 - end[0], 0.0, end[0] - x1), max(y0 - end[1], 0.0, end[1] - y1))
        if gap < margin:
            return True
    return False


@pytest.mark.parametrize("margin", [0.0, 0.3])
def test_sensed_mask_is_safe_headings_of_the_observation(crater: RoverScenario,
                                                         margin: float) -> None:
    """Heading k allowed iff its range reading exceeds one stride (safe_headings) and its
    slip-free stride, clipped to the plane, ends clear (the edge slides some strides off their
    ray), by `sense_margin` if one is set; when none is, the longest readings stay allowed.
    Positions uniform on the plane."""
    if margin > 0:
        dyn = crater.dynamics.model_copy(update={"sense_margin": margin})
        crater = crater.model_copy(update={"dynamics": dyn})
    spec = world_spec(crater)
    n = crater.n_agents
    s = new_state(spec)
    rng = np.random.default_rng(0)
    obs, keys = np.empty(n, np.int64), np.zeros((n, OBS_DIM), np.float32)
    allowed = np.ones((n, 8), bool)
    masked = edges = 0
    for _ in range(400):
        s.pos[:] = rng.uniform(0, 32, (n, 2))
        observe(spec, s, 0, obs, keys)
        sensed_mask(spec, s, 0, allowed)
        safe = safe_headings(s.vec, crater.dynamics.stride, crater.dynamics.sensor_range)
        ranges = s.vec[:, 2:10]
        for i in range(n):
            expected = safe[i].copy()
            for k in np.flatnonzero(safe[i]):
                end = np.clip(s.pos[i] + HEADINGS[k], 0.0, 32.0)
                if (in_hazard(end[0], end[1], 0, spec.craters, spec.storm, spec.storm_count)
                        or (margin > 0 and _near(end, margin, spec))):
                    expected[k] = False
                    edges += 1
            if not expected.any():
                expected = ranges[i] == ranges[i].max()
            assert np.array_equal(allowed[i], expected)
        masked += int((~allowed).sum())
    assert masked > 0 and edges > 0


def test_training_is_deterministic_and_independent_of_the_batch(crater: RoverScenario) -> None:
    """Same seeds => same records; world b's records do not depend on the other worlds nor on
    threads; the slip stream is the seed's own ("env")."""
    p = make_params("ma-ql")
    a = train(crater, "ma-ql", p, [4, 9], 12)
    b = train(crater, "ma-ql", p, [9], 12)
    c = train(crater, "ma-ql", p, [4, 9], 12, threads=2)
    for f in ("success", "team_return", "steps", "hits"):
        assert np.array_equal(getattr(a.records, f)[1], getattr(b.records, f)[0])
        assert np.array_equal(getattr(a.records, f), getattr(c.records, f))
    assert not np.array_equal(a.records.team_return[0], a.records.team_return[1])
    assert a.records.steps.max() <= crater.max_steps * crater.n_agents


def test_sensed_safety_never_enters_a_hazard_without_slip() -> None:
    """Without slip a stride along a heading whose reading exceeds it ends outside every hazard
    (rover-crater has none at the plane's edge): sensed safety has no hits, while random moves
    without it do hit."""
    sc = no_slip()
    sensed = train(sc, "ma-ql", make_params("ma-ql", {"safety": "sensed", "epsilon": 1.0}),
                   [0, 1], 15)
    free = train(sc, "ma-ql", make_params("ma-ql", {"epsilon": 1.0}), [0, 1], 15)
    assert sensed.records.hits.sum() == 0
    assert sensed.records.interventions.sum() > 0
    assert free.records.hits.sum() > 0


def test_every_learner_runs_on_the_rover(crater: RoverScenario) -> None:
    """The four learners train on rover-crater with greedy evaluation; DCBRL's case base is
    keyed by the tile rows."""
    from dcbrl.experiments.records import EvalSchedule

    for alg in ("dcbrl", "ma-ql", "ma-lql", "ma-hql"):
        res = train(crater, alg, make_params(alg), [0], 6, evaluation=EvalSchedule(3, 2))
        assert res.evaluations is not None
        assert res.evaluations.success.shape == (1, 4)
        assert res.records.steps[0].min() > 0
    assert math.isfinite(float(res.records.team_return.sum()))


def test_draws_are_one_normal_pair_per_rover_and_step(crater: RoverScenario) -> None:
    spec = world_spec(crater)
    rng = np.random.default_rng(5)
    d = draws(spec, rng, 3, crater.n_agents)
    assert np.array_equal(d, np.random.default_rng(5).standard_normal((3, crater.n_agents, 2)))
    grid = world_spec(load_any_scenario("paper"))
    assert draws(grid, rng, 3, 2).shape == (3, 2, 0)
