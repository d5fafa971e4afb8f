"""Watch a trained team play one episode: frames in the terminal, optionally an animated GIF.

The team is loaded from its file (`dcbrl.learners.io`), then plays greedily by default: epsilon
0 and, for DCBRL, the case base tried first at every step (p_cb = 1), falling back to Q. Without
`gif` no frame is kept; with it, only the agents' cells of each step are kept (not RGB images)
and the GIF is drawn at the end.
"""

from __future__ import annotations

import math
import sys
import time
from pathlib import Path
from typing import TextIO

import numpy as np
from numpy.typing import NDArray

from dcbrl.envs.pettingzoo_env import GridWorldParallelEnv
from dcbrl.envs.scenario import ScenarioError, load_scenario
from dcbrl.errors import InputError
from dcbrl.learners import make_learner
from dcbrl.learners.io import load_team
from dcbrl.limits import check_output_dir, check_path_text
from dcbrl.streams import world_generators

#: Longest pause between frames, seconds.
MAX_DELAY_S = 10.0
#: Most frames in a GIF; a longer episode is shown every k-th step (and its last), so that the
#: images Pillow holds stay bounded (a 64 x 64 grid is about 1 MB a frame).
MAX_GIF_FRAMES = 1000


def check_replay_args(gif: Path | None, delay: float) -> None:
    """Refuse, before the team is read, a GIF path that cannot be written and a bad delay."""
    if isinstance(delay, bool) or not isinstance(delay, int | float) or not math.isfinite(delay):
        raise InputError(f"--delay must be a finite number of seconds, got {delay!r}")
    if not 0 <= delay <= MAX_DELAY_S:
        raise InputError(f"--delay must be in 0..{MAX_DELAY_S:g} seconds, got {delay!r}")
    if gif is None:
        return
    check_path_text(gif, "--gif")
    if gif.suffix.lower() != ".gif":
        raise InputError(f"--gif {str(gif)!r}: the file name must end in .gif")
    folder = gif.parent
    if not folder.is_dir():
        raise InputError(f"--gif {str(gif)!r}: no folder {str(folder)!r} to write it into")
    check_output_dir(folder, "--gif folder")
    if gif.is_dir():
        raise InputError(f"--gif {str(gif)!r}: a directory, not a file name")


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
    check_replay_args(gif, delay)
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
    cells: list[list[int]] = [env.positions] if gif is not None else []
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
        if gif is not None:
            cells.append(env.positions)
        if delay > 0:
            time.sleep(delay)
    outcome = "success" if info.get("success") else (
        "failure (obstacle hit)" if info.get("failure") else "truncated")
    write(f"\x1b[2J\x1b[H{title}, step {steps}, team return {total:g}\n{env.render()}\n"
          f"{outcome} after {steps} steps, team return {total:g}\n")
    if gif is not None:
        _save_gif(env, cells, gif)
        write(f"saved {gif}\n")
    return {"outcome": outcome, "steps": steps, "team_return": total}


def _save_gif(env: GridWorldParallelEnv, cells: list[list[int]], gif: Path) -> None:
    """Draw each step's frame from the agents' cells (palette images, 1 byte a pixel) and save."""
    from PIL import Image

    def frame(positions: list[int]) -> Image.Image:
        env.core.pos[0] = positions
        rgb: NDArray[np.uint8] = env.rgb_frame()
        image = Image.fromarray(rgb)
        if big:  # small grids are drawn at twice the size
            image = image.resize((rgb.shape[1] * 2, rgb.shape[0] * 2), Image.Resampling.NEAREST)
        return image.quantize(colors=16, method=Image.Quantize.FASTOCTREE)

    step = -(-len(cells) // MAX_GIF_FRAMES)
    shown = cells[::step] + ([cells[-1]] if (len(cells) - 1) % step else [])
    big = env.scenario.width <= 32 and env.scenario.height <= 32
    images = [frame(p) for p in shown]
    try:
        images[0].save(gif, save_all=True, append_images=images[1:], duration=400, loop=0)
    except OSError as err:
        raise InputError(f"--gif {str(gif)!r}: cannot be written ({err.strerror or err})") from None
