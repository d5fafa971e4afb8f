"""The rover world's per-world kernels for the compiled training loop (`dcbrl.envs.world`).

The same rules as `dcbrl.envs.rover.dynamics` (its `step_world` and `observe_world` run here),
with the scenario's arrays gathered in a `RoverSpec` and one world's episode state in a
`RoverState`, the rover's counterparts of the grid's `EnvSpec` and `WorldState`:

- o^p as a table row: the tile index of the rover's observation vector under one tiling
  (`dcbrl.envs.rover.tiles.TileCoder`, by default `position_coder`: one tile per stride over
  the position, 1024 rows on ``rover-crater``), the Q-table row of the tabular learners;
- o^p as a vector (``keys`` [N, 12] float32): the continuous observation itself, every
  component within the Box bounds ``OBS_LOW``..``OBS_HIGH`` (so `cbr.similarity.range_weights`
  of those bounds weighs each component's full range 1);
- safety "sensed": heading k is masked when the range finder along it reads no more than one
  stride (`dynamics.safe_headings`), or when its slip-free stride, clipped to the plane, ends
  in a hazard all the same (the plane's edge slides a stride off its ray; a ray grazes a
  corner) or within ``dynamics.sense_margin`` of one (default 0: room left for the slip); when
  every heading is masked so, those with the longest reading stay allowed
  [ours], so an allowed action always exists. Without slip no allowed move enters a hazard;
  with slip it is a filter, not a guarantee;
- the channel's ``range``: rovers are placed on the unit cells of the plane (cell
  ``floor(y) * ceil(width) + floor(x)``) and the link measures Manhattan distance between cells
  [ours], the grid's rule on a grid of one-unit cells.

Slip noise is not drawn here: the loop hands `step_state` each step's standard normal draws
[N, 2] (`draws`), from the world's own ``"env"`` stream in training and its evaluation stream in
greedy evaluation, one (N, 2) draw per step whatever the rovers do.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numpy as np

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import F32, Bool, F, I
from dcbrl.envs.rover.dynamics import (
    HEADINGS,
    N_HEADINGS,
    N_RAYS,
    OBS_DIM,
    near_hazard,
    observe_world,
    step_world,
)
from dcbrl.envs.rover.scenario import RoverScenario
from dcbrl.envs.rover.tiles import TileCoder, position_coder


class RoverSpec(NamedTuple):
    """A rover scenario's arrays, what the kernels read (never changed)."""

    starts: F  #: [N, 2] start position of each rover
    targets: F  #: [N, 3] each rover's target (x, y, radius)
    target_index: I  #: [N] index of each rover's target in the scenario ("same-target" scope)
    craters: F  #: [C, 3] (x, y, radius)
    storm: F  #: [P, R, 4] the storm band's rectangles of each phase
    storm_count: I  #: [P] rectangles used in each phase
    phase_starts: I  #: [P] first episode of each phase
    headings: F  #: [8, 2] unit vectors of the headings and rays
    width: float
    height: float
    stride: float
    slip: float
    sensor_range: float
    sense_margin: float  #: safety "sensed": the clearance a heading's slip-free end must keep
    r_crater: float
    r_target: float
    r_step: float
    max_steps: int
    cell_width: int  #: ceil(width): the row length of the channel's unit cells
    tile_dims: I  #: [D] components of o^p the tile coder reads
    tile_low: F  #: [D]
    tile_high: F  #: [D]
    tile_width: F  #: [D]
    tile_per_dim: I  #: [D]
    tile_strides: I  #: [D]
    tile_offsets: F  #: [D] the (one) tiling's shift in tile widths


class RoverState(NamedTuple):
    """One world's episode state, arrays [N] unless marked."""

    pos: F  #: [N, 2] position of each rover
    at_target: Bool  #: reached its target (no longer acting)
    t: I  #: [1] step within the episode
    episode: I  #: [1] episode index (the storm phase follows from it)
    returns: F  #: episode return of each rover
    steps: I  #: steps each rover took this episode
    vec: F  #: [N, OBS_DIM] o^p at pos, written by `observe_state` (the sensed mask reads it)
    cell: I  #: the unit cell of each rover (the channel's positions)


def rover_spec(scenario: RoverScenario, coder: TileCoder | None = None) -> RoverSpec:
    """The kernels' arrays of a scenario; `coder` (one tiling) gives the Q-table row of o^p,
    by default `position_coder(scenario)`."""
    coder = coder or position_coder(scenario)
    if coder.n_tilings != 1 or coder.obs_dim != OBS_DIM:
        raise ValueError(f"the table row needs a coder of one tiling over the {OBS_DIM} "
                         f"components of o^p (got {coder.n_tilings} tilings, "
                         f"{coder.obs_dim} components)")
    sc, d, r = scenario, scenario.dynamics, scenario.rewards
    storm, storm_count = sc.storm_rects
    return RoverSpec(
        starts=np.array([rv.start for rv in sc.rovers], dtype=np.float64),
        targets=np.array([(*sc.targets[rv.target].centre, sc.targets[rv.target].radius)
                          for rv in sc.rovers], dtype=np.float64),
        target_index=np.array([rv.target for rv in sc.rovers], dtype=np.int64),
        craters=sc.crater_array, storm=storm, storm_count=storm_count,
        phase_starts=np.array(sc.phase_starts, dtype=np.int64), headings=HEADINGS,
        width=float(sc.width), height=float(sc.height), stride=float(d.stride),
        slip=float(d.slip), sensor_range=float(d.sensor_range),
        sense_margin=float(d.sense_margin), r_crater=float(r.crater),
        r_target=float(r.target), r_step=float(r.step), max_steps=sc.max_steps,
        cell_width=math.ceil(sc.width), tile_dims=coder.dims, tile_low=coder.low,
        tile_high=coder.high, tile_width=coder.width, tile_per_dim=coder.per_dim,
        tile_strides=coder.strides, tile_offsets=np.ascontiguousarray(coder.offsets[0]),
    )


