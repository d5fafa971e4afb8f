"""The grid world as a PettingZoo ``ParallelEnv``: a façade over the batched core with B = 1.

The dynamics are those of `dcbrl.envs.grid.GridWorlds` (SPEC section 1); this module only maps
them onto the PettingZoo API so that any PettingZoo learner can use the environment (DESIGN.md),
through the plumbing it shares with the rover façade (`dcbrl.envs.parallel_base.ParallelFacade`).

- Agents are ``agent_0 .. agent_{N-1}``; observations are 0-d ``np.int64`` arrays holding the
  cell code in ``Discrete(scenario.n_observations)`` (NumPy arrays, as PettingZoo's API test
  expects; ``int(obs)`` gives the code), actions ``Discrete(scenario.n_actions)``.
- When the scenario observes features (``[options] observation = "features"``, SPEC 6.5) an
  observation is instead the agent's feature vector, an ``np.int64`` array [11] in
  ``FeatureLayout.space()``, a ``MultiDiscrete`` (8 neighbour obstacle bits, the signs of the
  target's row and column offsets in -1..1, the clipped Manhattan distance; see
  `dcbrl.envs.features`). ``FeatureLayout.index`` of the vector is the core's o^p.
- ``action_mask=True`` (off by default) makes each observation a dict
  ``{"observation": obs, "action_mask": mask}`` as in PettingZoo's classic environments, with
  the space ``Dict(observation=..., action_mask=MultiBinary(n_actions))``: ``mask[a]`` is 0 for
  a move into an obstacle of the current phase, 1 otherwise (a move off the grid, a no-op, and
  "stay" are allowed). The mask is advice: the dynamics do not change, and a masked move still
  hits the obstacle.
- An agent that reaches its target is terminated and leaves ``self.agents`` (it takes no further
  actions, SPEC: "stays there"). When the episode ends (success, failure, truncation at the step
  cap) every remaining agent is terminated (success, failure) or truncated (step cap) and
  ``self.agents`` becomes empty.
- The obstacle phase follows an episode counter, as in the core: the first `reset` starts
  episode 0, and each `reset` after an ended episode starts the next one, so the phases change at
  the episodes the scenario configures. A `reset` in the middle of an episode restarts that same
  episode (the abandoned one is not counted). ``options={"episode": k}`` starts episode ``k``;
  ``options={"phase": p}`` starts the first episode of phase ``p`` (0-based). Other option keys
  are ignored.
- The environment has no randomness; ``reset(seed=s)`` seeds the agents' action and observation
  spaces (agent ``i`` with ``s + i``), so that ``action_space(agent).sample()`` is reproducible.

- Render modes: ``"human"`` prints the text grid to the terminal (as Gymnasium's toy-text
  environments do) and returns None, ``"ansi"`` returns that text, ``"rgb_array"`` an image.

``import dcbrl`` registers ``"dcbrl/GridWorld-v0"`` with PettingZoo's registry (see
`dcbrl.register_envs`); then ``pettingzoo.make("parallel", "dcbrl/GridWorld-v0",
scenario="paper")``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo.utils.conversions import parallel_to_aec

from dcbrl import ENV_ID, register_envs
from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.parallel_base import ParallelFacade
from dcbrl.envs.scenario import Scenario, load_scenario

__all__ = ["ENV_ID", "GridWorldParallelEnv", "env", "register_envs"]

#: An observation: a 0-d int64 array holding o^p (the cell code).
Obs = NDArray[np.int64]

#: Pixels per cell side in ``rgb_array`` renders.
CELL_PX = 16

_FREE = (235, 235, 235)
_GRID_LINE = (190, 190, 190)
_OBSTACLE = (60, 60, 60)
_TARGET = (80, 190, 90)
_AGENT_COLOURS = (
    (40, 110, 220),
    (220, 60, 50),
    (240, 170, 20),
    (150, 70, 200),
    (20, 180, 190),
    (200, 80, 160),
)


class GridWorldParallelEnv(ParallelFacade[Scenario, GridWorlds]):
    """The DCBRL dynamic grid world of one scenario for PettingZoo's parallel API."""

    metadata: ClassVar[dict[str, Any]] = {
        "name": "dcbrl_gridworld_v0",
        "render_modes": ["human", "ansi", "rgb_array"],
        "render_fps": 4,
        "is_parallelizable": True,
    }

    def __init__(
        self, scenario: str | Path | Scenario = "paper", render_mode: str | None = None,
        action_mask: bool = False,
    ) -> None:
        self.check_render_mode(render_mode)
        sc = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.layout = sc.feature_layout
        self.action_mask = bool(action_mask)
        super().__init__(sc, GridWorlds(sc, n_worlds=1), render_mode, "agent", sc.n_actions)

    def _observation_space(self) -> spaces.Space[Any]:
        """Discrete(n_observations), the cell code (with the neighbour code if enabled), or
        the feature vector's MultiDiscrete; in a Dict with the action mask when `action_mask`
        is on (module docstring). Actions are Discrete(4), or 5 with the "stay" option."""
        inner: spaces.Space[Any] = (
            spaces.Discrete(self.scenario.n_observations) if self.layout is None
            else self.layout.space()
        )
        if not self.action_mask:
            return inner
        return spaces.Dict({"observation": inner,
                            "action_mask": spaces.MultiBinary(self.scenario.n_actions)})

    @property
    def positions(self) -> list[int]:
        """Cell index of every agent, including those already at their target."""
        return [int(p) for p in self.core.pos[0]]

    def _observations(self, codes: NDArray[np.int64]) -> list[Any]:
        """Each agent's observation from the core's o^p codes [N] (module docstring)."""
        if self.layout is None:
            obs: list[Any] = [np.array(c, dtype=np.int64) for c in codes]
        else:
            obs = list(self.layout.decode(codes))
        if not self.action_mask:
            return obs
        masks = self.action_masks()
        return [{"observation": o, "action_mask": m} for o, m in zip(obs, masks, strict=True)]

    def action_masks(self) -> NDArray[np.int8]:
        """[N, n_actions] 1 where agent i's move a does not enter an obstacle of this phase."""
        nxt = self.core.next_cell[self.core.pos[0]]  # [N, A]
        mask: NDArray[np.int8] = (~self.core.obstacles[self.phase][nxt]).astype(np.int8)
        return mask

    # ---- rendering ---------------------------------------------------------------------------
    def ansi_frame(self) -> str:
        """The text grid of the current phase with the agents (`Scenario.ascii`)."""
        return self.scenario.ascii(self.phase, self.positions)

    def rgb_frame(self) -> NDArray[np.uint8]:
        """An image of the grid, CELL_PX pixels per cell: obstacles dark, target green, agents."""
        sc, px = self.scenario, CELL_PX
        img = np.empty((sc.height * px, sc.width * px, 3), dtype=np.uint8)
        img[:] = _FREE
        for obstacle in np.flatnonzero(self.core.obstacles[self.phase]):
            _fill(img, int(obstacle), sc.width, _OBSTACLE, 0)
        for a in sc.agents:
            _fill(img, sc.index(a.target), sc.width, _TARGET, 0)
        img[::px, :] = _GRID_LINE
        img[:, ::px] = _GRID_LINE
        by_cell: dict[int, list[int]] = {}
        for i, cell in enumerate(self.positions):
            by_cell.setdefault(cell, []).append(i)
        for cell, agents in by_cell.items():
            r, c = divmod(cell, sc.width)
            lo, hi = 3, px - 3  # agents are inset squares, split into strips when they share
            edges = np.linspace(lo, hi, len(agents) + 1).round().astype(int)
            for k, i in enumerate(agents):
                colour = _AGENT_COLOURS[i % len(_AGENT_COLOURS)]
                img[r * px + lo : r * px + hi, c * px + edges[k] : c * px + edges[k + 1]] = colour
        return img


def _fill(
    img: NDArray[np.uint8], cell: int, width: int, colour: tuple[int, int, int], inset: int
) -> None:
    """Paint one cell (less `inset` pixels on each side) in `colour`."""
    r, c = divmod(cell, width)
    px = CELL_PX
    img[r * px + inset : (r + 1) * px - inset, c * px + inset : (c + 1) * px - inset] = colour


def env(**kwargs: Any) -> Any:
    """The AEC version (PettingZoo's ``parallel_to_aec`` over `GridWorldParallelEnv`)."""
    return parallel_to_aec(GridWorldParallelEnv(**kwargs))
