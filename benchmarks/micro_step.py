"""The kernel's MA-QL step built up from its real pieces, beside `run_world`, in one process.

pyinstrument cannot see inside the numba kernel and perf finds no hot spot in it, so this
compiles (with dcbrl's own pipeline, `dcbrl._jit`) a loop of its own over one world that calls
the kernel's leaf functions on the same inputs as `train` (paper preset, MA-QL defaults) and
adds them level by level:

1. the uniforms' block draw, `learners.independent.solver_action` per agent, `envs.grid.step_world`,
   `envs.grid.observe_world`, `learners.independent.td_update_world` and the (o, a, Q) message;
2. the channel: `comms.channel.exchange_world` (send, and deliver what is due);
3. the receivers' blend, `learners.tabular.blend_world`: the whole of MA-QL's step.

Each level plays B worlds x E episodes; `run_world` is timed inside `train` on the same worlds
(`kernel_timer.KernelTimer`: its compiled calls only, as the levels' are),
the levels and the kernel alternated `--rounds` times (the machine's speed drifts between runs,
so compare within one run). What level 3 leaves out of the kernel's time is `run_world`'s own
generality: the branches of the other learners, safety, faults, hazards, the records and the
greedy evaluation. The levels' records are not checked against the kernel's (the loop is a
yardstick, not the training loop).

    python benchmarks/micro_step.py [--rounds 8] [--worlds 30] [--episodes 1000]
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time
from typing import Any

import numba
import numpy as np

from dcbrl._jit import Compiler, compiled_for
from dcbrl.comms.channel import exchange_world, make_link
from dcbrl.comms.config import ChannelConfig
from dcbrl.envs import grid
from dcbrl.envs.scenario import load_scenario
from dcbrl.envs.world import key_space, n_observations, world_spec
from dcbrl.experiments import loop
from dcbrl.experiments.loop import copy_row
from dcbrl.learners import make_learner, make_params
from dcbrl.learners.base import N_UNIFORMS, Algorithm, Transition, new_buffers, world
from dcbrl.learners.independent import solver_action, td_update_world
from dcbrl.learners.tabular import blend_world
from dcbrl.streams import BLOCK, world_generators
from kernel_timer import KernelTimer

RULE_Q = int(Algorithm.Q)
LEVELS = {1: "act, env step, observe, TD update", 2: "+ the channel (`exchange_world`)",
          3: "+ blend (MA-QL's whole step)"}


@numba.njit(nogil=True, pipeline_class=Compiler)
def steps_loop(p: Any, rng: Any, env: Any, team: Any, link: Any, n_episodes: int,
               level: int) -> int:
    """Play n_episodes of one world with the pieces of `level`; returns its agent-steps."""
    n_agents = env.starts.shape[0]
    s = grid.new_world_state(env)
    moved = grid.step_out(n_agents)
    buf = new_buffers(n_agents, env.next_cell.shape[1], link.ring_payload.shape[2])
    obs, next_obs = np.empty(n_agents, np.int64), np.empty(n_agents, np.int64)
    tr = Transition(obs, buf.actions, moved.rewards, next_obs, moved.absorbing, moved.hit)
    u_block, u = np.empty((BLOCK, n_agents, N_UNIFORMS)), np.empty((n_agents, N_UNIFORMS))
    no_drop = np.ones((n_agents, n_agents))
    inbox = np.zeros((1, n_agents, n_agents), np.bool_)
    inbox_payload = np.zeros((1, n_agents, link.ring_payload.shape[2]))
    received, payload = inbox[0], inbox_payload[0]
    episode, t, agent_steps = 0, 0, 0
    phase = grid.phase_of(env, episode)
    grid.observe_world(env, s.pos, phase, obs)
    while True:
        if t % BLOCK == 0:
            u_block[:] = rng.random((BLOCK, n_agents, N_UNIFORMS))
        copy_row(u_block, t % BLOCK, u)
        for n in range(n_agents):  # the baselines' choice without safety, as act_world makes it
            buf.actions[n] = solver_action(team.q, n, obs[n], p.epsilon, u[n, 0], u[n, 1], False,
                                           buf.allowed, True, buf.interventions)
        success, failure, truncated = grid.step_world(env, s, buf.actions, phase, moved)
        grid.observe_world(env, s.pos, phase, next_obs)
        for n in range(n_agents):
            buf.update[n] = moved.acting[n]
        td_update_world(RULE_Q, p, team.q, team.temperature, tr, buf.update, u, buf.next_allowed,
                        buf.new_q)
        for n in range(n_agents):
            buf.send[n] = moved.acting[n] and p.share
            if moved.acting[n]:
                buf.message[n, 0], buf.message[n, 1] = obs[n], buf.actions[n]
                buf.message[n, 2] = buf.new_q[n]
        if level >= 2:
            exchange_world(link, t, buf.send, buf.message, s.pos, no_drop, inbox, inbox_payload)
        if level >= 3:
            blend_world(team.q, received, payload, p.w_self, p.alpha2)
        t += 1
        if not (success or failure or truncated):
            for n in range(n_agents):
                obs[n] = next_obs[n]
            continue
        for n in range(n_agents):
            agent_steps += s.steps[n]
        episode += 1
        if episode >= n_episodes:
            return agent_steps
        s.episode[0] = episode
        grid.reset_world(env, s)
        phase = grid.phase_of(env, episode)
        grid.observe_world(env, s.pos, phase, obs)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=8)
    ap.add_argument("--worlds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=1000)
    args = ap.parse_args()
    sc = load_scenario("paper")
    env, params = world_spec(sc), make_params("ma-ql")

    def worlds() -> tuple[Any, list[Any], list[Any]]:
        learner = make_learner("ma-ql", params, sc.n_agents, n_observations(sc), sc.n_actions,
                               world_generators(range(args.worlds), "learner"), key_space(sc))
        links = [make_link(ChannelConfig(), learner.message, sc.n_agents, sc.width)
                 for _ in range(args.worlds)]
        return learner, [world(learner.team, b) for b in range(args.worlds)], links

    kernel = KernelTimer()
    loop.train(sc, "ma-ql", params, range(2), 2)  # load (or compile) the kernel, untimed
    t0 = time.perf_counter()
    learner, teams, links = worlds()
    steps_loop(learner.kernel_params, learner.uniforms.generators[0], env, teams[0], links[0],
               2, 3)
    print(f"# the levels' loop compiled in {time.perf_counter() - t0:.1f} s", file=sys.stderr)
    times: dict[Any, list[float]] = {"kernel": [], **{k: [] for k in LEVELS}}
    for _ in range(args.rounds):
        kernel.seconds = 0.0
        out = loop.train(sc, "ma-ql", params, range(args.worlds), args.episodes)
        times["kernel"].append(kernel.seconds / float(out.records.steps.sum()) * 1e9)
        for level in LEVELS:
            learner, teams, links = worlds()
            gens = learner.uniforms.generators
            fn = compiled_for(steps_loop, learner.kernel_params, gens[0], env, teams[0],
                              links[0], args.episodes, level)  # typed once, as in train
            agent_steps, t = 0, time.perf_counter()
            for b in range(args.worlds):
                agent_steps += fn(learner.kernel_params, gens[b], env, teams[b], links[b],
                                  args.episodes, level)
            times[level].append((time.perf_counter() - t) / agent_steps * 1e9)
    print(f"# load (1/5/15 min): {' / '.join(f'{x:.2f}' for x in os.getloadavg())}; "
          f"MA-QL, B = {args.worlds} x {args.episodes} episodes, {args.rounds} rounds "
          "alternated")
    print("| loop | ns per agent-step, min | median | of the kernel's (median of rounds) |")
    print("| --- | ---: | ---: | ---: |")
    for key, ts in times.items():
        name = "`run_world` (inside `train`)" if key == "kernel" else f"{key}. {LEVELS[key]}"
        share = statistics.median(x / k for x, k in zip(ts, times["kernel"], strict=True))
        print(f"| {name} | {min(ts):.0f} | {statistics.median(ts):.0f} | {share:.2f} |")


if __name__ == "__main__":
    main()
