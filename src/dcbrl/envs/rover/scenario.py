"""Rover scenarios: the plane, craters, the dust-storm band's phases, targets, rovers, dynamics.

A rover scenario is a TOML file validated into the typed model `RoverScenario` (docs/rover.md
gives every rule and parameter). Coordinates are ``[x, y]`` in plane units, x to the east, y to
the north, the plane ``[0, width] x [0, height]``. Presets ship in ``dcbrl/envs/rover/presets``.

Validation runs before anything else: sizes and counts within the limits below, finite numbers,
positive radii; starts and targets clear of every hazard by ``dynamics.clearance``; and, in every
phase, every target reachable from every rover's start through the free space eroded by the
clearance, by a 4-connected BFS on a grid of ``dynamics.resolution`` cells, within ``max_steps``
strides for each rover's own target (`reachability`).
"""

from __future__ import annotations

import math
from functools import cached_property
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field, ValidationError, model_validator

from dcbrl._jit import jit
from dcbrl.comms.config import ChannelConfig, strict_channel
from dcbrl.envs.scenario import ScenarioError, preset_names, read_scenario_toml
from dcbrl.limits import describe

#: Documented limits (docs/rover.md) [ours]: they bound the kernels' arrays and validation time.
MAX_ROVERS = 64
MAX_TARGETS = 64
MAX_CRATERS = 256
MAX_PHASES = 256
MAX_GAPS = 32
MAX_EXTENT = 1024.0
MAX_STEPS = 100_000
MAX_GRID_CELLS = 1 << 22

Finite = Annotated[float, Field(strict=True, allow_inf_nan=False)]
Positive = Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0)]
NonNegative = Annotated[float, Field(strict=True, allow_inf_nan=False, ge=0)]
Point = tuple[Finite, Finite]


class RoverScenarioError(ScenarioError):
    """A rover scenario that cannot be read or is not valid; the message names the field."""


class _Model(BaseModel):
    model_config = ConfigDict(extra="forbid", frozen=True)


class Crater(_Model):
    """A circular crater: a rover whose position falls strictly inside it hits it."""

    centre: Point
    radius: Positive


class Target(_Model):
    """A target disc: a rover whose position is within ``radius`` of ``centre`` reaches it."""

    centre: Point
    radius: Positive = 1.0


class Rover(_Model):
    """One rover: its start position and the index of its target in ``targets``."""

    start: Point
    target: Annotated[int, Field(strict=True, ge=0)]


class Storm(_Model):
    """The dust-storm band [ours]: a vertical strip ``width`` wide over the plane's height,
    except the passable ``gaps`` (``[y_low, y_high]`` intervals); each phase gives its left edge.
    A rover whose position falls in the closed band outside the open gaps is lost as in a
    crater."""

    width: Positive = 2.0
    gaps: Annotated[list[tuple[Finite, Finite]], Field(max_length=MAX_GAPS)] = Field(
        default_factory=list
    )

    @model_validator(mode="after")
    def _check_gaps(self) -> Storm:
        for g, (lo, hi) in enumerate(self.gaps):
            if not lo < hi:
                raise ValueError(f"gaps[{g}] [{lo}, {hi}]: y_low must be below y_high")
        return self


class Phase(_Model):
    """A phase of the schedule: how many episodes it lasts and where the storm band is (its left
    edge x; None: no storm in this phase)."""

    episodes: Annotated[int, Field(strict=True, gt=0)]
    storm_x: Finite | None = None


class Dynamics(_Model):
    """Motion and sensing parameters, all [ours] (docs/rover.md)."""

    #: Length of one move along the chosen heading (plane units).
    stride: Positive = 1.0
    #: Standard deviation of the Gaussian slip added to each displacement component.
    slip: NonNegative = 0.1
    #: Range-finder readings are clipped to this distance.
    sensor_range: Positive = 8.0
    #: Safety "sensed" also masks a heading whose slip-free end lies within this distance of a
    #: hazard (0: only one that ends in a hazard), room for the slip.
    sense_margin: NonNegative = 0.0
    #: Validation only: the margin starts, targets and paths keep from every hazard (None: stride).
    clearance: NonNegative | None = None
    #: Validation only: side of the BFS grid's cells (None: stride / 4).
    resolution: Positive | None = None


