"""The training loop: one compiled kernel plays every episode of one world, world after world.

One step of a world, read top to bottom in `run_world`: draw the world's uniforms, act (DCBRL:
retrieve/reuse or solve), env step, learn (and who sends), send over the channel and deliver,
receive; at the episode's end the learner's end-of-episode work (DCBRL: `cbr.cycle`), the record,
and the reset. Each piece is a per-world function of its own module (`envs.grid.step_world`,
`learners.step.*_world`, `comms.channel.exchange_world`), the code the step-by-step API
(`GridWorlds`, the learner teams, `Channel`) runs too. The kernel's inputs are
NamedTuples: `EnvSpec` (grid), `TeamState` and `LearnParams` (learners), `Link` (channel) and
`Records` (here).

Worlds are independent and each draws from its own seed's generators, so a world's records do
not depend on how many worlds share a job, nor on their order (DESIGN.md, "Randomness").
"""

from __future__ import annotations

import os
import queue
import threading
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar, cast

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import compiled_for, ensure_compiled, jit, jit_inline, jit_nogil, type_key
from dcbrl.arrays import Bool, F, I
from dcbrl.cbr.cycle import end_episode
from dcbrl.cbr.reputation import gate_world, judge_cases
from dcbrl.cbr.similarity import nearest
from dcbrl.cbr.vectors import end_vectors
from dcbrl.comms.channel import (
    Link,
    deliver_world,
    exchange_world,
    make_link,
    scope_peers,
)
from dcbrl.comms.config import ChannelConfig
from dcbrl.comms.faults import (
    Fault,
    FaultTable,
    corrupt_world,
    fault_table,
    silence_hazards,
)
from dcbrl.comms.messages import HAZARD, finder_field
from dcbrl.envs.grid import EnvSpec, StepOut, new_world_state, step_out
from dcbrl.envs.resolve import AnyScenario
from dcbrl.envs.rover.kernels import RoverSpec
from dcbrl.envs.rover.kernels import new_state as new_rover_state
from dcbrl.envs.world import (
    Spec,
    State,
    channel_width,
    draws,
    key_dim,
    key_space,
    n_actions,
    n_observations,
    observe,
    phase_of,
    positions,
    reset,
    sensed_mask,
    share_targets,
    step,
    world_spec,
)
from dcbrl.experiments.records import EpisodeRecords, EvalRecords, EvalSchedule
from dcbrl.learners import Learner, make_learner
from dcbrl.learners.base import (
    N_UNIFORMS,
    Algorithm,
    LearnParams,
    Safety,
    StepBuffers,
    TeamState,
    Transition,
    new_buffers,
    world,
)
from dcbrl.learners.io import carry_state
from dcbrl.learners.params import LearnerParams, with_value_range
from dcbrl.learners.step import (
    act_world,
    end_world,
    learn_world,
    receive_hazards_world,
    receive_world,
    stored_cases,
)
from dcbrl.streams import BLOCK, world_generators

Fn = TypeVar("Fn", bound=Callable[..., Any])


class Records(NamedTuple):
    """One world's per-episode records [E], the fields of `EpisodeRecords`."""

    phase: NDArray[np.int8]
    success: Bool
    team_return: F
    steps: NDArray[np.int32]
    messages: I
    bytes: I
    cb_size: NDArray[np.int32]
    hits: NDArray[np.int32]
    interventions: NDArray[np.int32]


class EvalRecs(NamedTuple):
    """One world's greedy evaluation records [K], the fields of `EvalRecords` (SPEC 6.1)."""

    episode: NDArray[np.int32]
    phase: NDArray[np.int32]
    success: Bool
    team_return: F
    steps: NDArray[np.int64]


class Work(NamedTuple):
    """What a kernel writes as it plays a world, made by the caller (`new_work`) and passed in:
    the episode state s, the step's outcome and the step buffers.

    Passed in, not made in the kernel: numba's dead-code elimination (run when it inlines the
    world's overloads, `envs.world`) counts a write through a tuple's field (``buf.actions[n]
    = a`` in an inlined kernel) as used only when the tuple is an argument or read from one, so
    it dropped such writes into a tuple the kernel had made itself (numba 0.68.1, its own
    pipeline: DCBRL's reused actions were lost; `docs/decisions.md`, "Compile time")."""

    s: State
    moved: StepOut
    buf: StepBuffers


