"""Adapters from other multi-agent APIs to a PettingZoo ``ParallelEnv`` (for the PettingZoo driver).

`GymnasiumTeamEnv` wraps a Gymnasium env that steps a whole team at once, the convention of
``lbforaging`` (and other Gymnasium multi-agent envs): the observation and action spaces are
``gymnasium.spaces.Tuple`` with one entry per agent, ``step`` takes a tuple of actions and returns
a tuple of observations, a sequence of rewards, and one ``terminated`` / ``truncated`` pair for
the team. The adapter names the agents ``{prefix}_0 .. {prefix}_{N-1}`` and maps:

- observations, rewards: entry i to agent i; the spaces are the Tuple's entries (same objects);
- the episode's end: every agent ends at once, when the env says terminated or truncated;
- **success** (what the driver reads, ``info["success"]``): with ``success=None`` there is none, and
  terminated / truncated pass through as the env says. With ``success(env) -> bool`` (called on the
  unwrapped env when the episode ends) every agent's final info carries ``"success"``, and the
  end is reported as a *termination* when it is a success and a *truncation* otherwise [ours]:
  an env that ends a failed episode only by its step cap (``lbforaging`` says ``terminated`` for
  both) then gets the driver's bootstrap right (no absorbing state at the cap).

`lbforaging_env` builds ``lbforaging``'s registered envs this way, success meaning every food
collected (the field is empty) before the step cap.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, ClassVar

import gymnasium
from gymnasium import spaces
from pettingzoo import ParallelEnv

from dcbrl.envs.parallel_base import ParallelStep

SuccessFn = Callable[[Any], bool]


class GymnasiumTeamEnv(ParallelEnv):  # type: ignore[misc]  # pettingzoo ships no types
    """A team-stepping Gymnasium env (Tuple spaces, a reward per agent) as a ``ParallelEnv``."""

    metadata: ClassVar[dict[str, Any]] = {"name": "gymnasium_team", "is_parallelizable": True}

    def __init__(
        self, env: gymnasium.Env[Any, Any], *, prefix: str = "agent",
        success: SuccessFn | None = None,
    ) -> None:
        obs_space, act_space = env.observation_space, env.action_space
        if not isinstance(obs_space, spaces.Tuple) or not isinstance(act_space, spaces.Tuple):
            raise ValueError(
                "the env's observation and action spaces must be gymnasium.spaces.Tuple "
                f"(one entry per agent), got {obs_space} and {act_space}"
            )
        if len(obs_space.spaces) != len(act_space.spaces) or not obs_space.spaces:
            raise ValueError(
                f"the Tuple spaces must have one entry per agent each; got "
                f"{len(obs_space.spaces)} observation and {len(act_space.spaces)} action spaces"
            )
        self.env = env
        self.success = success
        self.render_mode = getattr(env, "render_mode", None)
        self.possible_agents: list[str] = [f"{prefix}_{i}" for i in range(len(obs_space.spaces))]
        self._obs = dict(zip(self.possible_agents, obs_space.spaces, strict=True))
        self._act = dict(zip(self.possible_agents, act_space.spaces, strict=True))
        self.agents: list[str] = []

    def observation_space(self, agent: str) -> spaces.Space[Any]:
        """Agent i's entry of the env's observation Tuple."""
        return self._obs[agent]

    def action_space(self, agent: str) -> spaces.Space[Any]:
        """Agent i's entry of the env's action Tuple."""
        return self._act[agent]

    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, Any], dict[str, dict[str, Any]]]:
        """The env's reset; a seed also seeds agent i's spaces with ``seed + i``."""
        obs, info = self.env.reset(seed=seed, options=options)
        if seed is not None:
            for i, agent in enumerate(self.possible_agents):
                self._obs[agent].seed(seed + i)
                self._act[agent].seed(seed + i)
        self.agents = self.possible_agents[:]
        return self._split(obs), {a: dict(info) for a in self.agents}

    def step(self, actions: dict[str, Any]) -> ParallelStep:
        """One team step: every live agent needs an action (the env steps them all at once)."""
        if not self.agents:
            raise RuntimeError("step() called with no live agents: call reset() first")
        missing = [a for a in self.agents if a not in actions]
        if missing:
            raise ValueError(f"no action for live agents {missing}")
        obs, team_rewards, terminated, truncated, info = self.env.step(
            tuple(actions[a] for a in self.possible_agents)
        )
        rewards: Any = team_rewards  # a sequence, one per agent (typed a float by Gymnasium)
        if len(rewards) != len(self.possible_agents):
            raise ValueError(f"the env returned {len(rewards)} rewards for "
                             f"{len(self.possible_agents)} agents")
        live = self.agents
        ended = bool(terminated) or bool(truncated)
        infos = {a: dict(info) for a in live}
        term, trunc = bool(terminated), bool(truncated) and not bool(terminated)
        if ended and self.success is not None:
            won = bool(self.success(self.env.unwrapped))
            term, trunc = won, not won
            for a in live:
                infos[a]["success"] = won
        self.agents = [] if ended else live[:]
        return (
            self._split(obs),
            {a: float(rewards[i]) for i, a in enumerate(self.possible_agents) if a in live},
            dict.fromkeys(live, term),
            dict.fromkeys(live, trunc),
            infos,
        )

    def _split(self, obs: Any) -> dict[str, Any]:
        return dict(zip(self.possible_agents, obs, strict=True))

    def render(self) -> Any:
        """The env's render."""
        return self.env.render()

    def close(self) -> None:
        """The env's close."""
        self.env.close()


def lbforaging_env(env_id: str = "Foraging-8x8-2p-1f-v3", **kwargs: Any) -> GymnasiumTeamEnv:
    """An ``lbforaging`` env (needs the ``lbforaging`` extra) as a ``ParallelEnv``: agents
    ``agent_0 ..``, success = every food collected before the step cap (the field is empty)."""
    import lbforaging  # noqa: F401  # registers the Foraging-* ids with Gymnasium

    env = gymnasium.make(env_id, disable_env_checker=True, **kwargs)
    return GymnasiumTeamEnv(env, success=lambda e: int(e.field.sum()) == 0)