def n_rows(scenario: RoverScenario, coder: TileCoder | None = None) -> int:
    """Rows of the Q-table over o^p: the coder's tiles (`rover_spec`'s default coder)."""
    return (coder or position_coder(scenario)).n_rows


@jit
def new_state(env: RoverSpec) -> RoverState:
    """A world's episode state at its starts (episode 0)."""
    n = env.starts.shape[0]
    return RoverState(env.starts.copy(), np.zeros(n, np.bool_), np.zeros(1, np.int64),
                      np.zeros(1, np.int64), np.zeros(n), np.zeros(n, np.int64),
                      np.zeros((n, OBS_DIM)), np.zeros(n, np.int64))


@jit_inline
def reset_state(env: RoverSpec, s: RoverState) -> None:
    """Start an episode in one world (its `episode` index set by the caller): rovers at start."""
    s.pos[:] = env.starts
    s.at_target[:] = False
    s.t[0] = 0
    s.returns[:] = 0.0
    s.steps[:] = 0


@jit_inline
def _tile_row(env: RoverSpec, vec: F, n: int, obs: I) -> None:
    """Rover n's tile index under the spec's one tiling (`tiles.tile_indices`, tiling 0), into
    obs[n]. (Summed there, not in a local: inlined through the world's overloads, a variable
    bound again in a loop left numba's SSA check a definition out of scope, a warning at every
    compile; `tests/envs/test_world.py`.)"""
    dims, low, high, width = env.tile_dims, env.tile_low, env.tile_high, env.tile_width
    per_dim, strides, offsets = env.tile_per_dim, env.tile_strides, env.tile_offsets
    obs[n] = 0
    for d in range(dims.shape[0]):
        v = min(max(vec[n, dims[d]], low[d]), high[d])
        i = int(math.floor((v - low[d]) / width[d] + offsets[d]))
        obs[n] += min(max(i, 0), per_dim[d] - 1) * strides[d]


@jit_inline
def observe_state(env: RoverSpec, s: RoverState, phase: int, obs: I, keys: F32) -> None:
    """o^p of one world's rovers: the vector into s.vec (and keys [N, D] when D > 0), its tile
    row into obs [N], and each rover's unit cell into s.cell."""
    vec, pos, cell = s.vec, s.pos, s.cell
    observe_world(pos, phase, env.headings, env.targets, env.craters, env.storm,
                  env.storm_count, env.width, env.height, env.sensor_range, vec)
    cw, ch = env.cell_width, int(math.ceil(env.height))
    for n in range(pos.shape[0]):
        _tile_row(env, vec, n, obs)
        cx = min(max(int(pos[n, 0]), 0), cw - 1)
        cy = min(max(int(pos[n, 1]), 0), ch - 1)
        cell[n] = cy * cw + cx
    if keys.shape[1] > 0:
        for n in range(pos.shape[0]):
            for j in range(keys.shape[1]):
                keys[n, j] = vec[n, j]


@jit_inline
def sensed_mask_state(env: RoverSpec, s: RoverState, phase: int, allowed: Bool) -> None:
    """Safety "sensed" (SPEC 6.3): allowed [N, 8] is False for each heading whose range finder
    in o^p (s.vec) reads at most one stride, and for one whose slip-free stride, clipped to the
    plane, ends in a hazard all the same [ours]: a stride the plane's edge slides off its ray, or
    a ray that grazes a hazard's corner or closed edge (a tie in float arithmetic), or ends within
    env.sense_margin of a hazard (`dynamics.near_hazard`). If that masks every heading, the
    headings with the longest reading stay allowed."""
    vec, pos, headings, limit = s.vec, s.pos, env.headings, env.stride / env.sensor_range
    # (no variable bound again in a loop and no `and` / `or` expression: inlined through the
    # world's overloads, those left numba's SSA check a definition out of scope, a warning at
    # every compile; the mask is written in steps instead, the same values)
    for n in range(vec.shape[0]):
        longest = max(0.0, vec[n, 2:2 + N_RAYS].max())
        for k in range(N_HEADINGS):
            r = vec[n, 2 + k]
            allowed[n, k] = r > limit
            if r > limit:  # the slip-free stride's end (clipped to the plane) must be clear too
                x = min(max(pos[n, 0] + env.stride * headings[k, 0], 0.0), env.width)
                y = min(max(pos[n, 1] + env.stride * headings[k, 1], 0.0), env.height)
                allowed[n, k] = not near_hazard(x, y, env.sense_margin, phase, env.craters,
                                                env.storm, env.storm_count)
            if (longest <= limit) & (r == longest):
                allowed[n, k] = True


@jit_inline
def step_state(env: RoverSpec, s: RoverState, actions: I, phase: int, rewards: F, acting: Bool,
               absorbing: Bool, hit: Bool, noise: F) -> tuple[bool, bool, bool]:
    """One step of one world (`dynamics.step_world`) with this step's slip draws noise [N, 2]."""
    return step_world(s.pos, s.at_target, s.t, s.returns, s.steps, actions, noise, phase,
                      env.headings, env.targets, env.craters, env.storm, env.storm_count,
                      env.width, env.height, env.stride, env.slip, env.r_crater, env.r_target,
                      env.r_step, env.max_steps, rewards, acting, absorbing, hit)