def new_work(env: Spec, fields: int) -> Work:
    """A world's `Work` at its starts, the buffers for messages of `fields` values."""
    n_agents = env.starts.shape[0]
    state = (python(new_world_state)(env) if isinstance(env, EnvSpec)
             else python(new_rover_state)(env))
    return Work(state, python(step_out)(n_agents),
                python(new_buffers)(n_agents, int(n_actions(env)), fields))


def python(kernel: Fn) -> Fn:
    """A kernel's Python function (run as plain Python: nothing compiled for a call or two)."""
    return cast(Fn, getattr(kernel, "py_func", kernel))


class Evaluation(NamedTuple):
    """What the kernel needs for greedy evaluation (SPEC 6.1): every `every` training episodes
    (0: never) `episodes` episodes with `p` (epsilon 0, p_cb 1), drawn from `rng`, played with
    `work` (training's message width: REUSE writes a^c, though nothing is sent)."""

    every: int
    episodes: int
    p: LearnParams
    rng: np.random.Generator
    records: EvalRecs
    work: Work


@dataclass
class TrainResult:
    records: EpisodeRecords
    learner: Learner
    evaluations: EvalRecords | None = None
    compile_seconds: float = 0.0  #: spent compiling the kernel (0: it was in the cache)


#: Held while a `train` call loads or compiles its kernel (one thread at a time, in any call;
#: the others wait for its code): numba's cache loading and typing are not thread-safe (two
#: threads compiling at once on a cold cache failed with a typing error).
COMPILING = threading.Lock()


@jit_inline
def copy_row(block: F, row: int, out: F) -> None:
    """out [N, K] = block[row] ([R, N, K]), element by element (no view: no reference count)."""
    for n in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[n, k] = block[row, n, k]


@jit
def refill(block: F, draws: F) -> None:
    """block [R, N, K] = draws of the same shape, element by element: an array assignment
    (``block[:] = draws``) checks the shapes and compiles the formatting of their error
    message, several seconds of compilation for a check that cannot fail here. Compiled apart
    (called once per BLOCK steps, for up to four blocks)."""
    for r in range(block.shape[0]):
        for n in range(block.shape[1]):
            for k in range(block.shape[2]):
                block[r, n, k] = draws[r, n, k]


@jit
def evaluate_world(ev: Evaluation, env: Spec, team: TeamState, phase: int, trained: int,
                   k: int) -> int:
    """Greedy evaluation episodes (SPEC 6.1) after `trained` training episodes, in `phase`,
    into ev.records from row k; returns the next row. Only `act_world` runs: nothing is learned,
    sent or merged, and the marks a choice leaves (the CB case used, the TCB case) are cleared
    after each step, so the team state is what it was. The world's own draws (the rover's slip)
    come from ev.rng after each step's uniforms."""
    p = ev.p
    n_agents = env.starts.shape[0]
    s, moved, buf = ev.work.s, ev.work.moved, ev.work.buf
    obs, acting = np.empty(n_agents, np.int64), np.zeros(n_agents, np.bool_)
    keys = np.zeros((n_agents, key_dim(env)), np.float32)  # o^p as a vector (SPEC 6.5)
    used, tcb = team.cases.used, team.cases.tcb.present
    dcbrl = used.shape[1] > 0
    for _ in range(ev.episodes):
        reset(env, s)
        done = False
        while not done:
            observe(env, s, phase, obs, keys)
            u = ev.rng.random((n_agents, N_UNIFORMS))
            noise = draws(env, ev.rng, 1, n_agents)[0]
            for n in range(n_agents):
                acting[n] = not s.at_target[n]
            if p.safety == Safety.SENSED:
                sensed_mask(env, s, phase, buf.allowed)
            elif p.safety == Safety.LEARNED:
                buf.allowed[:] = True
            act_world(p, team, obs, keys, acting, u, buf)
            if dcbrl:
                for n in range(n_agents):
                    used[n, obs[n]] = False
                    tcb[n, obs[n]] = False
            success, failure, truncated = step(env, s, buf.actions, phase, moved, noise)
            done = success or failure or truncated
        ev.records.episode[k] = trained
        ev.records.phase[k] = phase
        ev.records.success[k] = success
        ev.records.team_return[k] = s.returns.sum()
        ev.records.steps[k] = s.steps.sum()
        k += 1
    return k