class Rewards(_Model):
    """Per-rover rewards [paper, as in the grid world]: entering a hazard, reaching the target,
    any other move."""

    crater: Finite = -100.0
    target: Finite = 100.0
    step: Finite = -1.0


class RoverScenario(_Model):
    """A validated rover scenario (docs/rover.md)."""

    name: Annotated[str, Field(strict=True)] = "custom"
    description: Annotated[str, Field(strict=True)] = ""
    width: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=MAX_EXTENT)]
    height: Annotated[float, Field(strict=True, allow_inf_nan=False, gt=0, le=MAX_EXTENT)]
    max_steps: Annotated[int, Field(strict=True, gt=0, le=MAX_STEPS)] = 200
    rovers: Annotated[list[Rover], Field(min_length=1, max_length=MAX_ROVERS)]
    targets: Annotated[list[Target], Field(min_length=1, max_length=MAX_TARGETS)]
    craters: Annotated[list[Crater], Field(max_length=MAX_CRATERS)] = Field(default_factory=list)
    storm: Storm = Storm()
    phases: Annotated[list[Phase], Field(min_length=1, max_length=MAX_PHASES)]
    dynamics: Dynamics = Dynamics()
    rewards: Rewards = Rewards()
    #: Default channel of experiments on this scenario, as the grid's (None: an ideal channel);
    #: ``range`` is measured between the rovers' unit cells (`dcbrl.envs.rover.kernels`).
    channel: ChannelConfig | None = None

    #: The channel table strictly within its limits, before pydantic's own checks.
    _strict_channel = strict_channel()

    def __eq__(self, other: object) -> bool:
        """Equal when every field is (the cached arrays are not compared)."""
        if not isinstance(other, RoverScenario):
            return NotImplemented
        return self.model_dump() == other.model_dump()

    # ---- derived quantities -------------------------------------------------------------------
    @property
    def n_agents(self) -> int:
        return len(self.rovers)

    @property
    def n_actions(self) -> int:
        """8 headings (0 east, then counter-clockwise in steps of 45 degrees)."""
        return 8

    @property
    def total_episodes(self) -> int:
        return sum(p.episodes for p in self.phases)

    def shortest_paths(self) -> list[list[int | None]]:
        """Each rover's validation path to its own target in strides, per phase [P][N]
        (`reachability`, rounded up): the counterpart of the grid's BFS moves, an estimate of
        the fewest steps (the 4-connected path is longer than the straight line)."""
        stride = self.dynamics.stride
        return [[math.ceil(d / stride - 1e-9) for d in row] for row in self.reachability()]

    @property
    def phase_starts(self) -> list[int]:
        """First episode index (0-based) of each phase."""
        starts, acc = [], 0
        for p in self.phases:
            starts.append(acc)
            acc += p.episodes
        return starts

    @property
    def clearance(self) -> float:
        d = self.dynamics
        return d.stride if d.clearance is None else d.clearance

    @property
    def resolution(self) -> float:
        d = self.dynamics
        return d.stride / 4 if d.resolution is None else d.resolution

    @cached_property
    def crater_array(self) -> NDArray[np.float64]:
        """[C, 3] rows (x, y, radius)."""
        out = np.zeros((len(self.craters), 3))
        for i, c in enumerate(self.craters):
            out[i] = (c.centre[0], c.centre[1], c.radius)
        return out

    @cached_property
    def storm_rects(self) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
        """The band of every phase as rectangles: ([P, R, 4] rows (x0, y0, x1, y1) covering
        the closed [x0, x1] x [y0, y1], [P] how many rows of each phase are used)."""
        pieces = self._band_pieces()
        rects = np.zeros((len(self.phases), max(len(pieces), 1), 4))
        count = np.zeros(len(self.phases), dtype=np.int64)
        for p, phase in enumerate(self.phases):
            if phase.storm_x is None:
                continue
            x0, x1 = phase.storm_x, phase.storm_x + self.storm.width
            for r, (y0, y1) in enumerate(pieces):
                rects[p, r] = (x0, y0, x1, y1)
            count[p] = len(pieces)
        return rects, count

    def _band_pieces(self) -> list[tuple[float, float]]:
        """The y intervals of [0, height] that the gaps leave closed."""
        pieces, y = [], 0.0
        for lo, hi in sorted(self.storm.gaps):
            if lo >= y and y <= self.height:
                pieces.append((y, min(lo, self.height)))
            y = max(y, hi)
        if y <= self.height:
            pieces.append((y, self.height))
        return pieces  # a piece may be a single line y = y0 (a gap's closed edge)

    # ---- validation -------------------------------------------------------------------------
    @model_validator(mode="after")
    def _check_layout(self) -> RoverScenario:
        self._check_sizes()
        for i, rover in enumerate(self.rovers):
            if rover.target >= len(self.targets):
                raise ValueError(
                    f"rovers[{i}].target {rover.target} is not an index of targets "
                    f"(0..{len(self.targets) - 1})"
                )
            self._check_point(f"rovers[{i}].start", rover.start)
        for k, target in enumerate(self.targets):
            self._check_point(f"targets[{k}].centre", target.centre)
        for i, rover in enumerate(self.rovers):
            t = self.targets[rover.target]
            if math.dist(rover.start, t.centre) <= t.radius:
                raise ValueError(f"rovers[{i}].start {list(rover.start)} is inside its target")
        self.reachability()
        return self

    def _check_sizes(self) -> None:
        d = self.dynamics
        if d.stride > min(self.width, self.height):
            raise ValueError(f"dynamics.stride {d.stride} is longer than the plane's side")
        h = self.resolution
        cells = math.ceil(self.width / h) * math.ceil(self.height / h)
        if cells > MAX_GRID_CELLS:
            raise ValueError(
                f"dynamics.resolution {h} makes a validation grid of {cells} cells, more than "
                f"{MAX_GRID_CELLS}; choose a coarser resolution"
            )

    def _check_point(self, field: str, point: tuple[float, float]) -> None:
        """A start or target centre: on the plane and `clearance` away from every hazard."""
        x, y = point
        if not (0 <= x <= self.width and 0 <= y <= self.height):
            raise ValueError(
                f"{field} {list(point)} is off the plane [0, {self.width}] x [0, {self.height}]"
            )
        margin = self.clearance
        for c, crater in enumerate(self.craters):
            gap = math.dist(point, crater.centre) - crater.radius
            if gap < margin:
                where = "inside" if gap < 0 else f"{gap:.3g} from the edge of"
                raise ValueError(
                    f"{field} {list(point)} is {where} craters[{c}] (clearance {margin})"
                )
        rects, count = self.storm_rects
        for p in range(len(self.phases)):
            for r in range(int(count[p])):
                x0, y0, x1, y1 = rects[p, r]
                gap = math.hypot(max(x0 - x, 0.0, x - x1), max(y0 - y, 0.0, y - y1))
                if gap < margin:
                    raise ValueError(
                        f"{field} {list(point)} is within the clearance {margin} of the storm "
                        f"band in phases[{p}]"
                    )

    def free_grid(self, phase: int) -> NDArray[np.bool_]:
        """[ny, nx] cells of the validation grid whose centre keeps `clearance` from every hazard
        of `phase` (row j covers y in [j h, (j+1) h))."""
        h, margin = self.resolution, self.clearance
        nx, ny = math.ceil(self.width / h), math.ceil(self.height / h)
        xs = (np.arange(nx) + 0.5) * h
        ys = (np.arange(ny) + 0.5) * h
        gx, gy = np.meshgrid(xs, ys)
        free = np.ones((ny, nx), dtype=bool)
        for cx, cy, r in self.crater_array:
            free &= np.hypot(gx - cx, gy - cy) >= r + margin
        rects, count = self.storm_rects
        for x0, y0, x1, y1 in rects[phase, : int(count[phase])]:
            dx = np.maximum(np.maximum(x0 - gx, 0.0), gx - x1)
            dy = np.maximum(np.maximum(y0 - gy, 0.0), gy - y1)
            free &= np.hypot(dx, dy) >= margin
        return free

    def _cell(self, point: tuple[float, float]) -> tuple[int, int]:
        h = self.resolution
        nx, ny = math.ceil(self.width / h), math.ceil(self.height / h)
        return min(int(point[1] / h), ny - 1), min(int(point[0] / h), nx - 1)

    def reachability(self) -> NDArray[np.float64]:
        """[P, N] BFS path length (plane units) from each rover's start to its own target, per
        phase; raises ValueError if any target is unreachable from any start in any phase, or a
        rover's own target is further than ``max_steps`` strides."""
        h = self.resolution
        out = np.zeros((len(self.phases), self.n_agents))
        for p in range(len(self.phases)):
            free = self.free_grid(p)
            gy, gx = np.mgrid[0 : free.shape[0], 0 : free.shape[1]]
            for k, target in enumerate(self.targets):
                cx, cy = target.centre
                goal = free & (np.hypot((gx + 0.5) * h - cx, (gy + 0.5) * h - cy) <= target.radius)
                if not goal.any():
                    raise ValueError(
                        f"targets[{k}] has no cell clear of hazards (clearance {self.clearance}) "
                        f"in phases[{p}] at dynamics.resolution {h}"
                    )
                dist = bfs_grid(free, goal)
                for i, rover in enumerate(self.rovers):
                    d = dist[self._cell(rover.start)]
                    if d < 0:
                        raise ValueError(
                            f"targets[{k}] is unreachable from rovers[{i}].start "
                            f"{list(rover.start)} with clearance {self.clearance} in phases[{p}]"
                        )
                    if rover.target == k:
                        out[p, i] = d * h
                        if d * h > self.max_steps * self.dynamics.stride:
                            raise ValueError(
                                f"max_steps {self.max_steps} is shorter than rovers[{i}]'s path "
                                f"to its target ({d * h:.4g} units, stride "
                                f"{self.dynamics.stride}) in phases[{p}]"
                            )
        return out


