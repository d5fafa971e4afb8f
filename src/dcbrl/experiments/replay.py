"""Watch a trained team play one episode: frames in the terminal, optionally an animated GIF.

The team is loaded from its file (`dcbrl.learners.io`), then plays greedily by default: epsilon
0 and, for DCBRL, the case base tried first at every step (p_cb = 1), falling back to Q.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from dcbrl.envs.pettingzoo_env import GridWorldParallelEnv
from dcbrl.envs.scenario import ScenarioError, load_scenario
from dcbrl.learners import make_learner
from dcbrl.learners.io import load_team
from dcbrl.streams import world_generators


def replay(
    team_file: Path,
    phase: int | None = None,
    gif: Path | None = None,
    delay: float = 0.3,
    greedy: bool = True,
    scenario: str | None = None,
    out: TextIO = sys.stdout,
) -> dict[str, object]:
    """Play one episode of phase `phase` (1-based; default the last); returns its outcome."""
    team = load_team(team_file)
    sc = team.scenario if scenario is None else load_scenario(scenario)
    if (sc.n_agents, sc.n_observations, sc.n_actions) != (
        team.scenario.n_agents, team.scenario.n_observations, team.scenario.n_actions
    ):
        raise ScenarioError(f"{scenario}: not the same agents, grid and actions as the team's")
    n_phases = len(sc.phases)
    p = n_phases if phase is None else phase
    if not 1 <= p <= n_phases:
        raise ScenarioError(f"--phase {p}: the scenario has phases 1..{n_phases}")
    params = team.params
    if greedy:
        update = {"epsilon": 0.0} | ({"p_cb": 1.0} if team.algorithm == "dcbrl" else {})
        params = params.model_copy(update=update)
    learner = make_learner(team.algorithm, params, sc.n_agents, sc.n_observations, sc.n_actions,
                           world_generators([int(team.meta.get("seed") or 0)], "learner"))
    learner.load_state(team.learner.state())
    env = GridWorldParallelEnv(sc, render_mode="ansi")
    env.reset(options={"phase": p - 1})
    frames: list[NDArray[np.uint8]] = [env.rgb_frame()]
    write = out.write
    title = f"{team.algorithm} (seed {team.meta.get('seed')}) on {sc.name}, phase {p}"
    total, steps = 0.0, 0
    info: dict[str, object] = {}
    while env.agents:
        write(f"\x1b[2J\x1b[H{title}, step {steps}, team return {total:g}\n{env.render()}\n")
        obs = env.core.observe()
        acting = ~env.core.at_target
        actions = learner.act(obs, acting)[0]
        _, rewards, _, _, infos = env.step(
            {a: int(actions[env.possible_agents.index(a)]) for a in env.agents}
        )
        total += sum(rewards.values())
        steps += 1
        info = next(iter(infos.values()), info)
        frames.append(env.rgb_frame())
        if delay > 0:
            time.sleep(delay)
    outcome = "success" if info.get("success") else (
        "failure (obstacle hit)" if info.get("failure") else "truncated")
    write(f"\x1b[2J\x1b[H{title}, step {steps}, team return {total:g}\n{env.render()}\n"
          f"{outcome} after {steps} steps, team return {total:g}\n")
    if gif is not None:
        from PIL import Image

        big = Image.Resampling.NEAREST
        images = [Image.fromarray(f).resize((f.shape[1] * 2, f.shape[0] * 2), big) for f in frames]
        images[0].save(gif, save_all=True, append_images=images[1:], duration=400, loop=0)
        write(f"saved {gif}\n")
    return {"outcome": outcome, "steps": steps, "team_return": total}