@jit
def flush_world(p: LearnParams, team: TeamState, link: Link, hazard_link: Link, t: int,
                inbox: Bool, inbox_payload: F, hazard_inbox: Bool,
                hazard_inbox_payload: F) -> None:
    """At an episode's end, what is still in flight on both links (due at steps t .. t +
    delay - 1) is delivered and received in due order, before the end-of-episode work (SPEC 2).
    Compiled apart and called once an episode: inlined, the training kernel held a second copy
    of every receiver's rules."""
    received, payload = inbox[0], inbox_payload[0]
    hazard_received, hazard_payload = hazard_inbox[0], hazard_inbox_payload[0]
    learned = p.safety == Safety.LEARNED
    for k in range(link.delay):
        heard = deliver_world(link, t + k, inbox, inbox_payload, 0) > 0
        if learned and deliver_world(hazard_link, t + k, hazard_inbox,
                                     hazard_inbox_payload, 0) > 0:
            receive_hazards_world(p, team, hazard_received, hazard_payload)
        if heard:
            receive_world(p, team, received, payload)


@jit_nogil
def run_world(p: LearnParams, learner_rng: np.random.Generator,
              channel_rng: np.random.Generator, env: Spec, team: TeamState, link: Link,
              hazard_link: Link, records: Records, ev: Evaluation, faults: FaultTable,
              fault_rng: np.random.Generator, env_rng: np.random.Generator, work: Work) -> None:
    """Play all the episodes of one world, updating its team state and filling its records
    (and, every ev.every episodes, its greedy evaluation records); `faults` rewrites what the
    faulty senders send, from `fault_rng` (SPEC 6.4), in training episodes only. `env` is a
    grid or rover world (`dcbrl.envs.world`); its own draws (the rover's slip) come from
    `env_rng`, one step's worth per step whatever the agents do."""
    n_agents = env.starts.shape[0]
    n_episodes = records.success.shape[0]
    s, moved, buf = work.s, work.moved, work.buf  # (at the starts: `new_work`)
    obs, next_obs = np.empty(n_agents, np.int64), np.empty(n_agents, np.int64)
    # o^p as a vector [N, D] (SPEC 6.5; D = 0: the world gives none), at s and at s'
    keys = np.zeros((n_agents, key_dim(env)), np.float32)
    next_keys = keys.copy()
    tr = Transition(obs, buf.actions, moved.rewards, next_obs, moved.absorbing, moved.hit)
    acting = np.zeros(n_agents, np.bool_)
    # the blocks of draws, and this step's rows of them: copied into arrays of their own, since
    # a view per step (u_block[t % BLOCK]) costs a reference count, two atomic operations
    u_block, u = np.empty((BLOCK, n_agents, N_UNIFORMS)), np.empty((n_agents, N_UNIFORMS))
    drop_block, u_drop = np.ones((BLOCK, n_agents, n_agents)), np.ones((n_agents, n_agents))
    hazard_drop_block, hazard_drop = drop_block.copy(), u_drop.copy()
    # what each link delivers at a step, [1, N, N] and [1, N, F] (the rows the channel writes),
    # and their views [N, ...] that the receivers read (made once: no count per step)
    inbox = np.zeros((1, n_agents, n_agents), np.bool_)
    inbox_payload = np.zeros((1, n_agents, link.ring_payload.shape[2]))
    received, payload = inbox[0], inbox_payload[0]
    hazard_inbox, hazard_inbox_payload = inbox.copy(), np.zeros((1, n_agents, 2))
    hazard_received, hazard_payload = hazard_inbox[0], hazard_inbox_payload[0]
    learned = p.safety == Safety.LEARNED
    # int64 from the start: a literal 0 bound again to a call's result has the kernels it is
    # passed to compiled twice, once for the literal's type (numba's typing of the loop)
    episode: int = np.int64(0)  # type: ignore[assignment]
    t: int = np.int64(0)  # type: ignore[assignment]
    k_eval: int = np.int64(0)  # type: ignore[assignment]
    messages, cb_size, message_bytes, hits = 0, stored_cases(team), 0, 0
    phase = phase_of(env, episode)
    at_target = s.at_target
    noise_block = draws(env, env_rng, BLOCK, n_agents)
    noise = np.empty(noise_block.shape[1:])
    where = positions(env, s)  # the cells the channel's range reads (updated in place)
    observe(env, s, phase, obs, keys)
    while True:
        # every block is refilled in place: an array variable bound again in the loop costs a
        # reference count at every step, not only at the steps that bind it
        if t % BLOCK == 0:  # the world's uniforms, 4 per agent and step, used or not
            refill(u_block, learner_rng.random((BLOCK, n_agents, N_UNIFORMS)))
            if t > 0:  # the world's own draws (none on the grid)
                refill(noise_block, draws(env, env_rng, BLOCK, n_agents))
            if link.drop > 0:
                refill(drop_block, channel_rng.random((BLOCK, n_agents, n_agents)))
                if learned:  # the hazards' own drops, after the knowledge messages' block
                    refill(hazard_drop_block, channel_rng.random((BLOCK, n_agents, n_agents)))
        row = t % BLOCK
        copy_row(u_block, row, u)
        copy_row(noise_block, row, noise)
        # act: the safety mask, then the one choice of every agent
        for n in range(n_agents):
            acting[n] = not at_target[n]
        if p.safety == Safety.SENSED:
            sensed_mask(env, s, phase, buf.allowed)
        elif learned:
            buf.allowed[:] = True
        act_world(p, team, obs, keys, acting, u, buf)
        # env step
        success, failure, truncated = step(env, s, buf.actions, phase, moved, noise)
        observe(env, s, phase, next_obs, next_keys)
        if p.safety == Safety.SENSED:  # the mask at s', where the TD target's max runs
            sensed_mask(env, s, phase, buf.next_allowed)
        # learn, and who sends
        learn_world(p, team, tr, moved.acting, u, buf)
        if faults.active:  # SPEC 6.4: what faulty senders send (compiled apart)
            corrupt_world(faults, episode, p.algorithm == Algorithm.DCBRL, buf.send,
                          buf.message, team.q.shape[2], fault_rng)
        # communicate: send, deliver what is due, receive
        if link.drop > 0:
            copy_row(drop_block, row, u_drop)
            copy_row(hazard_drop_block, row, hazard_drop)
        # (a receiver only acts on what reached it: when nothing was delivered, its scans of
        # the N x N inbox are skipped, so agents that hear nothing cost O(1) a step, not O(N))
        sent, heard = exchange_world(link, t, buf.send, buf.message, where, u_drop, inbox,
                                     inbox_payload)
        messages += sent
        message_bytes += sent * link.message_bytes
        if learned:  # hazards: a message kind of its own, to every agent
            silence_hazards(faults, episode, buf.hazard_send)  # SPEC 6.4: silent sends none
            sent, hazards_heard = exchange_world(hazard_link, t, buf.hazard_send,
                                                 buf.hazard_message, where, hazard_drop,
                                                 hazard_inbox, hazard_inbox_payload)
            messages += sent
            message_bytes += sent * hazard_link.message_bytes
            if hazards_heard:
                receive_hazards_world(p, team, hazard_received, hazard_payload)
        t += 1
        if heard:
            receive_world(p, team, received, payload)
        if not (success or failure or truncated):
            for n in range(n_agents):  # (a loop: ``obs[:] =`` makes a view, a reference count)
                obs[n] = next_obs[n]
            for n in range(keys.shape[0]):  # (zero-width keys: nothing to copy)
                for d in range(keys.shape[1]):
                    keys[n, d] = next_keys[n, d]
            continue
        # the episode's end: what is still in flight arrives first (SPEC 2)
        if link.delay > 0:
            flush_world(p, team, link, hazard_link, t, inbox, inbox_payload, hazard_inbox,
                        hazard_inbox_payload)
        for n in range(n_agents):
            hits += moved.hit[n]
        cb_size += end_world(p, team, success, at_target, failure, s.returns)
        records.phase[episode] = phase
        records.success[episode] = success
        team_return, agent_steps = 0.0, 0  # (a loop: a method call on s.returns counts it)
        for n in range(n_agents):
            team_return += s.returns[n]
            agent_steps += s.steps[n]
        records.team_return[episode] = team_return
        records.steps[episode] = agent_steps
        records.messages[episode] = messages
        records.bytes[episode] = message_bytes
        records.cb_size[episode] = cb_size
        records.hits[episode] = hits
        records.interventions[episode] = buf.interventions[0]
        messages, message_bytes, hits, buf.interventions[0] = 0, 0, 0, 0
        episode += 1
        if ev.every > 0 and episode % ev.every == 0:
            k_eval = evaluate_world(ev, env, team, phase, episode, k_eval)
        if episode >= n_episodes:
            return
        s.episode[0] = episode
        reset(env, s)
        phase = phase_of(env, episode)
        observe(env, s, phase, obs, keys)


