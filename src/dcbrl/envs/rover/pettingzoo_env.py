"""The rover world as a PettingZoo ``ParallelEnv``: a façade over `RoverWorlds` with B = 1, on the
plumbing it shares with the grid façade (`dcbrl.envs.parallel_base.ParallelFacade`).

- Agents are ``rover_0 .. rover_{N-1}``; observations are float32 vectors in
  ``Box(OBS_LOW, OBS_HIGH)`` (`dcbrl.envs.rover.dynamics` gives the layout), actions
  ``Discrete(8)`` headings.
- A rover that reaches its target is terminated and leaves ``self.agents``. When the episode
  ends (success, failure, the step cap) every remaining rover is terminated (success, failure)
  or truncated (step cap) and ``self.agents`` becomes empty.
- The storm phase follows an episode counter, as in the grid façade: the first `reset` starts
  episode 0, each `reset` after an ended episode the next one, a `reset` mid-episode restarts
  the same one; ``options={"episode": k}`` or ``{"phase": p}`` choose; other keys are ignored.
- ``reset(seed=s)`` seeds the slip-noise Generator (``world_rngs(s, 1)[0]``) and the agents'
  spaces (rover i with ``s + i``); a reset without a seed continues the current generator. An
  environment never seeded draws its generator from the OS's entropy, as Gymnasium's do.

`register_rover` registers ``"dcbrl/Rover-v0"`` with PettingZoo's registries, then
``pettingzoo.make("parallel", "dcbrl/Rover-v0", scenario="rover-crater")``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo.utils.conversions import parallel_to_aec

from dcbrl import register_envs
from dcbrl.envs.parallel_base import ParallelFacade
from dcbrl.envs.rover.dynamics import (
    N_HEADINGS,
    OBS_HIGH,
    OBS_LOW,
    RoverWorlds,
    in_hazard,
    world_rngs,
)
from dcbrl.envs.rover.scenario import RoverScenario, load_rover_scenario

#: Pixels per plane unit in ``rgb_array`` renders.
UNIT_PX = 8

_FREE = (200, 160, 120)
_HAZARD = (60, 45, 40)
_STORM = (240, 225, 185)
_TARGET = (80, 190, 90)
_ROVER = (40, 110, 220)
_ROVER_DONE = (250, 250, 250)
_GLYPHS = "0123456789abcdefghijklmnopqrstuvwxyzABCDEFGHIJKLMNOPQRSTUVWXYZ@$"


class RoverParallelEnv(ParallelFacade[RoverScenario, RoverWorlds]):
    """The continuous-state rover world of one scenario for PettingZoo's parallel API."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "dcbrl_rover_v0",
        "render_modes": ["ansi", "rgb_array", "human"],
        "is_parallelizable": True,
    }
    render_each_step = True

    def __init__(
        self, scenario: str | Path | RoverScenario = "rover-crater",
        render_mode: str | None = None,
    ) -> None:
        self.check_render_mode(render_mode)
        sc = scenario if isinstance(scenario, RoverScenario) else load_rover_scenario(scenario)
        core = RoverWorlds(sc, 1, rngs=[np.random.default_rng()])
        super().__init__(sc, core, render_mode, "rover", N_HEADINGS)

    def _observation_space(self) -> spaces.Box:
        """Box of 12 floats: position, 8 ranges, bearing and distance to the target; actions
        are Discrete(8), heading k * 45 degrees counter-clockwise from east."""
        return spaces.Box(OBS_LOW.astype(np.float32), OBS_HIGH.astype(np.float32),
                          dtype=np.float32)

    @property
    def positions(self) -> NDArray[np.float64]:
        """[N, 2] position of every rover, including those already at their target."""
        return np.array(self.core.pos[0], dtype=np.float64)

    def _observations(self, raw: NDArray[Any]) -> NDArray[np.float32]:
        """The core's observations [N, 12] as float32 (row i is rover i's)."""
        return raw.astype(np.float32)

    def _seed(self, seed: int) -> None:
        """The slip-noise Generator (``world_rngs(seed, 1)[0]``) and the spaces."""
        self.core.rngs = world_rngs(seed, 1)
        super()._seed(seed)

    # ---- rendering ---------------------------------------------------------------------------
    def _hazard_map(self, cols: int, rows: int) -> tuple[NDArray[np.bool_], NDArray[np.bool_]]:
        """[rows, cols] which sample points (cell centres, row 0 at the north edge) are in a
        crater, and which in the storm band, in the current phase."""
        sc = self.scenario
        xs = (np.arange(cols) + 0.5) * sc.width / cols
        ys = sc.height - (np.arange(rows) + 0.5) * sc.height / rows
        crater = np.zeros((rows, cols), dtype=bool)
        storm = np.zeros((rows, cols), dtype=bool)
        empty = np.zeros((0, 3))
        no_storm = np.zeros(1, dtype=np.int64)
        for r, y in enumerate(ys):
            for c, x in enumerate(xs):
                crater[r, c] = in_hazard(
                    x, y, 0, self.core.craters, self.core.storm, no_storm
                )
                storm[r, c] = in_hazard(
                    x, y, self.phase, empty, self.core.storm, self.core.storm_count
                )
        return crater, storm

    def _cell_of(self, point: NDArray[np.float64], cols: int, rows: int) -> tuple[int, int]:
        sc = self.scenario
        c = min(int(point[0] / sc.width * cols), cols - 1)
        r = min(int((sc.height - point[1]) / sc.height * rows), rows - 1)
        return r, c

    def ansi_frame(self) -> str:
        """One character per plane unit, north up: ``O`` crater, ``~`` storm, ``T`` target
        centre, rovers by glyph (0-9, a-z, ...), ``.`` free ground."""
        sc = self.scenario
        cols, rows = max(int(round(sc.width)), 1), max(int(round(sc.height)), 1)
        crater, storm = self._hazard_map(cols, rows)
        grid = np.where(crater, "O", np.where(storm, "~", ".")).astype("<U1")
        for t in sc.targets:
            grid[self._cell_of(np.asarray(t.centre), cols, rows)] = "T"
        for i, p in enumerate(self.core.pos[0]):
            grid[self._cell_of(p, cols, rows)] = _GLYPHS[i % len(_GLYPHS)]
        header = f"episode {self.episode} phase {self.phase} step {int(self.core.t[0])}"
        return header + "\n" + "\n".join("".join(row) for row in grid)

    def rgb_frame(self) -> NDArray[np.uint8]:
        """An image, UNIT_PX pixels per plane unit, north up: hazards dark, the storm band grey,
        target discs green, rovers blue squares (white once at their target)."""
        sc = self.scenario
        cols = max(int(round(sc.width * UNIT_PX)), 1)
        rows = max(int(round(sc.height * UNIT_PX)), 1)
        xs = (np.arange(cols) + 0.5) * sc.width / cols
        ys = sc.height - (np.arange(rows) + 0.5) * sc.height / rows
        gx, gy = np.meshgrid(xs, ys)
        img = np.empty((rows, cols, 3), dtype=np.uint8)
        img[:] = _FREE
        rects, count = self.core.storm, self.core.storm_count
        for x0, y0, x1, y1 in rects[self.phase, : int(count[self.phase])]:
            img[(gx >= x0) & (gx <= x1) & (gy >= y0) & (gy <= y1)] = _STORM
        for cx, cy, r in self.core.craters:
            img[np.hypot(gx - cx, gy - cy) < r] = _HAZARD
        for t in sc.targets:
            img[np.hypot(gx - t.centre[0], gy - t.centre[1]) <= t.radius] = _TARGET
        half = max(UNIT_PX // 3, 1)
        for i, p in enumerate(self.core.pos[0]):
            r, c = self._cell_of(p, cols, rows)
            colour = _ROVER_DONE if self.core.at_target[0, i] else _ROVER
            img[max(r - half, 0) : r + half + 1, max(c - half, 0) : c + half + 1] = colour
        return img


def rover_env(**kwargs: Any) -> Any:
    """The AEC version (PettingZoo's ``parallel_to_aec`` over `RoverParallelEnv`)."""
    return parallel_to_aec(RoverParallelEnv(**kwargs))


def register_rover() -> None:
    """Register dcbrl's environments, ``dcbrl/Rover-v0`` among them (`dcbrl.register_envs`;
    ``import dcbrl`` already does it lazily)."""
    register_envs()