@jit
def bfs_grid(free: NDArray[np.bool_], goal: NDArray[np.bool_]) -> NDArray[np.int64]:
    """4-connected BFS over the `free` cells from every `goal` cell: [ny, nx] distances in cells
    (-1 where unreachable)."""
    ny, nx = free.shape
    dist = -np.ones((ny, nx), dtype=np.int64)
    queue = np.empty(ny * nx, dtype=np.int64)
    head, tail = 0, 0
    for j in range(ny):
        for i in range(nx):
            if goal[j, i] and free[j, i]:
                dist[j, i] = 0
                queue[tail] = j * nx + i
                tail += 1
    while head < tail:
        cell = queue[head]
        head += 1
        j, i = cell // nx, cell % nx
        for dj, di in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            nj, ni = j + dj, i + di
            if 0 <= nj < ny and 0 <= ni < nx and free[nj, ni] and dist[nj, ni] < 0:
                dist[nj, ni] = dist[j, i] + 1
                queue[tail] = nj * nx + ni
                tail += 1
    return dist


def parse_rover_scenario(data: dict[str, Any], source: str = "scenario") -> RoverScenario:
    """Validate a mapping (as read from TOML) into a RoverScenario, or raise RoverScenarioError."""
    try:
        return RoverScenario.model_validate(data)
    except ValidationError as err:
        problems = describe(err, "  ")
        raise RoverScenarioError(f"{source}: invalid rover scenario\n{problems}") from None


def rover_preset_names() -> list[str]:
    """Names of the rover scenarios shipped with the package."""
    return preset_names("dcbrl.envs.rover")


def load_rover_scenario(name_or_path: str | Path) -> RoverScenario:
    """Load a rover preset by name (``"rover-crater"``) or a rover scenario TOML file by path."""
    data = read_scenario_toml(name_or_path, "dcbrl.envs.rover", RoverScenarioError,
                              "rover scenario file")
    return parse_rover_scenario(data, str(name_or_path))