def callees(args: tuple[Any, ...]) -> list[tuple[Any, tuple[Any, ...]]]:
    """The kernels `run_world(*args)` calls compiled apart, each with arguments of the types
    run_world passes it: what a second process compiles while this one compiles run_world
    (`dcbrl._jit.aside`; a kernel listed with other types is only compiled twice, never wrong,
    and `tests/experiments/test_loop.py` checks the cache holds every one as listed). In the
    order that process takes them: the few run_world's typing meets first, then the largest
    it meets last."""
    p, env, team, link, ev, work = args[0], args[3], args[4], args[5], args[8], args[12]
    n_agents = env.starts.shape[0]
    vs, buf, zero = team.vectors, work.buf, np.int64(0)
    outcome = np.zeros(n_agents, np.bool_)
    inbox = np.zeros((1, n_agents, n_agents), np.bool_)
    payload = np.zeros((1, n_agents, link.ring_payload.shape[2]))
    return [
        (stored_cases, (team,)),
        (nearest, (vs.keys[0], vs.present[0], vs.weights, vs.query[0], p.theta, zero,
                   vs.slot_of[0], vs.lattice, vs.ball[0])),
        (refill, (np.zeros((1, 1, 1)), np.zeros((1, 1, 1)))),
        (corrupt_world, (args[9], zero, True, buf.send, buf.message, zero, args[10])),
        (judge_cases, (team.trust, p.gate, team.q, inbox[0], payload[0])),
        (gate_world, (team.trust, p.gate, inbox[0])),
        (evaluate_world, (ev, env, team, zero, zero, zero)),
        (end_episode, (team.cases, outcome, work.s.returns, p.trust, team.trust, p.gate)),
        (end_vectors, (vs, outcome, work.s.returns, p.trust, p.theta, team.trust, p.gate)),
        (flush_world, (p, team, link, args[6], zero, inbox, payload, inbox.copy(),
                       np.zeros((1, n_agents, 2)))),
    ]


