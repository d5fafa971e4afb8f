"""Tile coding of a continuous observation, for learners that need Discrete observations.

A `TileCoder` covers the chosen components (`dims`) of a Box observation with `n_tilings` grids
(tilings) of ``tiles[d]`` tiles along component d (Sutton and Barto 2018, section 9.5.4). With
one tiling the grid spans exactly ``[low, high]``; with T > 1 tilings each has one extra tile per
component and tiling j is shifted by ``j * (2d + 1) / T`` tile widths along component d (the
asymmetric offsets 1, 3, 5, ... that book recommends), so that the tilings' edges interleave.
Values outside ``[low, high]`` are clipped in.

The tile index of tiling j is ``j * tiles_per_tiling + sum_d i_d * stride_d`` (mixed radix over
the tiled components), a row in a table of ``n_rows`` rows: with one tiling it is the Q-table
row of the observation (`row`); with several, a learner sums (or averages) the Q rows of the T
indices (`indices`), the linear tile-coding approximation.

`position_coder` is the default for the rover world's tabular baselines [ours]: the position
only, one tile per stride, one tiling (32 x 32 = 1024 rows on ``rover-crater``); the other
components of o^p are functions of the position and the storm phase, as the grid world's cell is.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from dcbrl._jit import jit
from dcbrl.envs.rover.scenario import RoverScenario

IntArray = NDArray[np.int64]
FloatArray = NDArray[np.float64]


class TileCoder:
    """Tile coding of the components `dims` of observations bounded by [low, high]."""

    def __init__(
        self, low: ArrayLike, high: ArrayLike, tiles: Sequence[int], n_tilings: int = 1,
        dims: Sequence[int] | None = None,
    ) -> None:
        lo, hi = np.asarray(low, dtype=np.float64), np.asarray(high, dtype=np.float64)
        if lo.ndim != 1 or lo.shape != hi.shape:
            raise ValueError("low and high must be vectors of the same length")
        self.obs_dim = int(lo.size)
        self.dims = np.arange(self.obs_dim) if dims is None else np.asarray(dims, dtype=np.int64)
        if self.dims.size == 0 or (self.dims < 0).any() or (self.dims >= self.obs_dim).any():
            raise ValueError(f"dims must be indices in 0..{self.obs_dim - 1}")
        if len(tiles) != self.dims.size or any(int(t) < 1 for t in tiles):
            raise ValueError(f"tiles: one count >= 1 per tiled component ({self.dims.size})")
        if n_tilings < 1:
            raise ValueError("n_tilings must be >= 1")
        self.low, high_d = lo[self.dims], hi[self.dims]
        if not (np.isfinite(self.low).all() and np.isfinite(high_d).all()) or (
            high_d <= self.low
        ).any():
            raise ValueError("low and high must be finite with low < high on the tiled components")
        self.high = high_d
        self.tiles = np.asarray(tiles, dtype=np.int64)
        self.n_tilings = n_tilings
        self.width = (self.high - self.low) / self.tiles
        extra = 0 if n_tilings == 1 else 1
        #: tiles per component in each tiling (one extra to cover the shifted grids)
        self.per_dim = self.tiles + extra
        self.strides = np.ones(self.dims.size, dtype=np.int64)
        for d in range(self.dims.size - 2, -1, -1):
            self.strides[d] = self.strides[d + 1] * self.per_dim[d + 1]
        self.tiles_per_tiling = int(np.prod(self.per_dim))
        #: [T, D] shift of each tiling in units of the tile width, in [0, 1)
        odd = 2 * np.arange(self.dims.size) + 1
        self.offsets = (np.arange(n_tilings)[:, None] * odd[None, :] / n_tilings) % 1.0

    @property
    def n_rows(self) -> int:
        """Rows of a table indexed by `indices` (every tiling's tiles)."""
        return self.n_tilings * self.tiles_per_tiling

    def indices(self, obs: ArrayLike) -> IntArray:
        """[..., T] the tile index of each tiling, for observations [..., obs_dim]."""
        x = np.asarray(obs, dtype=np.float64)
        if x.shape[-1] != self.obs_dim:
            raise ValueError(f"observations must have {self.obs_dim} components")
        flat = np.ascontiguousarray(x.reshape(-1, self.obs_dim))
        out = np.empty((flat.shape[0], self.n_tilings), dtype=np.int64)
        tile_indices(flat, self.dims, self.low, self.high, self.width, self.per_dim,
                     self.strides, self.offsets, self.tiles_per_tiling, out)
        return out.reshape(*x.shape[:-1], self.n_tilings)

    def row(self, obs: ArrayLike) -> IntArray:
        """[...] the Q-table row of each observation (one tiling only)."""
        if self.n_tilings != 1:
            raise ValueError("row() needs a single tiling; with several use indices()")
        return self.indices(obs)[..., 0]


@jit
def tile_indices(obs: FloatArray, dims: IntArray, low: FloatArray, high: FloatArray,
                 width: FloatArray, per_dim: IntArray, strides: IntArray, offsets: FloatArray,
                 tiles_per_tiling: int, out: IntArray) -> None:
    """The compiled rule (`TileCoder` docstring): out[m, j] for observations obs [M, obs_dim]."""
    for m in range(obs.shape[0]):
        for j in range(offsets.shape[0]):
            code = j * tiles_per_tiling
            for d in range(dims.shape[0]):
                v = min(max(obs[m, dims[d]], low[d]), high[d])
                i = int(math.floor((v - low[d]) / width[d] + offsets[j, d]))
                code += min(max(i, 0), per_dim[d] - 1) * strides[d]
            out[m, j] = code


def position_coder(scenario: RoverScenario, tiles_per_stride: float = 1.0) -> TileCoder:
    """The baselines' default coder [ours]: the normalised position (o^p components 0 and 1),
    ``tiles_per_stride`` tiles per stride along each axis, one tiling."""
    from dcbrl.envs.rover.dynamics import OBS_HIGH, OBS_LOW

    stride = scenario.dynamics.stride
    nx = max(1, math.ceil(scenario.width / stride * tiles_per_stride))
    ny = max(1, math.ceil(scenario.height / stride * tiles_per_stride))
    return TileCoder(OBS_LOW, OBS_HIGH, tiles=(nx, ny), n_tilings=1, dims=(0, 1))
