"""The feature observation of the grid world (SPEC 6.5): what an agent senses, not where it is.

With ``observation = "features"`` an agent's o^p is a vector of D = 11 small integers [ours,
the layout; the content is SPEC 6.5]:

- ``0..7``: the obstacle bits of the 8 neighbouring cells, in row-major order of the offsets
  (-1,-1), (-1,0), (-1,+1), (0,-1), (0,+1), (+1,-1), (+1,0), (+1,+1) (the bit order of the
  ``"cell+neighbors"`` code in `dcbrl.envs.grid`). A cell off the grid counts as blocked (bit 1)
  [ours]: a move there makes no progress, and a border then looks like a wall, the same as in
  the ``"cell+neighbors"`` code, rather than like open ground.
- ``8, 9``: the target's direction, the signs of its row and column offsets, each in {-1, 0, 1}.
- ``10``: the Manhattan distance to the target, clipped to ``max_distance`` (the scenario-level
  ``feature_max_distance``, default `DEFAULT_MAX_DISTANCE`).

An agent at its target has direction (0, 0) and distance 0. The vectors are finite, so each has
an exact index (`FeatureLayout.index`, a mixed-radix code onto ``range(size)``) for the tabular
baselines, and the space is a Gymnasium ``MultiDiscrete`` (`FeatureLayout.space`). The low 8
bits of the index are the neighbour code of ``"cell+neighbors"``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline

if TYPE_CHECKING:
    from gymnasium.spaces import MultiDiscrete


class _Grid(Protocol):
    """What the feature helpers read of a `dcbrl.envs.grid.GridWorlds` (named structurally, so
    that this module, which the grid's observation calls, does not import the grid)."""

    scenario: Any
    pos: Any
    phase: Any
    targets: Any
    obstacles: Any

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]

#: Length of a feature vector: 8 obstacle bits, 2 direction signs, 1 clipped distance.
N_FEATURES = 11
#: Index of the first direction feature and of the distance feature in a vector.
DIRECTION = 8
DISTANCE = 10
#: Default clip of the Manhattan distance [ours]: beyond 8 moves the 3 x 3 view has nothing
#: more to tell apart, and a small clip lets one case cover every far cell in a direction.
DEFAULT_MAX_DISTANCE = 8

#: (row, column) offsets of the 8 neighbours, in bit order.
NEIGHBOUR_OFFSETS: tuple[tuple[int, int], ...] = tuple(
    (dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)
)
_DR = np.array([dr for dr, _ in NEIGHBOUR_OFFSETS], dtype=np.int64)
_DC = np.array([dc for _, dc in NEIGHBOUR_OFFSETS], dtype=np.int64)


@jit_inline
def _sign(x: int) -> int:
    if x > 0:
        return 1
    return -1 if x < 0 else 0


@jit
def encode_agent(
    p: int, target: int, obstacles: BoolArray, phase: int, height: int, width: int,
    max_distance: int, out: IntArray,
) -> None:
    """Write one agent's feature vector [D] into `out`: cell p, target cell, obstacles [P, S].
    Compiled apart and called (as `agent_code`): inlined, each call site of the world's observe
    made the training kernel larger (a sixth of its code was these two functions)."""
    r, c = p // width, p % width
    for k in range(8):
        nr, nc = r + _DR[k], c + _DC[k]
        inside = 0 <= nr < height and 0 <= nc < width
        out[k] = 1 if not inside or obstacles[phase, nr * width + nc] else 0
    dr, dc = target // width - r, target % width - c
    out[DIRECTION] = _sign(dr)
    out[DIRECTION + 1] = _sign(dc)
    out[DISTANCE] = min(abs(dr) + abs(dc), max_distance)


@jit
def agent_code(
    p: int, target: int, obstacles: BoolArray, phase: int, height: int, width: int,
    max_distance: int, radix: IntArray,
) -> int:
    """One agent's exact feature index, ``feature_index(encode_agent(...))`` without the vector:
    the grid's o^p with ``observation = "features"`` (`dcbrl.envs.grid.observe_world`)."""
    r, c = p // width, p % width
    code = 0
    for k in range(8):
        nr, nc = r + _DR[k], c + _DC[k]
        inside = 0 <= nr < height and 0 <= nc < width
        if not inside or obstacles[phase, nr * width + nc]:
            code += radix[k]
    dr, dc = target // width - r, target % width - c
    code += (_sign(dr) + 1) * radix[DIRECTION] + (_sign(dc) + 1) * radix[DIRECTION + 1]
    code += min(abs(dr) + abs(dc), max_distance) * radix[DISTANCE]
    return int(code)


@jit
def encode_world(
    pos: IntArray, targets: IntArray, obstacles: BoolArray, phase: int, height: int, width: int,
    max_distance: int, out: IntArray,
) -> None:
    """Write every agent's feature vector of one world into `out` [N, D].

    pos, targets [N] are cell indices (row * width + col), obstacles [P, S] the phases' masks
    (`GridWorlds.obstacles`) and phase the world's current phase.
    """
    for n in range(pos.shape[0]):
        encode_agent(pos[n], targets[n], obstacles, phase, height, width, max_distance, out[n])


