"""Tile coding of a PettingZoo ``ParallelEnv``'s Box observations into Discrete ones.

The tabular learners (`dcbrl.learners`) keep one Q-table row (and, for DCBRL, one case-base
slot) per observation, so they need Discrete observations; `TileCodingWrapper` gives them one
from any env whose observations are ``gymnasium.spaces.Box`` vectors, through the rover's
`dcbrl.envs.rover.tiles.TileCoder` (Sutton and Barto 2018, section 9.5.4):

- **dims** (which components of o^p are coded): all by default; a sequence for every agent, or a
  mapping agent -> sequence when the agents should code different components (e.g. each agent
  of ``simple_spread`` its own landmark) [ours].
- **tiles** per coded component: 8 by default [ours: a small table, 8^D rows for D components];
  one int for every component or one per component.
- **n_tilings**: 1 by default [ours]. With one tiling the Discrete observation is the tile index,
  ``Discrete(prod(tiles))``, the grid spanning exactly ``[low, high]``.
- **several tilings** (T > 1, each shifted by the asymmetric offsets of `TileCoder`)
  [lit: Sutton & Barto, tile coding]: a linear learner would sum the T tiles' weights; a tabular
  learner reads one row, so ``combine`` says which:
  ``"joint"`` (default) the cell of the overlay of all T tilings, numbered exactly without
  hashing — along component d the tilings' indices sum to ``s_d`` in ``0..T * tiles_d``, which
  changes at every edge of any tiling, and the row is the mixed-radix code of ``(s_d)``, in
  ``Discrete(prod(T * tiles_d + 1))`` [ours]. That is a grid about T times finer per component:
  several tilings refine the partition, they do not give a tabular learner tile coding's
  generalisation across neighbouring tiles. ``"first"``: the tile of tiling 0 alone
  (``Discrete(prod(tiles_d + 1))``, the other tilings ignored).
- **bounds**: the Box's ``low``/``high`` on the coded components, or ``low``/``high`` given here
  (required where the Box is unbounded, e.g. mpe2's ``Box(-inf, inf)``); values outside are
  clipped in, as `TileCoder` does.

Actions, rewards, terminations, truncations, infos, agents, ``render`` and ``close`` pass through
unchanged; action spaces are the env's own (Discrete for the learners, but any passes).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray
from pettingzoo import ParallelEnv

from dcbrl.envs.parallel_base import ParallelStep
from dcbrl.envs.rover.tiles import TileCoder

#: Default tiles per coded component [ours].
DEFAULT_TILES = 8
#: Default number of tilings [ours]: one, the tile index is the Q-table row.
DEFAULT_TILINGS = 1
Combine = Literal["joint", "first"]


class TileCodingWrapper(ParallelEnv):  # type: ignore[misc]  # pettingzoo ships no types
    """Each agent's Box observation becomes ``Discrete`` (its tile row); the rest passes through.

    See the module docstring for ``dims``, ``tiles``, ``n_tilings``, ``combine``, ``low`` and
    ``high``; ``low``/``high`` are full-length vectors (one value per Box component; only the
    coded components are read), or a scalar applied to every component.
    """

    def __init__(
        self,
        env: ParallelEnv,
        *,
        tiles: int | Sequence[int] = DEFAULT_TILES,
        n_tilings: int = DEFAULT_TILINGS,
        dims: Sequence[int] | Mapping[str, Sequence[int]] | None = None,
        low: ArrayLike | None = None,
        high: ArrayLike | None = None,
        combine: Combine = "joint",
    ) -> None:
        if combine not in ("joint", "first"):
            raise ValueError(f"combine must be 'joint' or 'first', got {combine!r}")
        if isinstance(n_tilings, bool) or not isinstance(n_tilings, int) or n_tilings < 1:
            raise ValueError(f"n_tilings must be an integer >= 1, got {n_tilings!r}")
        self.env = env
        self.combine: Combine = combine
        self.possible_agents: list[str] = list(env.possible_agents)
        self.metadata: dict[str, Any] = dict(getattr(env, "metadata", {}))
        self.render_mode = getattr(env, "render_mode", None)
        self.coders: dict[str, TileCoder] = {}
        self._observation_spaces: dict[str, spaces.Discrete] = {}
        for agent in self.possible_agents:
            box = env.observation_space(agent)
            if not isinstance(box, spaces.Box) or len(box.shape) != 1:
                raise ValueError(
                    f"agent {agent!r}: observation space {box} is not a 1-D gymnasium Box"
                )
            agent_dims = _agent_dims(dims, agent, box.shape[0])
            lo = _bounds(low, box.low, box.shape[0], "low")
            hi = _bounds(high, box.high, box.shape[0], "high")
            bad = [d for d in agent_dims if not (np.isfinite(lo[d]) and np.isfinite(hi[d]))]
            if bad:
                raise ValueError(
                    f"agent {agent!r}: components {bad} are unbounded in {box}; "
                    "pass finite low= and high= for the coded components"
                )
            counts = _tiles(tiles, len(agent_dims))
            coder = TileCoder(lo, hi, tiles=counts, n_tilings=n_tilings, dims=agent_dims)
            self.coders[agent] = coder
            self._observation_spaces[agent] = spaces.Discrete(self._rows(coder))

    # ---- the coding ------------------------------------------------------------------------
    def _rows(self, coder: TileCoder) -> int:
        if coder.n_tilings == 1 or self.combine == "first":
            return int(coder.tiles_per_tiling)
        return int(np.prod(coder.n_tilings * (coder.per_dim - 1) + 1))

    def code(self, agent: str, obs: ArrayLike) -> int:
        """The Discrete observation (table row) of `agent`'s Box observation `obs`."""
        coder = self.coders[agent]
        idx = coder.indices(np.asarray(obs, dtype=np.float64))
        if coder.n_tilings == 1 or self.combine == "first":
            return int(idx[0])
        # per tiling and component: the tile i[j, d] (mixed radix within the tiling)
        within = idx - np.arange(coder.n_tilings) * coder.tiles_per_tiling
        per = (within[:, None] // coder.strides[None, :]) % coder.per_dim[None, :]
        s = per.sum(axis=0)  # [D] in 0..T * (per_dim - 1): the overlay's cell along d
        radix = coder.n_tilings * (coder.per_dim - 1) + 1
        row = 0
        for d in range(s.size):
            row = row * int(radix[d]) + int(s[d])
        return row

    def _code_all(self, obs: Mapping[str, Any]) -> dict[str, np.int64]:
        return {a: np.int64(self.code(a, o)) for a, o in obs.items() if a in self.coders}

    # ---- the ParallelEnv API ---------------------------------------------------------------
    @property
    def agents(self) -> list[str]:
        """The wrapped env's live agents."""
        return list(self.env.agents)

    @property
    def unwrapped(self) -> ParallelEnv:
        """The innermost env."""
        return self.env.unwrapped

    def observation_space(self, agent: str) -> spaces.Discrete:
        """``Discrete(rows)``: the tile row of the agent's Box observation."""
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Space[Any]:
        """The wrapped env's action space, unchanged."""
        space: spaces.Space[Any] = self.env.action_space(agent)
        return space

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, np.int64], dict[str, dict[str, Any]]]:
        """The wrapped env's reset; observations tile-coded. A seed also seeds the new spaces."""
        obs, infos = self.env.reset(seed=seed, options=options)
        if seed is not None:
            for i, agent in enumerate(self.possible_agents):
                self._observation_spaces[agent].seed(seed + i)
        return self._code_all(obs), infos

    def step(self, actions: dict[str, Any]) -> ParallelStep:
        """The wrapped env's step; observations tile-coded."""
        obs, rewards, terms, truncs, infos = self.env.step(actions)
        return self._code_all(obs), rewards, terms, truncs, infos

    def render(self) -> Any:
        """The wrapped env's render."""
        return self.env.render()

    def close(self) -> None:
        """The wrapped env's close."""
        self.env.close()

    def state(self) -> NDArray[Any]:
        """The wrapped env's global state, where it has one."""
        return np.asarray(self.env.state())


