"""What the grid and rover PettingZoo façades share: one batched core with B = 1 behind the
parallel API (agent names, seeded spaces, the episode counter, step's bookkeeping and infos).

A façade (`dcbrl.envs.pettingzoo_env`, `dcbrl.envs.rover.pettingzoo_env`) adds its spaces, how
the core's observations become the agents', and its frames; the rules are in their docstrings.
"""

from __future__ import annotations

import warnings
from typing import TYPE_CHECKING, Any, ClassVar, Generic, TypeVar

import numpy as np
from gymnasium import spaces
from numpy.typing import NDArray
from pettingzoo import ParallelEnv

if TYPE_CHECKING:
    from collections.abc import Sequence

    from dcbrl.envs.grid import GridWorlds, StepResult
    from dcbrl.envs.rover.dynamics import RoverStepResult, RoverWorlds
    from dcbrl.envs.rover.scenario import RoverScenario
    from dcbrl.envs.scenario import Scenario

#: What a PettingZoo ``ParallelEnv.step`` returns, by agent: observations, rewards,
#: terminations, truncations, infos.
ParallelStep = tuple[dict[str, Any], dict[str, float], dict[str, bool], dict[str, bool],
                     dict[str, dict[str, Any]]]

#: The façade's scenario and core types (grid or rover).
ScenarioT = TypeVar("ScenarioT", bound="Scenario | RoverScenario")
CoreT = TypeVar("CoreT", bound="GridWorlds | RoverWorlds")


def next_episode(options: dict[str, Any], phase_starts: list[int], started: bool, ended: bool,
                 current: int) -> int:
    """The episode a façade's reset starts: ``options["episode"]``, the first episode of
    ``options["phase"]``, else 0 at the first reset, the next after an ended episode, or the
    current one again."""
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


class ParallelFacade(ParallelEnv, Generic[ScenarioT, CoreT]):  # type: ignore[misc]  # untyped
    """A PettingZoo ``ParallelEnv`` over one world of a batched core; subclasses give the
    spaces, the observation mapping and the frames."""

    metadata: ClassVar[dict[str, Any]]
    #: Whether ``render_mode="human"`` prints a frame after every reset and step by itself.
    render_each_step: ClassVar[bool] = False

    @classmethod
    def check_render_mode(cls, render_mode: str | None) -> None:
        """Refuse a render mode the class does not list (before a scenario is even loaded)."""
        if render_mode is not None and render_mode not in cls.metadata["render_modes"]:
            raise ValueError(
                f"render_mode {render_mode!r} is not supported; "
                f"use one of {cls.metadata['render_modes']} or None"
            )

    def __init__(
        self, scenario: ScenarioT, core: CoreT, render_mode: str | None, prefix: str,
        n_actions: int,
    ) -> None:
        """Agents ``<prefix>_0 .. <prefix>_{N-1}``, each with its own observation space
        (`_observation_space`) and ``Discrete(n_actions)``; the core is reset once. A subclass
        calls `check_render_mode` first, before it loads its scenario."""
        self.scenario = scenario
        self.render_mode = render_mode
        self.core = core
        self.possible_agents: list[str] = [f"{prefix}_{i}" for i in range(scenario.n_agents)]
        self._index = {name: i for i, name in enumerate(self.possible_agents)}
        self._n_actions = n_actions
        self._observation_spaces = {a: self._observation_space() for a in self.possible_agents}
        self._action_spaces = {a: spaces.Discrete(n_actions) for a in self.possible_agents}
        self.agents: list[str] = []
        self._started = False
        self._ended = False
        self.core.reset()

    # ---- what a façade supplies ----------------------------------------------------------------
    def _observation_space(self) -> spaces.Space[Any]:
        """A new observation space for one agent."""
        raise NotImplementedError

    def _observations(self, raw: NDArray[Any]) -> Sequence[Any] | NDArray[Any]:
        """Each agent's observation (indexed by agent) from the core's observations [N, ...]."""
        raise NotImplementedError

    def ansi_frame(self) -> str:
        """The current world as text (``ansi``; ``human`` prints it)."""
        raise NotImplementedError

    def rgb_frame(self) -> NDArray[np.uint8]:
        """The current world as an H x W x 3 uint8 image (``rgb_array``)."""
        raise NotImplementedError

    # ---- spaces (the same object on every call, so that seeding them works) ---------------------
    def observation_space(self, agent: str) -> spaces.Space[Any]:
        return self._observation_spaces[agent]

    def action_space(self, agent: str) -> spaces.Discrete:
        return self._action_spaces[agent]

    # ---- episode state -----------------------------------------------------------------------
    @property
    def episode(self) -> int:
        """Index (0-based) of the current episode; it selects the phase."""
        return int(self.core.episode[0])

    @property
    def phase(self) -> int:
        """Phase (0-based) of the current episode."""
        return int(self.core.phase[0])

    def _seed(self, seed: int) -> None:
        """Seed agent i's action and observation spaces with ``seed + i``."""
        for i, agent in enumerate(self.possible_agents):
            self._action_spaces[agent].seed(seed + i)
            self._observation_spaces[agent].seed(seed + i)

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        """Start an episode (the next one after an ended episode; see the façade's docstring)."""
        if seed is not None:
            self._seed(seed)
        episode = self._next_episode(options or {})
        self.core.episode[0] = episode
        self.core.reset_worlds(np.ones(1, dtype=bool), advance=False)
        self._started = True
        self._ended = False
        self.agents = self.possible_agents[:]
        obs = self._observations(self.core.observe()[0])
        observations = {a: obs[self._index[a]] for a in self.agents}
        infos = {a: {"episode": episode, "phase": self.phase} for a in self.agents}
        if self.render_each_step and self.render_mode == "human":
            self.render()
        return observations, infos

    def _next_episode(self, options: dict[str, Any]) -> int:
        """The episode index a reset starts, from the options or the counter."""
        return next_episode(options, self.scenario.phase_starts, self._started, self._ended,
                            self.episode)

    def step(self, actions: dict[str, Any]) -> ParallelStep:
        """Move every live agent by its action; dicts are keyed by the agents live before the step.

        Every live agent needs an action; actions for agents no longer live are ignored.
        """
        if not self.agents:
            raise RuntimeError("step() called with no live agents: call reset() first")
        n_actions = self._n_actions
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
        if self.render_each_step and self.render_mode == "human":
            self.render()
        return observations, rewards, terminations, truncations, infos

    def _step_info(self, res: StepResult | RoverStepResult, i: int) -> dict[str, Any]:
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
        """The current world: printed (``human``, returns None), text (``ansi``) or an
        H x W x 3 uint8 image (``rgb_array``)."""
        if self.render_mode is None:
            warnings.warn("render() called with render_mode=None", stacklevel=2)
            return None
        if self.render_mode == "rgb_array":
            return self.rgb_frame()
        frame = self.ansi_frame()
        if self.render_mode == "human":
            print(frame + "\n", flush=True)
            return None
        return frame

    def close(self) -> None:
        """Nothing to release: rendering opens no window."""
