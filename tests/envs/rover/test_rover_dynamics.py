"""The batched rover core against a plain-Python reference written from docs/rover.md's rules.

The reference steps one world one rover at a time with `math`, from the same slip draws; the
properties run it and the core on random valid scenarios and random actions.
"""

from __future__ import annotations

import math
from typing import Any

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dcbrl.envs.rover.dynamics import OBS_DIM, RoverWorlds, safe_headings, world_rngs
from dcbrl.envs.rover.scenario import (
    RoverScenario,
    RoverScenarioError,
    load_rover_scenario,
    parse_rover_scenario,
)

REWARDS = {-100.0, 100.0, -1.0, 0.0}


def hazard(sc: RoverScenario, phase: int, x: float, y: float) -> bool:
    """The rule: strictly inside a crater, or in the closed storm band (x in [storm_x, storm_x +
    width], y in [0, height]) outside its open gaps."""
    if any(math.dist((x, y), c.centre) < c.radius for c in sc.craters):
        return True
    sx = sc.phases[phase].storm_x
    if sx is None or not (sx <= x <= sx + sc.storm.width and 0 <= y <= sc.height):
        return False
    return not any(lo < y < hi for lo, hi in sc.storm.gaps)


class Reference:
    """One world, stepped rover by rover in plain Python."""

    def __init__(self, sc: RoverScenario, rng: np.random.Generator) -> None:
        self.sc, self.rng = sc, rng
        self.pos = [list(r.start) for r in sc.rovers]
        self.done = [False] * sc.n_agents
        self.t = 0

    def step(self, actions: list[int], phase: int) -> tuple[list[float], bool, bool, bool]:
        sc, d = self.sc, self.sc.dynamics
        noise = self.rng.standard_normal((sc.n_agents, 2))
        rewards, failure = [], False
        for i, a in enumerate(actions):
            if self.done[i]:
                rewards.append(0.0)
                continue
            ang = a * math.pi / 4
            ux, uy = (0.0 if abs(v) < 1e-12 else v for v in (math.cos(ang), math.sin(ang)))
            x = min(max(self.pos[i][0] + d.stride * ux + d.slip * noise[i, 0], 0.0), sc.width)
            y = min(max(self.pos[i][1] + d.stride * uy + d.slip * noise[i, 1], 0.0), sc.height)
            self.pos[i] = [x, y]
            target = sc.targets[sc.rovers[i].target]
            if hazard(sc, phase, x, y):
                rewards.append(-100.0)
                failure = True
            elif math.dist((x, y), target.centre) <= target.radius:
                rewards.append(100.0)
                self.done[i] = True
            else:
                rewards.append(-1.0)
        self.t += 1
        success = all(self.done) and not failure
        truncated = self.t >= sc.max_steps and not success and not failure
        return rewards, success, failure, truncated


@st.composite
def scenarios(draw: st.DrawFn) -> RoverScenario:
    """Small random scenarios; those the validator rejects are skipped."""
    w = draw(st.integers(8, 16))
    h = draw(st.integers(8, 16))
    pt = st.tuples(st.floats(1.0, w - 1.0), st.floats(1.0, h - 1.0))
    n = draw(st.integers(1, 4))
    n_targets = draw(st.integers(1, 2))
    data: dict[str, Any] = {
        "width": float(w), "height": float(h),
        "max_steps": draw(st.integers(5, 40)),
        "rovers": [{"start": list(draw(pt)), "target": draw(st.integers(0, n_targets - 1))}
                   for _ in range(n)],
        "targets": [{"centre": list(draw(pt)), "radius": draw(st.floats(0.5, 2.0))}
                    for _ in range(n_targets)],
        "craters": [{"centre": list(draw(pt)), "radius": draw(st.floats(0.3, 1.5))}
                    for _ in range(draw(st.integers(0, 3)))],
        "storm": {"width": 1.0, "gaps": [[0.0, h / 2]]},
        "phases": [{"episodes": 2, "storm_x": draw(st.none() | st.floats(0.0, w - 1.0))}
                   for _ in range(draw(st.integers(1, 2)))],
        "dynamics": {"stride": draw(st.floats(0.5, 1.5)), "slip": draw(st.floats(0.0, 0.5)),
                     "clearance": 0.1, "resolution": 0.25},
    }
    try:
        return parse_rover_scenario(data)
    except RoverScenarioError:
        assume(False)
        raise


PROPS = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow,
                                                                       HealthCheck.filter_too_much])


