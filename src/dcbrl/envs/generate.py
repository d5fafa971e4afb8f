"""Seeded obstacle generators for large maps [ours]: crater fields and a sweeping dust-storm band.

The generator is data in the scenario (see `dcbrl.envs.scenario.Generator`), so a map is the same
on every machine. Solvability is not guaranteed here: the scenario validator checks it with BFS
and refuses a layout in which some agent cannot reach its target.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from dcbrl.envs.scenario import Generator


def generate_obstacles(
    height: int, width: int, gen: Generator, keep: set[tuple[int, int]]
) -> NDArray[np.bool_]:
    """Obstacle mask [H*W] of craters (discs until `density` is covered) plus the storm band.

    Cells in `keep` (starts, targets) and their 4-neighbours stay free. The storm band leaves a
    gap of `storm_gap` cells every 8 cells so that it can be crossed.
    """
    rng = np.random.default_rng(gen.seed)
    grid = np.zeros((height, width), dtype=bool)
    rows, cols = np.mgrid[0:height, 0:width]
    target_cells = int(gen.density * height * width)
    for _ in range(100 * height * width):
        if grid.sum() >= target_cells:
            break
        r, c = int(rng.integers(height)), int(rng.integers(width))
        grid |= (rows - r) ** 2 + (cols - c) ** 2 <= gen.crater_radius**2
    if gen.storm_width > 0:
        lo, hi = gen.storm_offset, gen.storm_offset + gen.storm_width
        band = (cols >= lo) & (cols < hi) if gen.storm_axis == "column" else (rows >= lo) & (rows < hi)
        along = rows if gen.storm_axis == "column" else cols
        band &= (along % 8) >= gen.storm_gap
        grid |= band
    for r, c in keep:
        for dr, dc in ((0, 0), (1, 0), (-1, 0), (0, 1), (0, -1)):
            if 0 <= r + dr < height and 0 <= c + dc < width:
                grid[r + dr, c + dc] = False
    return grid.reshape(-1)
