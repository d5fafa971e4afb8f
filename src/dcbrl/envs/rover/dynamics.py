"""The rover world's dynamics: B independent worlds of N rovers; `step_world` is one world's step.

State is held in arrays over worlds and rovers, as in the grid world (`dcbrl.envs.grid`):
positions [B, N, 2], which rovers reached their target [B, N], the step within the episode [B],
the episode index [B] (from which each world's storm phase follows), and the running returns and
step counts [B, N]. The rules (docs/rover.md):

- Action a in 0..7 is a heading, angle a * 45 degrees counter-clockwise from east. The
  displacement is ``stride * (cos, sin)`` plus Gaussian slip ``slip * (z_x, z_y)``, z standard
  normal [ours]; the new position is clipped to the plane.
- A rover whose new position is strictly inside a crater, or in the closed storm band of the
  world's phase outside its gaps, hits it: -100, and the team's episode ends (a failure).
- A rover whose new position (not a hit) is within its target's radius of the target centre
  reaches it: +100, it stays there and stops acting. Any other move costs -1.
- Success when every rover is at its target; truncation (a failure) at the step cap.

Slip noise comes from one NumPy Generator per world: every step draws ``standard_normal((N, 2))``
from each live world's generator, whatever the rovers do, so B worlds stepped together equal each
stepped alone. The observation o^p of a rover (`OBS_DIM` = 12 floats, `observe_world`): its
position over (width, height); 8 range-finder readings along the 8 headings to the nearest hazard
edge (crater or storm band), clipped at ``sensor_range`` and divided by it; the bearing to its
target over pi (in [-1, 1]) and the distance over the plane's diagonal.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline
from dcbrl.envs.rover.scenario import RoverScenario

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]

N_HEADINGS = 8
N_RAYS = 8
#: Observation layout: [x, y, 8 ranges, bearing, distance].
OBS_DIM = 2 + N_RAYS + 2
#: [8, 2] unit vectors of the headings (and of the range-finder rays): k * 45 degrees from east.
HEADINGS = np.array(
    [[math.cos(k * math.pi / 4), math.sin(k * math.pi / 4)] for k in range(N_HEADINGS)]
)
HEADINGS[np.abs(HEADINGS) < 1e-12] = 0.0
#: Lower and upper bounds of the observation (the Box space).
OBS_LOW = np.array([0.0, 0.0] + [0.0] * N_RAYS + [-1.0, 0.0])
OBS_HIGH = np.ones(OBS_DIM)


def world_rngs(seed: int, n_worlds: int) -> list[np.random.Generator]:
    """One Generator per world: world w's from ``SeedSequence(seed, spawn_key=(w,))``, so that a
    world's stream depends on the seed and its index only, not on the number of worlds."""
    return [
        np.random.Generator(np.random.PCG64(np.random.SeedSequence(seed, spawn_key=(w,))))
        for w in range(n_worlds)
    ]


@dataclass(frozen=True)
class RoverStepResult:
    """What one step of B worlds returns; the fields of the grid's `StepResult`, with the
    observation a float vector. Arrays are [B, N] unless marked.

    ``next_obs`` [B, N, OBS_DIM] is the observation after the move (the s' of the transition).
    ``absorbing`` marks transitions after which the rover takes no further action this episode.
    """

    next_obs: FloatArray
    rewards: FloatArray
    acting: BoolArray
    absorbing: BoolArray
    hit: BoolArray
    success: BoolArray  # [B]
    failure: BoolArray  # [B] a rover entered a hazard
    truncated: BoolArray  # [B] step cap reached without success or failure

    @property
    def ended(self) -> BoolArray:
        """[B] worlds whose episode is over after this step."""
        return self.success | self.failure | self.truncated