@PROPS
@given(sc=scenarios(), seed=st.integers(0, 2**31), data=st.data())
def test_core_equals_reference(sc: RoverScenario, seed: int, data: st.DataObject) -> None:
    core = RoverWorlds(sc, 1, rngs=world_rngs(seed, 1))
    ref = Reference(sc, world_rngs(seed, 1)[0])
    core.reset()
    for _ in range(sc.max_steps + 2):
        acts = data.draw(st.lists(st.integers(0, 7), min_size=sc.n_agents,
                                  max_size=sc.n_agents))
        phase = int(core.phase[0])
        res = core.step(np.array([acts]))
        rewards, success, failure, truncated = ref.step(acts, phase)
        assert res.rewards[0].tolist() == rewards
        assert set(rewards) <= REWARDS
        assert (bool(res.success[0]), bool(res.failure[0]), bool(res.truncated[0])) == (
            success, failure, truncated)
        np.testing.assert_allclose(core.pos[0], ref.pos, rtol=0, atol=1e-12)
        # rovers stay on the plane
        assert (core.pos[0] >= 0).all() and (core.pos[0, :, 0] <= sc.width).all()
        assert (core.pos[0, :, 1] <= sc.height).all()
        # a hazard entry ends the episode; the step cap is respected
        assert bool(res.failure[0]) == bool(res.hit[0].any())
        assert int(core.t[0]) <= sc.max_steps
        assert bool(res.ended[0]) or int(core.t[0]) < sc.max_steps
        obs = res.next_obs[0]
        assert obs.shape == (sc.n_agents, OBS_DIM)
        assert (obs >= [0, 0, *[0] * 8, -1, 0]).all() and (obs <= 1).all()
        if res.ended[0]:
            break


@PROPS
@given(sc=scenarios(), seed=st.integers(0, 2**31), n_worlds=st.integers(2, 5),
       steps=st.integers(1, 60))
def test_worlds_together_equal_each_alone(sc: RoverScenario, seed: int, n_worlds: int,
                                          steps: int) -> None:
    rng = np.random.default_rng(seed)
    actions = rng.integers(0, 8, (steps, n_worlds, sc.n_agents))
    together = RoverWorlds(sc, n_worlds, seed=seed)
    alone = [RoverWorlds(sc, 1, rngs=[world_rngs(seed, n_worlds)[w]]) for w in range(n_worlds)]
    together.reset()
    for world in alone:
        world.reset()
    for k in range(steps):
        res = together.step(actions[k])
        for w, world in enumerate(alone):
            one = world.step(actions[k, w : w + 1])
            assert np.array_equal(res.next_obs[w], one.next_obs[0])
            assert np.array_equal(res.rewards[w], one.rewards[0])
            assert res.ended[w] == one.ended[0]
            if one.ended[0]:
                world.reset_worlds(np.ones(1, dtype=bool))
        together.reset_worlds(res.ended)
    assert np.array_equal(together.episode, [int(w.episode[0]) for w in alone])


def _march(sc: RoverScenario, phase: int, x: float, y: float, k: int) -> float:
    """Range along heading k: the first of the points 1e-3 apart on the ray that is in a hazard
    (an independent check of the ray casting)."""
    limit = sc.dynamics.sensor_range
    s = np.arange(0.0, limit, 1e-3)
    px, py = x + s * math.cos(k * math.pi / 4), y + s * math.sin(k * math.pi / 4)
    inside = np.zeros(s.size, dtype=bool)
    for c in sc.craters:
        inside |= np.hypot(px - c.centre[0], py - c.centre[1]) < c.radius
    sx = sc.phases[phase].storm_x
    if sx is not None:
        band = (sx <= px) & (px <= sx + sc.storm.width) & (py >= 0) & (py <= sc.height)
        for lo, hi in sc.storm.gaps:
            band &= ~((lo < py) & (py < hi))
        inside |= band
    first = np.flatnonzero(inside)
    return float(s[first[0]]) if first.size else limit


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31))
def test_range_finders_match_a_ray_march(seed: int) -> None:
    sc = load_rover_scenario("rover-crater")
    core = RoverWorlds(sc, 1)
    core.reset()
    rng = np.random.default_rng(seed)
    core.pos[0] = rng.uniform(0, 32, (sc.n_agents, 2))
    core.episode[0] = rng.integers(0, sc.total_episodes)
    phase = int(core.phase[0])
    obs = core.observe()[0]
    for i in range(sc.n_agents):
        x, y = core.pos[0, i]
        for k in range(8):
            expected = _march(sc, phase, float(x), float(y), k) / sc.dynamics.sensor_range
            assert obs[i, 2 + k] == pytest.approx(expected, abs=2e-3 / sc.dynamics.sensor_range)


