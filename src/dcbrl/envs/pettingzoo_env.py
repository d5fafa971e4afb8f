"""The grid world as a PettingZoo ``ParallelEnv``: a façade over the batched core with B = 1.

The dynamics are those of `dcbrl.envs.grid.GridWorlds` (SPEC section 1); this module only maps
them onto the PettingZoo API so that any PettingZoo learner can use the environment (DESIGN.md).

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

import warnings
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv
from pettingzoo.utils.conversions import parallel_to_aec

from dcbrl import ENV_ID, register_envs
from dcbrl.envs.grid import GridWorlds, StepResult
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



def next_episode(options: dict[str, Any], phase_starts: list[int], started: bool, ended: bool,
                 current: int) -> int:
    """The episode a façade's reset starts: ``options["episode"]``, the first episode of
    ``options["phase"]``, else 0 at the first reset, the next after an ended episode, or the
    current one again (shared by the grid and rover façades)."""
    if "episode" in options:
        k = options["episode"]
        if isinstance(k, bool) or not isinstance(k, int | np.integer) or k < 0:
            raise ValueError(f"options['episode'] must be an integer >= 0, got {k!r}")
        return int(k)
    if "phase" in options:
        p, n = options["phase"], len(phase_starts)
        if isinstance(p, bool) or not isinstance(p, int | np.integer) or not 0 <= p < n:
            raise ValueError(f"options['phase'] must be an integer in 0..{n - 1}, got {p!r}")
        return phase_starts[int(p)]
    if not started:
        return 0
    return current + 1 if ended else current

class GridWorldParallelEnv(ParallelEnv):  # type: ignore[misc]  # pettingzoo ships no types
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
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported; "
                f"use one of {self.metadata['render_modes']} or None"
            )
        self.scenario = scenario if isinstance(scenario, Scenario) else load_scenario(scenario)
        self.render_mode = render_mode
        self.core = GridWorlds(self.scenario, n_worlds=1)
        self.possible_agents: list[str] = [f"agent_{i}" for i in range(self.scenario.n_agents)]
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        self.layout = self.scenario.feature_layout
        self.action_mask = bool(action_mask)
        self._observation_spaces = {a: self._space() for a in self.possible_agents}
        self._action_spaces = {
            a: spaces.Discrete(self.scenario.n_actions) for a in self.possible_agents
        }
        self.agents: list[str] = []
        self._started = False
        self._ended = False
        self.core.reset()

    # ---- spaces (the same object on every call, so that seeding them works) ---------------------
    def _space(self) -> spaces.Space[Any]:
        """One agent's observation space (module docstring): the code, or the feature vector,
        in a dict with the action mask when `action_mask` is on."""
        inner: spaces.Space[Any] = (
            spaces.Discrete(self.scenario.n_observations) if self.layout is None
            else self.layout.space()
        )
        if not self.action_mask:
            return inner
        return spaces.Dict({"observation": inner,
                            "action_mask": spaces.MultiBinary(self.scenario.n_actions)})

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        """Discrete(n_observations): the agent's cell index (with the neighbour code if enabled);
        MultiDiscrete with features; a Dict with the action mask (module docstring)."""
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        """Discrete(4) up, down, left, right (Discrete(5) with the scenario's "stay" option)."""
        return self._action_spaces[agent]

    # ---- episode state -----------------------------------------------------------------------
    @property
    def episode(self) -> int:
        """Index (0-based) of the current episode; it selects the obstacle phase."""
        return int(self.core.episode[0])

    @property
    def phase(self) -> int:
        """Obstacle phase (0-based) of the current episode."""
        return int(self.core.phase[0])

    @property
    def positions(self) -> list[int]:
        """Cell index of every agent, including those already at their target."""
        return [int(p) for p in self.core.pos[0]]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Obs], dict[str, dict[str, Any]]]:
        """Start an episode (the next one after an ended episode; see the module docstring)."""
        if seed is not None:
            for i, agent in enumerate(self.possible_agents):
                self._action_spaces[agent].seed(seed + i)
                self._observation_spaces[agent].seed(seed + i)
        episode = self._next_episode(options or {})
        self.core.episode[0] = episode
        self.core.reset_worlds(np.ones(1, dtype=bool), advance=False)
        self._started = True
        self._ended = False
        self.agents = self.possible_agents[:]
        obs = self._observations(self.core.observe()[0])
        observations = {a: obs[self._index[a]] for a in self.agents}
        infos = {a: {"episode": episode, "phase": self.phase} for a in self.agents}
        return observations, infos

    def _next_episode(self, options: dict[str, Any]) -> int:
        """The episode index a reset starts, from the options or the counter."""
        return next_episode(options, self.scenario.phase_starts, self._started, self._ended,
                            self.episode)

    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, Obs],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        """Move every live agent by its action; dicts are keyed by the agents live before the step.

        Every live agent needs an action; actions for agents no longer live are ignored.
        """
        if not self.agents:
            raise RuntimeError("step() called with no live agents: call reset() first")
        n_actions = self.scenario.n_actions
        acts = np.zeros((1, self.scenario.n_agents), dtype=np.int64)
        for agent in self.agents:
            if agent not in actions or actions[agent] is None:
                raise ValueError(f"no action for live agent {agent!r}")
            a = actions[agent]
            if isinstance(a, bool) or not isinstance(a, int | np.integer) or not 0 <= a < n_actions:
                raise ValueError(f"action for {agent!r} must be an integer in 0..{n_actions - 1}")
            acts[0, self._index[agent]] = int(a)
        res = self.core.step(acts)
        live = self.agents
        obs = self._observations(res.next_obs[0])
        observations, rewards, terminations, truncations, infos = {}, {}, {}, {}, {}
        for agent in live:
            i = self._index[agent]
            observations[agent] = obs[i]
            rewards[agent] = float(res.rewards[0, i])
            terminations[agent] = bool(res.absorbing[0, i])
            truncations[agent] = bool(res.truncated[0]) and not terminations[agent]
            infos[agent] = self._step_info(res, i)
        self._ended = bool(res.ended[0])
        self.agents = [
            a for a in live if not (terminations[a] or truncations[a]) and not self._ended
        ]
        return observations, rewards, terminations, truncations, infos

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

    def _step_info(self, res: StepResult, i: int) -> dict[str, Any]:
        """What a learner or a logger wants to know about agent i's step and the team's outcome."""
        return {
            "episode": self.episode,
            "phase": self.phase,
            "step": int(self.core.t[0]),
            "hit_obstacle": bool(res.hit[0, i]),
            "at_target": bool(self.core.at_target[0, i]),
            "return": float(self.core.returns[0, i]),
            "success": bool(res.success[0]),
            "failure": bool(res.failure[0]),
            "truncated": bool(res.truncated[0]),
        }

    # ---- rendering ---------------------------------------------------------------------------
    def render(self) -> str | NDArray[np.uint8] | None:
        """The current grid: printed (``human``, returns None), text (``ansi``) or an
        H x W x 3 uint8 image (``rgb_array``)."""
        if self.render_mode is None:
            warnings.warn("render() called with render_mode=None", stacklevel=2)
            return None
        if self.render_mode == "human":
            print(self.scenario.ascii(self.phase, self.positions) + "\n", flush=True)
            return None
        if self.render_mode == "ansi":
            return self.scenario.ascii(self.phase, self.positions)
        return self.rgb_frame()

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

    def close(self) -> None:
        """Nothing to release: rendering opens no window."""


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