@jit_inline
def feature_index(vec: IntArray, start: IntArray, radix: IntArray) -> int:
    """The exact index of a feature vector [D]: sum of (v_i - start_i) * radix_i."""
    code = 0
    for i in range(vec.shape[0]):
        code += (vec[i] - start[i]) * radix[i]
    return code


@jit_inline
def feature_decode(code: int, start: IntArray, nvec: IntArray, out: IntArray) -> None:
    """The feature vector [D] of an exact index (the inverse of `feature_index`), into `out`."""
    for i in range(nvec.shape[0]):
        out[i] = start[i] + code % nvec[i]
        code //= nvec[i]


@jit
def index_rows(vecs: IntArray, start: IntArray, radix: IntArray, out: IntArray) -> None:
    """`feature_index` of each row of vecs [M, D] into out [M]."""
    for m in range(vecs.shape[0]):
        out[m] = feature_index(vecs[m], start, radix)


@jit
def decode_rows(codes: IntArray, start: IntArray, nvec: IntArray, out: IntArray) -> None:
    """`feature_decode` of each code [M] into the rows of out [M, D]."""
    for m in range(codes.shape[0]):
        feature_decode(codes[m], start, nvec, out[m])


@dataclass(frozen=True)
class FeatureLayout:
    """The feature space of one grid: per-feature value ranges, the exact index and the space.

    ``nvec[i]`` values of feature i start at ``start[i]``; ``radix`` gives the mixed-radix index
    (feature 0 least significant), and ``size`` = prod(nvec) is the number of distinct vectors.
    """

    height: int
    width: int
    max_distance: int = DEFAULT_MAX_DISTANCE

    def __post_init__(self) -> None:
        if self.height < 1 or self.width < 1:
            raise ValueError(f"grid size must be positive, got {self.height} x {self.width}")
        if self.max_distance < 0:
            raise ValueError(f"feature_max_distance must be >= 0, got {self.max_distance}")

    @property
    def nvec(self) -> IntArray:
        return np.array([2] * 8 + [3, 3, self.max_distance + 1], dtype=np.int64)

    @property
    def start(self) -> IntArray:
        return np.array([0] * 8 + [-1, -1, 0], dtype=np.int64)

    @property
    def radix(self) -> IntArray:
        radix = np.ones(N_FEATURES, dtype=np.int64)
        radix[1:] = np.cumprod(self.nvec[:-1])
        return radix

    @property
    def size(self) -> int:
        """Number of distinct feature vectors: the rows of a Q-table over features."""
        return int(np.prod(self.nvec))

    @classmethod
    def of(cls, worlds: _Grid, max_distance: int = DEFAULT_MAX_DISTANCE) -> FeatureLayout:
        """The layout of a `GridWorlds`' grid."""
        return cls(worlds.scenario.height, worlds.scenario.width, max_distance)

    def space(self) -> MultiDiscrete:
        """The Gymnasium space of one agent's feature vector (the PettingZoo façade's; Gymnasium
        imported here, not by the training loop)."""
        from gymnasium.spaces import MultiDiscrete

        return MultiDiscrete(self.nvec, dtype=np.int64, start=self.start)

    def encode(self, pos: IntArray, targets: IntArray, obstacles: BoolArray, phase: int
               ) -> IntArray:
        """Feature vectors [N, D] of one world's agents at cells pos [N] (see `encode_world`)."""
        out = np.empty((pos.shape[0], N_FEATURES), dtype=np.int64)
        encode_world(np.ascontiguousarray(pos, dtype=np.int64),
                     np.ascontiguousarray(targets, dtype=np.int64), obstacles, int(phase),
                     self.height, self.width, self.max_distance, out)
        return out

    def index(self, vecs: IntArray) -> IntArray:
        """Exact indices [...] of feature vectors [..., D]."""
        flat = np.ascontiguousarray(vecs, dtype=np.int64).reshape(-1, N_FEATURES)
        out = np.empty(flat.shape[0], dtype=np.int64)
        index_rows(flat, self.start, self.radix, out)
        return out.reshape(np.shape(vecs)[:-1])

    def decode(self, codes: IntArray) -> IntArray:
        """Feature vectors [..., D] of exact indices [...] (the inverse of `index`)."""
        flat = np.ascontiguousarray(codes, dtype=np.int64).reshape(-1)
        if flat.size and (flat.min() < 0 or flat.max() >= self.size):
            raise ValueError(f"feature index out of range(0, {self.size})")
        out = np.empty((flat.shape[0], N_FEATURES), dtype=np.int64)
        decode_rows(flat, self.start, self.nvec, out)
        return out.reshape((*np.shape(codes), N_FEATURES))


def observe(worlds: _Grid, layout: FeatureLayout, pos: IntArray | None = None) -> IntArray:
    """Feature vectors [B, N, D] of every agent of B worlds (at `pos` [B, N], default their
    positions), each world in its own phase, towards each agent's own target cell."""
    p = worlds.pos if pos is None else pos
    phase = worlds.phase
    out = np.empty((*p.shape, N_FEATURES), dtype=np.int64)
    for w in range(p.shape[0]):
        encode_world(np.ascontiguousarray(p[w], dtype=np.int64), worlds.targets,
                     worlds.obstacles, int(phase[w]), layout.height, layout.width,
                     layout.max_distance, out[w])
    return out