class RoverWorlds:
    """B worlds of one rover scenario; `step` moves every acting rover of every world at once."""

    def __init__(
        self,
        scenario: RoverScenario,
        n_worlds: int,
        rngs: Sequence[np.random.Generator] | None = None,
        seed: int = 0,
    ) -> None:
        """`rngs`: one Generator per world for the slip noise (default `world_rngs(seed, B)`)."""
        if rngs is not None and len(rngs) != n_worlds:
            raise ValueError(f"rngs: {len(rngs)} generators for {n_worlds} worlds")
        self.scenario = sc = scenario
        self.n_worlds = n_worlds
        self.n_agents = sc.n_agents
        self.rngs = list(rngs) if rngs is not None else world_rngs(seed, n_worlds)
        self.starts = np.array([r.start for r in sc.rovers], dtype=np.float64)
        #: [N, 3] each rover's target (x, y, radius).
        self.targets = np.array(
            [(*sc.targets[r.target].centre, sc.targets[r.target].radius) for r in sc.rovers]
        )
        self.craters = sc.crater_array
        self.storm, self.storm_count = sc.storm_rects
        self.phase_starts = np.array(sc.phase_starts, dtype=np.int64)
        d = sc.dynamics
        self.stride, self.slip, self.sensor_range = d.stride, d.slip, d.sensor_range
        self.size = np.array([sc.width, sc.height])
        self.pos = np.zeros((n_worlds, self.n_agents, 2))
        self.at_target = np.zeros((n_worlds, self.n_agents), dtype=bool)
        self.t = np.zeros(n_worlds, dtype=np.int64)
        self.episode = np.zeros(n_worlds, dtype=np.int64)
        self.returns = np.zeros((n_worlds, self.n_agents))
        self.steps = np.zeros((n_worlds, self.n_agents), dtype=np.int64)

    @property
    def phase(self) -> IntArray:
        """[B] storm phase of each world, from its own episode count."""
        return np.searchsorted(self.phase_starts, self.episode, side="right") - 1

    def observe(self) -> FloatArray:
        """o^p of every rover [B, N, OBS_DIM] (the module docstring gives the layout)."""
        out = np.empty((self.n_worlds, self.n_agents, OBS_DIM))
        observe_worlds(
            self.pos, self.phase, self.targets, self.craters, self.storm, self.storm_count,
            float(self.size[0]), float(self.size[1]), self.sensor_range, out,
        )
        return out

    def reset(self) -> FloatArray:
        """Start episode 0 in every world; returns the observations [B, N, OBS_DIM]."""
        self.episode[:] = 0
        return self.reset_worlds(np.ones(self.n_worlds, dtype=bool), advance=False)

    def reset_worlds(self, mask: BoolArray, advance: bool = True) -> FloatArray:
        """Start the next episode in the worlds of `mask` (automatic reset); returns all obs."""
        if advance:
            self.episode[mask] += 1
        self.pos[mask] = self.starts
        self.at_target[mask] = False
        self.t[mask] = 0
        self.returns[mask] = 0.0
        self.steps[mask] = 0
        return self.observe()

    def draw_noise(self, live: BoolArray) -> FloatArray:
        """[B, N, 2] standard normal slip draws, from the generators of the `live` worlds."""
        noise = np.zeros((self.n_worlds, self.n_agents, 2))
        for w in np.flatnonzero(live):
            noise[w] = self.rngs[w].standard_normal((self.n_agents, 2))
        return noise

    def step(self, actions: IntArray, live: BoolArray | None = None) -> RoverStepResult:
        """Move every acting rover of the `live` worlds (default all) along its heading [B, N]."""
        b, n = self.n_worlds, self.n_agents
        acts = np.asarray(actions, dtype=np.int64)
        if acts.shape != (b, n) or (acts.size and (acts.min() < 0 or acts.max() >= N_HEADINGS)):
            raise ValueError(f"actions must be [{b}, {n}] integers in 0..{N_HEADINGS - 1}")
        live_w = np.ones(b, dtype=bool) if live is None else np.asarray(live, dtype=bool)
        noise = self.draw_noise(live_w)
        out = RoverStepResult(
            next_obs=np.empty((b, n, OBS_DIM)), rewards=np.zeros((b, n)),
            acting=np.zeros((b, n), dtype=bool), absorbing=np.zeros((b, n), dtype=bool),
            hit=np.zeros((b, n), dtype=bool), success=np.zeros(b, dtype=bool),
            failure=np.zeros(b, dtype=bool), truncated=np.zeros(b, dtype=bool),
        )
        r = self.scenario.rewards
        step_worlds(
            self.pos, self.at_target, self.t, self.returns, self.steps, acts, noise, live_w,
            self.phase, HEADINGS, self.targets, self.craters, self.storm, self.storm_count,
            float(self.size[0]), float(self.size[1]), self.stride, self.slip, float(r.crater),
            float(r.target), float(r.step), self.scenario.max_steps, out.rewards, out.acting,
            out.absorbing, out.hit, out.success, out.failure, out.truncated,
        )
        return replace(out, next_obs=self.observe())


def safe_headings(obs: FloatArray, stride: float, sensor_range: float) -> BoolArray:
    """[..., 8] headings whose range-finder reading in o^p [..., OBS_DIM] is longer than one
    stride (the ``sensed`` safety option, SPEC 6.3): a slip-free stride along them enters no
    hazard (unless clipping at the plane's edge moves it off the ray). With slip this is a
    filter, not a guarantee."""
    ranges = np.asarray(obs)[..., 2 : 2 + N_RAYS] * sensor_range
    return np.asarray(ranges > stride)