def train(
    scenario: AnyScenario,
    algorithm: str,
    params: LearnerParams,
    seeds: Sequence[int],
    episodes: int | None = None,
    channel: ChannelConfig | None = None,
    progress: Callable[[int], None] | None = None,
    evaluation: EvalSchedule | None = None,
    init: Learner | None = None,
    faults: Sequence[Fault] = (),
    threads: int | None = 1,
    on_compile: Callable[[], None] | None = None,
) -> TrainResult:
    """Train one team per seed; returns the per-episode records [len(seeds), E] and the teams,
    and with `evaluation` the greedy evaluation records [len(seeds), K] (SPEC 6.1).

    `channel`: None runs the scenario's own channel (its ``[channel]`` table; an ideal one if it
    has none), as `dcbrl run` does.
    `init`: a trained learner whose state (Q-tables, case bases) starts every world (transfer;
    `dcbrl.learners.io.carry_state`), instead of empty tables. `faults`: (agents, kind, start)
    of the faulty senders (SPEC 6.4, `dcbrl.comms.faults.Fault`; a fourth element, the finder
    they name in "beta-finder" case messages, "self" or "honest"). The worlds run on `threads`
    threads (None: one per CPU core), with identical results; the default 1 leaves the cores to
    a runner's worker processes (each already one per core). `scenario` is a grid `Scenario` or
    a `RoverScenario` (`dcbrl.envs.world`); the rover's slip draws come from each seed's "env"
    stream. `on_compile` is called before the kernel is
    compiled, if it is not in the cache (the first run's notice), and the kernel's compile
    seconds are then in `TrainResult.compile_seconds`."""
    seeds = list(seeds)
    n_worlds, n_agents = len(seeds), scenario.n_agents
    n_episodes = episodes if episodes is not None else scenario.total_episodes
    cfg = channel or scenario.channel or ChannelConfig()  # the scenario's own, as `dcbrl run`
    env = world_spec(scenario)  # the scenario's lookup tables
    params = with_value_range(params, scenario.rewards)  # beta-filter's bound (SPEC 6.4)
    learner = make_learner(algorithm, params, n_agents, n_observations(scenario),
                           scenario.n_actions, world_generators(seeds, "learner"),
                           key_space(scenario))
    if init is not None:
        carry_state(init, learner)
    rec = EpisodeRecords.empty(n_worlds, n_episodes)
    schedule = evaluation or EvalSchedule(every=0)
    evals = EvalRecords.empty(n_worlds, schedule.count(n_episodes))
    p_eval = learner.kernel_params._replace(epsilon=0.0, epsilon_min=0.0, p_cb=1.0)
    learner_rngs = learner.uniforms.generators  # the "learner" streams
    # a stream that is never drawn is not made (the kernel's argument then idle): the channel's
    # only with drop > 0, the evaluation's only with evaluations, the faults' only with faults
    channel_rngs = world_generators(seeds, "channel") if cfg.drop > 0 else learner_rngs
    eval_rngs = world_generators(seeds, "evaluation") if schedule.every > 0 else learner_rngs
    peers = scope_peers(share_targets(env, learner.params.share_scope), n_agents)  # SPEC 6.5
    table = fault_table(n_agents, faults, finder_field(learner.message),
                        learner.kernel_params.gate.signed)
    fault_rngs = world_generators(seeds, "faults") if faults else learner_rngs
    # the world's own draws (rover slip); the grid draws none, so its argument stays idle
    env_rngs = world_generators(seeds, "env") if isinstance(env, RoverSpec) else learner_rngs
    width = channel_width(scenario)

    # after the first world, its compiled code, called for every world whose arguments have
    # the first one's types (by construction all do): typed once, not per world. The check
    # keys only what each world has of its own (`type_key`): the other arguments are the same
    # objects for every world
    compiled: tuple[object, Callable[..., None]] | None = None  # (key, compiled code)
    compile_seconds = [0.0]
    record_rows = [getattr(rec, name) for name in Records._fields]  # [B, E] each
    eval_rows = [getattr(evals, name) for name in EvalRecs._fields]  # [B, K] each

    def play(b: int) -> None:
        nonlocal compiled
        link = make_link(cfg, learner.message, n_agents, width, peers)
        hazard_link = make_link(cfg, HAZARD, n_agents, width)
        records = Records._make(rows[b] for rows in record_rows)
        ev_records = EvalRecs._make(rows[b] for rows in eval_rows)
        team = world(learner.team, b)
        # (the evaluation's buffers as wide as training's: act writes a^c, though none is sent)
        fields = link.ring_payload.shape[2]
        work, ev_work = new_work(env, fields), new_work(env, fields)
        own = (learner_rngs[b], channel_rngs[b], team, link, hazard_link, records,
               eval_rngs[b], ev_records, fault_rngs[b], env_rngs[b], work, ev_work)
        ev = Evaluation(schedule.every, schedule.episodes, p_eval, eval_rngs[b], ev_records,
                        ev_work)
        args = (learner.kernel_params, learner_rngs[b], channel_rngs[b], env, team, link,
                hazard_link, records, ev, table, fault_rngs[b], env_rngs[b], work)
        here, first = type_key(own), compiled  # (read once: another thread may set it)
        if first is None:
            with COMPILING:
                if compiled is None:  # one assignment: never one world's key with another's code
                    compile_seconds[0] += ensure_compiled(run_world, args, on_compile,
                                                          lambda: callees(args))
                    compiled = (here, compiled_for(run_world, *args))
                first = compiled
        (first[1] if first[0] == here else run_world)(*args)

    def played() -> None:
        if progress is not None:
            progress(n_episodes)

    # run_world releases the GIL, so worlds run on parallel threads; each writes only its own
    # slices and draws only from its own generators, so the results do not depend on `threads`
    n_threads = max(1, min(n_worlds, threads if threads is not None else os.cpu_count() or 1))
    if n_threads == 1:
        for b in range(n_worlds):
            play(b)
            played()
    else:
        run_on_threads(WorldBlocks(n_worlds, n_threads), play, played)
    return TrainResult(rec, learner, evals if schedule.count(n_episodes) > 0 else None,
                       compile_seconds[0])