def _agent_dims(
    dims: Sequence[int] | Mapping[str, Sequence[int]] | None, agent: str, size: int
) -> tuple[int, ...]:
    """The coded components of `agent`'s observation (all when `dims` is None)."""
    if dims is None:
        return tuple(range(size))
    if isinstance(dims, Mapping):
        if agent not in dims:
            raise ValueError(f"dims maps no components for agent {agent!r}")
        chosen = dims[agent]
    else:
        chosen = dims
    out = tuple(int(d) for d in chosen)
    if not out or any(not 0 <= d < size for d in out) or len(set(out)) != len(out):
        raise ValueError(
            f"agent {agent!r}: dims {list(chosen)} must be distinct indices in 0..{size - 1}"
        )
    return out


def _bounds(given: ArrayLike | None, box: NDArray[Any], size: int, name: str) -> NDArray[Any]:
    """The bound vector: `given` (a scalar or `size` values) or the Box's own."""
    if given is None:
        return np.asarray(box, dtype=np.float64)
    out = np.broadcast_to(np.asarray(given, dtype=np.float64), (size,)).copy() if np.ndim(
        given
    ) == 0 else np.asarray(given, dtype=np.float64)
    if out.shape != (size,):
        raise ValueError(f"{name} must be a scalar or {size} values, got shape {out.shape}")
    return out


def _tiles(tiles: int | Sequence[int], n: int) -> tuple[int, ...]:
    """One tile count per coded component, each an integer >= 1."""
    counts = (tiles,) * n if isinstance(tiles, int) else tuple(tiles)
    if len(counts) != n or any(isinstance(t, bool) or int(t) != t or t < 1 for t in counts):
        raise ValueError(f"tiles must be an integer >= 1 or {n} of them, got {tiles!r}")
    return tuple(int(t) for t in counts)