@jit
def in_hazard(x: float, y: float, phase: int, craters: FloatArray, storm: FloatArray,
              storm_count: IntArray) -> bool:
    """Whether (x, y) is strictly inside a crater or in the closed storm band of `phase`."""
    for c in range(craters.shape[0]):
        dx, dy = x - craters[c, 0], y - craters[c, 1]
        if dx * dx + dy * dy < craters[c, 2] * craters[c, 2]:
            return True
    for r in range(storm_count[phase]):
        if storm[phase, r, 0] <= x <= storm[phase, r, 2] and storm[phase, r, 1] <= y <= storm[
            phase, r, 3
        ]:
            return True
    return False


@jit
def near_hazard(x: float, y: float, margin: float, phase: int, craters: FloatArray,
                storm: FloatArray, storm_count: IntArray) -> bool:
    """Whether (x, y) lies within `margin` of a hazard (nearer than margin to a crater's disc or
    to a storm rectangle of `phase`); with margin 0 exactly `in_hazard`."""
    if margin <= 0.0:
        return bool(in_hazard(x, y, phase, craters, storm, storm_count))
    for c in range(craters.shape[0]):
        dx, dy, reach = x - craters[c, 0], y - craters[c, 1], craters[c, 2] + margin
        if dx * dx + dy * dy < reach * reach:
            return True
    for r in range(storm_count[phase]):
        dx = max(storm[phase, r, 0] - x, 0.0, x - storm[phase, r, 2])
        dy = max(storm[phase, r, 1] - y, 0.0, y - storm[phase, r, 3])
        if dx * dx + dy * dy < margin * margin:
            return True
    return False


@jit
def step_world(
    pos: FloatArray, at_target: BoolArray, t: IntArray, returns: FloatArray, steps: IntArray,
    actions: IntArray, noise: FloatArray, phase: int, headings: FloatArray, targets: FloatArray,
    craters: FloatArray, storm: FloatArray, storm_count: IntArray, width: float, height: float,
    stride: float, slip: float, r_crater: float, r_target: float, r_step: float, max_steps: int,
    rewards: FloatArray, acting: BoolArray, absorbing: BoolArray, hit: BoolArray,
) -> tuple[bool, bool, bool]:
    """One step of one world (module docstring): every acting rover moves at once.

    `noise` [N, 2] holds the world's standard normal draws of this step. Outputs [N]: rewards,
    acting, absorbing, hit. Returns (success, failure, truncated).
    """
    n_rovers = pos.shape[0]
    failure = False
    arrived = absorbing  # holds "reached its target this step" until the last loop
    for n in range(n_rovers):
        acting[n] = not at_target[n]
        hit[n] = False
        rewards[n] = 0.0
        if not acting[n]:
            continue
        a = actions[n]
        x = min(max(pos[n, 0] + stride * headings[a, 0] + slip * noise[n, 0], 0.0), width)
        y = min(max(pos[n, 1] + stride * headings[a, 1] + slip * noise[n, 1], 0.0), height)
        pos[n, 0], pos[n, 1] = x, y
        hit[n] = in_hazard(x, y, phase, craters, storm, storm_count)
        dx, dy = x - targets[n, 0], y - targets[n, 1]
        arrived[n] = not hit[n] and dx * dx + dy * dy <= targets[n, 2] * targets[n, 2]
        rewards[n] = r_crater if hit[n] else (r_target if arrived[n] else r_step)
        at_target[n] |= arrived[n]
        returns[n] += rewards[n]
        steps[n] += 1
        failure |= hit[n]
    t[0] += 1
    success = bool(at_target.all()) and not failure
    truncated = bool(t[0] >= max_steps) and not success and not failure
    for n in range(n_rovers):
        absorbing[n] = acting[n] and (arrived[n] or hit[n] or failure or success)
    return success, failure, truncated


