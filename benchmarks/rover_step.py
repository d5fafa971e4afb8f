"""Throughput of the rover world's compiled step against the grid world's, in one run.

Agent-steps per second (one acting rover or agent taking one step), random actions, B = 30
worlds, automatic reset of ended episodes; the rover on ``rover-crater`` (8 rovers), the grid on
``mars-crater`` (its 8-agent counterpart). Two levels:

- kernel: a nopython loop over steps and worlds calling each world's compiled ``step_world``
  (`dcbrl.envs.rover.dynamics.step_world`, then ``observe_world`` for o^p, as a training kernel
  would; `dcbrl.envs.grid.step_world`, whose o^p is the cell itself), actions and slip noise
  drawn inside the loop from a NumPy Generator (numba's draws equal NumPy's);
- API: `RoverWorlds.step` and `GridWorlds.step` from Python (the façades' path).

Run on demand: ``PYTHONPATH=src .venv/bin/python benchmarks/rover_step.py [--steps N]``.
The machine is usually shared: compare the ratios within one run.
"""

from __future__ import annotations

import argparse
import time
from typing import Any

import numba
import numpy as np

from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.grid import step_world as grid_step
from dcbrl.envs.rover.dynamics import HEADINGS, OBS_DIM, RoverWorlds, observe_world
from dcbrl.envs.rover.dynamics import step_world as rover_step
from dcbrl.envs.rover.scenario import load_rover_scenario
from dcbrl.envs.scenario import load_scenario

B = 30


@numba.njit
def rover_loop(n_steps: int, rng: Any, observe: bool, env: Any, w: Any) -> int:
    (targets, craters, storm, storm_count, width, height, stride, slip, rc, rt, rs, max_steps,
     starts, sensor_range) = env
    pos, at_target, t, returns, steps, rewards, acting, absorbing, hit = w
    n_worlds, n = at_target.shape
    obs = np.empty((n, OBS_DIM))
    total = 0
    for _ in range(n_steps):
        for b in range(n_worlds):
            acts = rng.integers(0, 8, n)
            noise = rng.standard_normal((n, 2))
            s, f, tr = rover_step(pos[b], at_target[b], t[b : b + 1], returns[b], steps[b], acts,
                                  noise, 0, HEADINGS, targets, craters, storm, storm_count,
                                  width, height, stride, slip, rc, rt, rs, max_steps, rewards[b],
                                  acting[b], absorbing[b], hit[b])
            total += acting[b].sum()
            if observe:
                observe_world(pos[b], 0, HEADINGS, targets, craters, storm, storm_count,
                              width, height, sensor_range, obs)
            if s or f or tr:
                pos[b] = starts
                at_target[b] = False
                t[b] = 0
    return total


@numba.njit
def grid_loop(n_steps: int, rng: Any, env: Any, w: Any) -> int:
    (next_cell, obstacles, targets, target_cells, team, collisions, ro, rt, rs, max_steps,
     starts) = env
    pos, at_target, claimed, t, returns, steps, rewards, acting, absorbing, hit = w
    n_worlds, n = at_target.shape
    arrived = np.zeros(n, np.bool_)
    total = 0
    for _ in range(n_steps):
        for b in range(n_worlds):
            acts = rng.integers(0, 4, n)
            s, f, tr = grid_step(pos[b], at_target[b], claimed[b], t[b : b + 1], returns[b],
                                 steps[b], acts, 0, next_cell, obstacles, targets, target_cells,
                                 team, collisions, ro, rt, rs, max_steps, rewards[b], acting[b],
                                 absorbing[b], hit[b], arrived)
            total += acting[b].sum()
            if s or f or tr:
                pos[b] = starts
                at_target[b] = False
                claimed[b] = False
                t[b] = 0
    return total