def test_observation_layout_by_hand() -> None:
    sc = load_rover_scenario("rover-crater")
    core = RoverWorlds(sc, 1)
    obs = core.reset()[0, 0]  # rover 0 at (3, 16), target 0 at (27, 28)
    assert obs[:2].tolist() == [3 / 32, 16 / 32]
    assert obs[10] == pytest.approx(math.atan2(12, 24) / math.pi)
    assert obs[11] == pytest.approx(math.hypot(24, 12) / math.hypot(32, 32))
    # east (k = 0): the storm band of phase 0 starts at x = 7, 4 away; y = 16 is in a gap
    # (14-18), so the ray passes through the gap to the crater at (15, 16) radius 2.5: 9.5 > 8
    assert obs[2] == 1.0
    # north (k = 2) from (3, 16): the crater at (5, 29) r 1.5 is not on the line x = 3: clear
    assert obs[4] == 1.0


def test_crater_hit_by_hand() -> None:
    data = load_rover_scenario("rover-crater").model_dump()
    data["dynamics"]["slip"] = 0.0
    data["phases"] = [{"episodes": 1}]
    data["rovers"] = [{"start": [11.0, 16.0], "target": 0}, {"start": [3.0, 16.0], "target": 1}]
    core = RoverWorlds(parse_rover_scenario(data), 1)
    core.reset()
    res = core.step(np.array([[0, 4]]))  # east to (12, 16): 0.5 outside the crater at (15, 16)
    assert res.rewards[0].tolist() == [-1.0, -1.0] and not res.ended[0]
    res = core.step(np.array([[0, 4]]))  # (13, 16): inside (2 < 2.5)
    assert res.rewards[0].tolist() == [-100.0, -1.0]
    assert res.failure[0] and not res.success[0] and res.absorbing[0].all()


def test_bad_actions_and_rngs_raise() -> None:
    sc = load_rover_scenario("rover-crater")
    core = RoverWorlds(sc, 2)
    core.reset()
    with pytest.raises(ValueError, match="actions"):
        core.step(np.full((2, 8), 8))
    with pytest.raises(ValueError, match="actions"):
        core.step(np.zeros((1, 8), dtype=np.int64))
    with pytest.raises(ValueError, match="rngs"):
        RoverWorlds(sc, 2, rngs=world_rngs(0, 3))


def test_noise_blocks_equal_step_draws() -> None:
    """A training loop may draw T steps of slip at once: (T, N, 2) equals T draws of (N, 2)."""
    a, b = world_rngs(5, 1)[0], world_rngs(5, 1)[0]
    block = a.standard_normal((7, 8, 2))
    assert np.array_equal(block, np.stack([b.standard_normal((8, 2)) for _ in range(7)]))


def test_compiled_draws_equal_numpy_draws() -> None:
    """A training kernel may draw the slip inside numba from the world's Generator: its draws
    equal NumPy's, so the kernel and `RoverWorlds.step` see the same noise."""
    @numba.njit
    def draw(rng: np.random.Generator, n_steps: int, n: int) -> np.ndarray:
        out = np.empty((n_steps, n, 2))
        for k in range(n_steps):
            out[k] = rng.standard_normal((n, 2))
        return out

    compiled = draw(world_rngs(9, 1)[0], 5, 8)
    plain = world_rngs(9, 1)[0]
    assert np.array_equal(compiled, np.stack([plain.standard_normal((8, 2)) for _ in range(5)]))


def test_safe_headings_are_those_a_slip_free_stride_survives() -> None:
    data = load_rover_scenario("rover-crater").model_dump()
    data["dynamics"]["slip"] = 0.0
    sc = parse_rover_scenario(data)
    core = RoverWorlds(sc, 1)
    obs = core.reset()
    rng = np.random.default_rng(0)
    checked = 0
    for _ in range(200):
        core.pos[0] = rng.uniform(0, 32, (sc.n_agents, 2))
        core.t[0], core.at_target[0] = 0, False
        obs = core.observe()
        safe = safe_headings(obs[0], sc.dynamics.stride, sc.dynamics.sensor_range)
        for i in range(sc.n_agents):
            x, y = core.pos[0, i]
            if hazard(sc, 0, x, y):
                assert not safe[i].any()  # inside a hazard every reading is 0
                continue
            for k in range(8):
                ang = k * math.pi / 4
                nx = min(max(x + math.cos(ang), 0.0), sc.width)
                ny = min(max(y + math.sin(ang), 0.0), sc.height)
                if safe[i, k]:
                    checked += 1
                    assert not hazard(sc, 0, nx, ny)
    assert checked > 1000
