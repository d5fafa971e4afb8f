"""Micro-timings of pieces of `run_world`'s step on the paper preset, each in a compiled loop.

pyinstrument cannot see inside the numba kernel; this times, in nopython loops of their own:

- the block draw of uniforms (``Generator.random((256, N, 4))``, as `run_world` draws them);
- `envs.grid.step_world` alone, with synthetic actions (cycling through the 4 moves), resetting
  the episode when it ends;
- `learners.independent.act_world` (epsilon-greedy on an all-zero Q-table, so every greedy pick
  is a 4-way random tie-break) followed by the same `step_world`.

Synthetic inputs, so these are orders of magnitude for comparison with the marginal ns per
agent-step of `overhead.py`, not a decomposition that adds up exactly.
Run on demand: ``.venv/bin/python benchmarks/micro_step.py``.
"""

from __future__ import annotations

import time
from typing import Any

import numba
import numpy as np

from dcbrl.envs.grid import GridWorlds, step_world
from dcbrl.envs.scenario import load_scenario
from dcbrl.learners import independent


@numba.njit
def draws(rng: Any, n: int, n_agents: int) -> float:
    s = 0.0
    for _ in range(n):
        u = rng.random((256, n_agents, 4))
        s += u[0, 0, 0]
    return s


@numba.njit
def steps_loop(n: int, do_act: bool, env: Any, state: Any, u: Any, q: Any, obs: Any) -> int:
    (next_cell, obstacles, targets, target_cells, team, collisions, ro, rt, rs, max_steps,
     starts) = env
    pos, at_target, claimed, t_ep, returns, steps, actions, rewards, acting, absorbing, hit = state
    ends = 0
    n_agents = pos.shape[0]
    arrived = np.zeros(n_agents, np.bool_)
    for i in range(n):
        for a in range(n_agents):
            acting[a] = not at_target[a]
        if do_act:
            independent.act_world(q, obs, u, 0.1, actions)
        for a in range(n_agents):
            actions[a] = (i + a) % 4
        s, f, tr = step_world(pos, at_target, claimed, t_ep, returns, steps, actions, 0,
                              next_cell, obstacles, targets, target_cells, team, collisions,
                              ro, rt, rs, max_steps, rewards, acting, absorbing, hit, arrived)
        if s or f or tr:
            pos[:] = starts
            at_target[:] = False
            claimed[:] = False
            t_ep[0] = 0
            ends += 1
    return ends


def main() -> None:
    sc = load_scenario("paper")
    g = GridWorlds(sc, 1)
    r = sc.rewards
    n_agents = sc.n_agents
    rng = np.random.default_rng(0)
    draws(rng, 1, n_agents)  # compile
    n = 20_000
    t0 = time.perf_counter()
    draws(rng, n, n_agents)
    dt = time.perf_counter() - t0
    print(f"uniform block draw: {dt / (n * 256 * n_agents) * 1e9:.1f} ns per agent-step "
          f"(4 uniforms)")
    env = (g.next_cell, g.obstacles, g.targets, g.target_cells, g.team, sc.options.collisions,
           float(r.obstacle), float(r.target), float(r.step), sc.max_steps, g.starts)

    def state() -> tuple[Any, ...]:
        z = np.zeros
        return (g.starts.copy(), z(n_agents, np.bool_), z(g.target_cells.shape[0], np.bool_),
                z(1, np.int64), z(n_agents), z(n_agents, np.int64), z(n_agents, np.int64),
                z(n_agents), z(n_agents, np.bool_), z(n_agents, np.bool_), z(n_agents, np.bool_))

    u = np.full((n_agents, 4), 0.5)
    q = np.zeros((n_agents, sc.n_observations, sc.n_actions))
    obs = np.zeros(n_agents, np.int64)
    for do_act, name in ((False, "step_world"), (True, "act_world + step_world")):
        steps_loop(10, do_act, env, state(), u, q, obs)  # compile
        n = 2_000_000
        t0 = time.perf_counter()
        ends = steps_loop(n, do_act, env, state(), u, q, obs)
        dt = time.perf_counter() - t0
        print(f"{name}: {dt / n * 1e9:.0f} ns per team step of {n_agents} agents = "
              f"{dt / (n_agents * n) * 1e9:.0f} ns per agent-step ({ends:,} episode ends)")


if __name__ == "__main__":
    main()