class WorldBlocks:
    """Which world each of T threads plays next: the worlds 0..B-1 in T contiguous blocks, one
    per thread, each played from its start; a thread whose block is done takes the last world
    not yet started of the block with the most left.

    So the worlds playing at once are far apart in the team's and the records' [B, ...] arrays,
    whose neighbouring worlds' slices share cache lines (DCBRL's case-base flags are 50 bytes a
    world on the paper preset, written at every step). Handed out in order, two threads played
    neighbouring worlds, and DCBRL ran no faster on two threads than on one at 10 000 episodes
    (`benchmarks/README.md`).
    """

    def __init__(self, n_worlds: int, n_threads: int) -> None:
        size = max(1, -(-n_worlds // max(1, n_threads)))  # (no worlds: no blocks)
        #: per block, [next world to start, end]
        self.blocks = [[lo, min(lo + size, n_worlds)] for lo in range(0, n_worlds, size)]
        self._lock = threading.Lock()

    def take(self, thread: int) -> int | None:
        """The next world for `thread` (an index of `blocks`), None when every one is taken."""
        with self._lock:
            own = self.blocks[thread]
            if own[0] < own[1]:
                own[0] += 1
                return own[0] - 1
            most = max(self.blocks, key=lambda block: block[1] - block[0])
            if most[0] == most[1]:
                return None
            most[1] -= 1
            return most[1]


def run_on_threads(worlds: WorldBlocks, play: Callable[[int], None],
                   played: Callable[[], None]) -> None:
    """play(b) for every world of `worlds`, on one thread per block, and played() here after
    each world. The first error (or an interruption here) stops the threads taking worlds;
    it is raised once the worlds already started have finished."""
    done: queue.SimpleQueue[BaseException | None] = queue.SimpleQueue()
    stop = threading.Event()

    def work(thread: int) -> None:
        while not stop.is_set() and (b := worlds.take(thread)) is not None:
            try:
                play(b)
            except BaseException as err:  # raised again in the caller's thread
                stop.set()
                done.put(err)
                return
            done.put(None)

    n_worlds = sum(hi - lo for lo, hi in worlds.blocks)  # (before the threads take any)
    threads = [threading.Thread(target=work, args=(t,), name=f"dcbrl-worlds-{t}")
               for t in range(len(worlds.blocks))]
    for thread in threads:
        thread.start()
    try:
        for _ in range(n_worlds):
            error = done.get()
            if error is not None:
                raise error
            played()
    finally:
        stop.set()
        for thread in threads:
            thread.join()