def rover_kernel(n_steps: int, observe: bool) -> tuple[int, float]:
    sc = load_rover_scenario("rover-crater")
    g = RoverWorlds(sc, B)
    g.reset()
    r, d = sc.rewards, sc.dynamics
    env = (g.targets, g.craters, g.storm, g.storm_count, float(sc.width), float(sc.height),
           d.stride, d.slip, float(r.crater), float(r.target), float(r.step), sc.max_steps,
           g.starts, d.sensor_range)
    n = g.n_agents
    w = (g.pos, g.at_target, g.t, g.returns, g.steps, np.zeros((B, n)),
         np.zeros((B, n), bool), np.zeros((B, n), bool), np.zeros((B, n), bool))
    rover_loop(2, np.random.default_rng(0), observe, env, w)  # compile or load from the cache
    t0 = time.perf_counter()
    total = rover_loop(n_steps, np.random.default_rng(1), observe, env, w)
    return int(total), time.perf_counter() - t0


def grid_kernel(n_steps: int) -> tuple[int, float]:
    sc = load_scenario("mars-crater")
    g = GridWorlds(sc, B)
    g.reset()
    r = sc.rewards
    env = (g.next_cell, g.obstacles, g.targets, g.target_cells, g.team, sc.options.collisions,
           float(r.obstacle), float(r.target), float(r.step), sc.max_steps, g.starts)
    n = g.n_agents
    w = (g.pos, g.at_target, g.claimed, g.t, g.returns, g.steps, np.zeros((B, n)),
         np.zeros((B, n), bool), np.zeros((B, n), bool), np.zeros((B, n), bool))
    grid_loop(2, np.random.default_rng(0), env, w)
    t0 = time.perf_counter()
    total = grid_loop(n_steps, np.random.default_rng(1), env, w)
    return int(total), time.perf_counter() - t0


def api(worlds: RoverWorlds | GridWorlds, n_actions: int, n_steps: int) -> tuple[int, float]:
    rng = np.random.default_rng(1)
    worlds.reset()
    acts = rng.integers(0, n_actions, (n_steps, worlds.n_worlds, worlds.n_agents))
    worlds.step(acts[0])  # compile or load from the cache
    worlds.reset()
    total = 0
    t0 = time.perf_counter()
    for k in range(n_steps):
        res = worlds.step(acts[k])
        total += int(res.acting.sum())
        if res.ended.any():
            worlds.reset_worlds(res.ended)
    return total, time.perf_counter() - t0


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--steps", type=int, default=20_000, help="kernel steps per world")
    args = parser.parse_args()
    n_kernel, n_api = args.steps, max(args.steps // 10, 10)
    rows = [
        ("kernel", "rover step + o^p", *rover_kernel(n_kernel, True)),
        ("kernel", "rover step only", *rover_kernel(n_kernel, False)),
        ("kernel", "grid step", *grid_kernel(n_kernel)),
        ("API", "RoverWorlds.step", *api(RoverWorlds(load_rover_scenario("rover-crater"), B),
                                         8, n_api)),
        ("API", "GridWorlds.step", *api(GridWorlds(load_scenario("mars-crater"), B), 4, n_api)),
    ]
    rates = {(lvl, name): steps / dt for lvl, name, steps, dt in rows}
    print(f"B = {B}; numba {numba.__version__}; agent-steps per second\n")
    print("| level | step | agent-steps | seconds | agent-steps/s |")
    print("| --- | --- | ---: | ---: | ---: |")
    for lvl, name, steps, dt in rows:
        print(f"| {lvl} | {name} | {steps} | {dt:.3f} | {steps / dt:,.0f} |")
    grid_k, grid_a = rates[("kernel", "grid step")], rates[("API", "GridWorlds.step")]
    print()
    with_obs = rates[("kernel", "rover step + o^p")]
    step_only = rates[("kernel", "rover step only")]
    print(f"kernel: grid / rover (step + o^p) = {grid_k / with_obs:.2f}")
    print(f"kernel: grid / rover (step only)  = {grid_k / step_only:.2f}")
    print(f"API:    grid / rover              = {grid_a / rates[('API', 'RoverWorlds.step')]:.2f}")


if __name__ == "__main__":
    main()