@jit
def step_worlds(
    pos: FloatArray, at_target: BoolArray, t: IntArray, returns: FloatArray, steps: IntArray,
    actions: IntArray, noise: FloatArray, live: BoolArray, phase: IntArray, headings: FloatArray,
    targets: FloatArray, craters: FloatArray, storm: FloatArray, storm_count: IntArray,
    width: float, height: float, stride: float, slip: float, r_crater: float, r_target: float,
    r_step: float, max_steps: int, rewards: FloatArray, acting: BoolArray, absorbing: BoolArray,
    hit: BoolArray, success: BoolArray, failure: BoolArray, truncated: BoolArray,
) -> None:
    """`step_world` for every live world w (arrays [B, ...]; outputs written in place)."""
    for w in range(pos.shape[0]):
        if live[w]:
            success[w], failure[w], truncated[w] = step_world(
                pos[w], at_target[w], t[w : w + 1], returns[w], steps[w], actions[w], noise[w],
                phase[w], headings, targets, craters, storm, storm_count, width, height, stride,
                slip, r_crater, r_target, r_step, max_steps, rewards[w], acting[w],
                absorbing[w], hit[w],
            )


@jit
def observe_world(pos: FloatArray, phase: int, headings: FloatArray, targets: FloatArray,
                  craters: FloatArray, storm: FloatArray, storm_count: IntArray, width: float,
                  height: float, sensor_range: float, out: FloatArray) -> None:
    """o^p of every rover of one world into `out` [N, OBS_DIM] (module docstring).

    Each range finder k reads the distance along ``headings[k]`` to the nearest crater circle or
    storm rectangle, clipped at `sensor_range` (0 inside a hazard); hazards further than the
    range are skipped.
    """
    diag = math.hypot(width, height)
    big = sensor_range
    for n in range(pos.shape[0]):
        x, y = pos[n, 0], pos[n, 1]
        out[n, 0], out[n, 1] = x / width, y / height
        ranges = out[n, 2 : 2 + N_RAYS]
        ranges[:] = big
        for c in range(craters.shape[0]):
            px, py, r = x - craters[c, 0], y - craters[c, 1], craters[c, 2]
            d2 = px * px + py * py
            if d2 >= (big + r) * (big + r):
                continue
            cc = d2 - r * r
            if cc < 0.0:
                ranges[:] = 0.0
                break
            for k in range(N_RAYS):
                b = headings[k, 0] * px + headings[k, 1] * py
                disc = b * b - cc
                if b < 0.0 and disc >= 0.0:
                    ranges[k] = min(ranges[k], -b - math.sqrt(disc))
        for q in range(storm_count[phase]):
            x0, y0 = storm[phase, q, 0], storm[phase, q, 1]
            x1, y1 = storm[phase, q, 2], storm[phase, q, 3]
            gx, gy = max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1)
            if gx * gx + gy * gy > big * big:
                continue
            for k in range(N_RAYS):
                ranges[k] = min(ranges[k], _slab(x, y, headings[k, 0], headings[k, 1],
                                                  x0, y0, x1, y1, big))
        for k in range(N_RAYS):
            ranges[k] /= sensor_range
        dx, dy = targets[n, 0] - x, targets[n, 1] - y
        out[n, 2 + N_RAYS] = math.atan2(dy, dx) / math.pi
        out[n, 3 + N_RAYS] = min(math.hypot(dx, dy) / diag, 1.0)


@jit_inline
def _slab(x: float, y: float, ux: float, uy: float, x0: float, y0: float, x1: float, y1: float,
          far: float) -> float:
    """Distance along (ux, uy) from (x, y) into the closed rectangle [x0, x1] x [y0, y1] (0 if
    inside), or `far` if the ray misses it within `far` (the slab method)."""
    t_in, t_out = 0.0, far
    if ux == 0.0:
        if x < x0 or x > x1:
            return far
    else:
        inv = 1.0 / ux
        ta, tb = (x0 - x) * inv, (x1 - x) * inv
        if ta > tb:
            ta, tb = tb, ta
        t_in, t_out = max(t_in, ta), min(t_out, tb)
    if uy == 0.0:
        if y < y0 or y > y1:
            return far
    else:
        inv = 1.0 / uy
        ta, tb = (y0 - y) * inv, (y1 - y) * inv
        if ta > tb:
            ta, tb = tb, ta
        t_in, t_out = max(t_in, ta), min(t_out, tb)
    return t_in if t_in <= t_out else far


@jit
def observe_worlds(pos: FloatArray, phase: IntArray, targets: FloatArray, craters: FloatArray,
                   storm: FloatArray, storm_count: IntArray, width: float, height: float,
                   sensor_range: float, out: FloatArray) -> None:
    """`observe_world` for every world (pos [B, N, 2], phase [B], out [B, N, OBS_DIM])."""
    for w in range(pos.shape[0]):
        observe_world(pos[w], phase[w], HEADINGS, targets, craters, storm, storm_count, width,
                      height, sensor_range, out[w])
