"""Drive the four learners through the PettingZoo API on a `ParallelEnv` (Discrete, MultiDiscrete
or, for DCBRL, Box observations; Discrete actions).

The learners are batched over B worlds of N agents (`dcbrl.learners.base.Learner`); a foreign
environment is one world, so B = 1. The mapping from the PettingZoo side to the learner's arrays:

- **agents**: ``env.possible_agents`` in its order; agent ``possible_agents[i]`` is index i.
- **observations**: ``Discrete``: the observation ``x`` becomes ``x - space.start`` in
  ``obs[0, i]`` (an int array [1, N]); the learner's tables have ``max(space.n)`` rows, so agents
  may have observation spaces of different sizes. ``MultiDiscrete`` (a feature vector, SPEC
  6.5; every agent the same space): the table row is the vector's exact mixed-radix index
  (`dcbrl.envs.features.FeatureLayout.index`: feature 0 least significant, from ``start``), and
  DCBRL's similarity retrieval reads the vector itself (`envs.keys.KeySpace`). ``Box``
  (continuous; every agent the same shape): DCBRL only, retrieving by similarity over the vector,
  its Q-learning solver on one table row (no state) [ours]; the baselines need a
  `dcbrl.integration.wrappers.TileCodingWrapper` (the tile index as the row). With vector
  observations the default share_scope is "all" (SPEC 6.5, `params.for_vectors`).
- **actions**: every action space must be ``Discrete`` with the same ``n`` (the learners share one
  action count); learner action k is sent as ``k + space.start`` of that agent's space.
- **acting**: an agent acts while it is in ``env.agents``. When it leaves (terminated or truncated)
  it stops acting; its last transition is absorbing (no bootstrap) if it *terminated*, not if it was
  *truncated* (the future it was cut off from still counts). An agent missing from the returned
  observations keeps its previous one as s'.
- **channel**: a `dcbrl.comms.channel.Channel` carries the learner's messages with the configured
  delay and drop; ``range`` applies on a dcbrl grid only (measured between the agents' cells, as
  `train` does) and is ignored on a foreign env, which gives no positions.
- **episode end**: when ``env.agents`` is empty (or after ``max_steps`` env steps, then treated as a
  truncation of the agents still acting).
- **success** (which DCBRL's RETAIN and REVISE depend on), in this order: ``success_fn(infos,
  returns) -> bool`` when given (``infos`` maps each agent to its last info dict of the episode,
  ``returns`` to its episode return); else the env's own verdict, ``info["success"]`` or else
  ``info["is_success"]``, from the last step whose infos carry one (all agents that carry it must
  say True; `dcbrl.envs.GridWorldParallelEnv` gives it); else, for an env that gives neither,
  *every agent terminated and none truncated*. That last rule cannot tell a termination by failure
  (e.g. an obstacle hit) from one by success, so such an env should report ``success`` or pass a
  ``success_fn``.

The learner's methods run the per-world step of `dcbrl.learners.step`, the code of
`dcbrl.experiments.loop.run_world`, in its step order: act -> env step -> learn -> channel send ->
deliver -> receive, and `end_episodes` when the episode is over; on `GridWorldParallelEnv` with
the default arguments the episodes equal `train`'s, bit for bit
(tests/integration/test_driver_equals_train.py).
"""


from __future__ import annotations

import copy
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from pettingzoo import ParallelEnv

from dcbrl.arrays import F32, Bool, F, I
from dcbrl.comms.channel import Channel, scope_peers
from dcbrl.comms.config import ChannelConfig
from dcbrl.comms.faults import (
    Fault,
    FaultTable,
    corrupt_world,
    fault_table,
    silence_hazards,
)
from dcbrl.comms.messages import HAZARD, finder_field
from dcbrl.envs.grid import GridWorlds, share_targets
from dcbrl.learners import KeySpace, Learner, make_learner, make_params
from dcbrl.learners.base import Outgoing
from dcbrl.learners.params import LearnerParams, with_value_range
from dcbrl.limits import MAX_AGENT_OBSERVATIONS
from dcbrl.streams import BLOCK, UniformStream, world_generators

#: The info keys read as the env's own success verdict, in order of preference.
SUCCESS_KEYS = ("success", "is_success")
SuccessFn = Callable[[dict[str, dict[str, Any]], dict[str, float]], bool]
Episode = dict[str, Any]


@dataclass(frozen=True)
class SpaceMap:
    """How one `ParallelEnv`'s agents and spaces map to learner indices, rows and vectors."""

    agents: tuple[str, ...]
    obs_start: tuple[int, ...]
    action_start: tuple[int, ...]
    n_obs: int
    n_actions: int
    #: the vector observations (MultiDiscrete or Box), None for Discrete ones
    keys: KeySpace | None = None
    #: each observation is PettingZoo's ``{"observation": ..., "action_mask": ...}`` (the
    #: classic envs' layout): the mask is what safety "sensed" keeps to (SPEC 6.3)
    masked: bool = False

    @property
    def n_agents(self) -> int:
        return len(self.agents)

    def index(self, agent: str) -> int:
        return self.agents.index(agent)

    def observations(self, obs: dict[str, Any], previous: I | None = None) -> I:
        """[1, N] learner observations (table rows); agents absent from `obs` keep `previous`
        (or 0)."""
        return self.read(obs, previous)[0]

    def read(self, obs: dict[str, Any], previous: I | None = None,
             previous_keys: F32 | None = None) -> tuple[I, F32 | None]:
        """The table rows [1, N] and, for vector observations, the vectors [1, N, D] (float32);
        agents absent from `obs` keep their previous ones."""
        if self.masked:
            obs = {agent: o["observation"] for agent, o in obs.items()}
        out = np.zeros((1, self.n_agents), dtype=np.int64) if previous is None else previous.copy()
        space = self.keys
        if space is None:
            for i, agent in enumerate(self.agents):
                if agent in obs:
                    out[0, i] = int(obs[agent]) - self.obs_start[i]
            return out, None
        keys = (np.zeros((1, self.n_agents, space.n_features), np.float32)
                if previous_keys is None else previous_keys.copy())
        radix = None if space.nvec is None else _radix(space.nvec)
        for i, agent in enumerate(self.agents):
            if agent not in obs:
                continue
            x = np.asarray(obs[agent]).reshape(-1)
            keys[0, i] = x
            if radix is not None:
                out[0, i] = int(((x.astype(np.int64) - space.low.astype(np.int64)) * radix).sum())
        return out, keys

    def masks(self, obs: dict[str, Any]) -> Bool | None:
        """[1, N, A] the moves each agent's ``action_mask`` allows (an absent agent: all), None
        when the env gives no masks."""
        if not self.masked:
            return None
        out = np.ones((1, self.n_agents, self.n_actions), dtype=bool)
        for i, agent in enumerate(self.agents):
            if agent in obs:
                out[0, i] = np.asarray(obs[agent]["action_mask"]).reshape(-1) != 0
        return out

    def env_actions(self, actions: I, acting: Bool) -> dict[str, int]:
        """The env's action dict for the acting agents, from learner actions [1, N]."""
        return {
            agent: int(actions[0, i]) + self.action_start[i]
            for i, agent in enumerate(self.agents)
            if acting[0, i]
        }


def _radix(nvec: I) -> I:
    """Mixed-radix weights of a MultiDiscrete's exact index (feature 0 least significant)."""
    radix = np.ones(len(nvec), dtype=np.int64)
    radix[1:] = np.cumprod(nvec[:-1])
    return radix


#: The most table rows a MultiDiscrete observation may give (the product of its nvec).
MAX_ROWS = MAX_AGENT_OBSERVATIONS


def _vector_space(agents: tuple[str, ...], obs_spaces: list[Any], algorithm: str | None
                  ) -> tuple[KeySpace, int]:
    """The agents' common vector space and the table rows it gives (MultiDiscrete: its exact
    indices; Box: one row, DCBRL only)."""
    first = obs_spaces[0]
    for agent, o in zip(agents, obs_spaces, strict=True):
        if type(o) is not type(first) or o.shape != first.shape:
            raise ValueError(f"agent {agent!r}: observation space {o} differs from "
                             f"{agents[0]!r}'s {first}; vector observations must share one space")
    if isinstance(first, spaces.MultiDiscrete):
        for agent, o in zip(agents, obs_spaces, strict=True):
            if not (np.array_equal(o.nvec, first.nvec)
                    and np.array_equal(getattr(o, "start", 0), getattr(first, "start", 0))):
                raise ValueError(f"agent {agent!r}: MultiDiscrete {o} differs from {first}")
        keys = KeySpace.of_space(first)
        if keys.size > MAX_ROWS:
            raise ValueError(f"the MultiDiscrete observation {first} has {keys.size} distinct "
                             f"vectors, more than the {MAX_ROWS} table rows allowed")
        return keys, keys.size
    if algorithm != "dcbrl":
        raise ValueError(
            f"Box observations {first} need DCBRL (similarity retrieval); the tabular baselines "
            "need a TileCodingWrapper (dcbrl.integration.wrappers) to make them Discrete"
        )
    low = np.min([np.asarray(o.low, np.float64).reshape(-1) for o in obs_spaces], axis=0)
    high = np.max([np.asarray(o.high, np.float64).reshape(-1) for o in obs_spaces], axis=0)
    return KeySpace(low, high), 1


def space_map(env: ParallelEnv, algorithm: str | None = None) -> SpaceMap:
    """Check the spaces (Discrete actions with one count; Discrete, MultiDiscrete or, for
    `algorithm` "dcbrl", Box observations) and build the mapping."""
    agents = tuple(env.possible_agents)
    if not agents:
        raise ValueError("the env has no possible_agents")
    obs_spaces = [env.observation_space(a) for a in agents]
    act_spaces = [env.action_space(a) for a in agents]
    masked = all(isinstance(o, spaces.Dict) and set(o.spaces) == {"observation", "action_mask"}
                 for o in obs_spaces)
    if masked:  # PettingZoo's action-mask layout: the observation inside, the mask beside it
        obs_spaces = [o["observation"] for o in obs_spaces]
    vector = any(isinstance(o, (spaces.MultiDiscrete, spaces.Box)) for o in obs_spaces)
    for agent, o, a in zip(agents, obs_spaces, act_spaces, strict=True):
        if not isinstance(a, spaces.Discrete):
            raise ValueError(
                f"agent {agent!r}: action space {a} is not gymnasium.spaces.Discrete; "
                "the learners need Discrete action spaces"
            )
        if not isinstance(o, (spaces.Discrete, spaces.MultiDiscrete, spaces.Box)) or (
                vector and isinstance(o, spaces.Discrete)):
            raise ValueError(
                f"agent {agent!r}: observation space {o} is not gymnasium.spaces.Discrete, "
                "MultiDiscrete or Box (all agents of one kind)"
            )
    counts = {int(a.n) for a in act_spaces}
    if len(counts) != 1:
        detail = ", ".join(f"{ag}: {int(a.n)}" for ag, a in zip(agents, act_spaces, strict=True))
        raise ValueError(f"the agents' action spaces differ in size ({detail}); they must match")
    action_start = tuple(int(a.start) for a in act_spaces)
    if vector:
        keys, rows = _vector_space(agents, obs_spaces, algorithm)
        return SpaceMap(agents, (0,) * len(agents), action_start, rows, counts.pop(), keys,
                        masked)
    return SpaceMap(
        agents=agents,
        obs_start=tuple(int(o.start) for o in obs_spaces),
        action_start=action_start,
        n_obs=max(int(o.n) for o in obs_spaces),
        n_actions=counts.pop(),
        masked=masked,
    )


def _acting(m: SpaceMap, env: ParallelEnv) -> Bool:
    live = set(env.agents)
    unknown = live - set(m.agents)
    if unknown:
        raise ValueError(f"env.agents holds agents not in possible_agents: {sorted(unknown)}")
    return np.array([[a in live for a in m.agents]])


def train_parallel_env(
    env: ParallelEnv,
    algorithm: str,
    params: LearnerParams | dict[str, Any] | None = None,
    *,
    episodes: int,
    seed: int = 0,
    channel: ChannelConfig | None = None,
    success_fn: SuccessFn | None = None,
    max_steps: int | None = None,
    faults: Sequence[Fault] = (),
) -> tuple[Learner, list[Episode]]:
    """Train a team of `algorithm` ("dcbrl", "ma-ql", "ma-lql", "ma-hql") on `env` for `episodes`.

    The env is reset with ``seed`` before the first episode and without a seed afterwards; the
    learner's and channel's random streams come from ``seed`` as in `dcbrl.experiments.loop`.
    `faults`: (agent indices, kind, first episode[, finder named]) of the faulty senders (SPEC
    6.4, `dcbrl.comms.faults.Fault`, an experiment file's ``[[faults]]``), whose messages
    `dcbrl.comms.faults.corrupt_world` rewrites after `learn` and before the channel, as the
    compiled loop does.
    Returns the learner (B = 1) and one dict per episode: ``return`` (sum of the agents' returns),
    ``returns`` (per agent), ``steps`` (sum over agents of the steps each took), ``cycles`` (env
    steps), ``success``, ``messages`` and ``bytes`` sent over the channel.
    """
    m = space_map(env, algorithm)
    p = params if isinstance(params, LearnerParams) else make_params(algorithm, params)
    p = with_value_range(p, _rewards(env))  # beta-filter's bound, where the env is dcbrl's
    learner = make_learner(
        algorithm, p, m.n_agents, m.n_obs, m.n_actions, world_generators([seed], "learner"),
        m.keys,
    )
    core = _grid(env)
    scope = learner.params.share_scope  # "all" by default on vector observations (SPEC 6.5)
    targets = share_targets(core.spec, scope) if core is not None else None
    cfg = channel or ChannelConfig()
    # the two links draw their drops from one "channel" stream in turn, in the kernel's blocks,
    # and on a dcbrl grid measure `range` between the agents' cells, as `train` does
    drops = world_generators([seed], "channel")
    width = core.spec.width if core is not None else None
    link = Channel(learner.message, m.n_agents, cfg, drops, width,
                   peers=scope_peers(targets, m.n_agents), block=BLOCK)
    hazards = Channel(HAZARD, m.n_agents, cfg, drops, width, block=BLOCK)
    if p.safety == "sensed" and core is None:
        raise ValueError('safety "sensed" needs a dcbrl grid world (GridWorldParallelEnv): '
                         f"{type(env).__name__} gives no obstacle sensing")
    table = fault_table(m.n_agents, faults, finder_field(learner.message),
                        learner.kernel_params.gate.signed)
    liars = _Liars(table, world_generators([seed], "faults")[0],
                   algorithm == "dcbrl", m.n_actions) if faults else None
    history = []
    for e in range(episodes):
        history.append(_episode(env, m, learner, (link, hazards), seed if e == 0 else None,
                                success_fn, max_steps, liars, e))
    return learner, history


@dataclass(frozen=True)
class _Liars:
    """The faulty senders of a training run (SPEC 6.4) and the world's "faults" stream."""

    table: FaultTable
    rng: np.random.Generator
    cases: bool  #: DCBRL's messages are cases <o, a, tv, er>, the baselines' Q-entries
    n_actions: int

    def corrupt(self, episode: int, out: Outgoing) -> None:
        """Rewrite what the faulty senders send this step (world 0), in place."""
        corrupt_world(self.table, episode, self.cases, out.mask[0], out.payload[0],
                      self.n_actions, self.rng)

    def silence(self, episode: int, new: Outgoing) -> None:
        """A silent sender sends no hazard either."""
        silence_hazards(self.table, episode, new.mask[0])


def evaluate_parallel_env(
    env: ParallelEnv,
    learner: Learner,
    episodes: int,
    *,
    seed: int = 0,
    success_fn: SuccessFn | None = None,
    max_steps: int | None = None,
) -> list[Episode]:
    """Greedy evaluation (SPEC 6.1) of a trained `learner` on `env`: `episodes` episodes with
    epsilon = 0 and p_cb = 1 through the learner's own action choice (so the safety mask
    applies), ties drawn from the seed's "evaluation" stream. A copy of the learner acts, and
    nothing is learned, sent or merged: `learner` is unchanged. Episode dicts as in training
    (no messages). The env keeps its own schedule (a `GridWorldParallelEnv` counts these
    episodes towards its phases)."""
    player = acting_copy(learner, True, world_generators([seed], "evaluation"))
    m = space_map(env, "dcbrl")

    def choose(obs: I, keys: F32 | None, acting: Bool, allowed: Bool | None) -> I:
        return player.act(obs, acting, allowed, keys)

    return [_play(env, m, choose, seed if e == 0 else None, success_fn, max_steps)
            for e in range(episodes)]


def _rewards(env: ParallelEnv) -> Any:
    """The `Rewards` of a dcbrl env's scenario (grid or rover), None for a foreign env."""
    inner = getattr(env, "unwrapped", env)
    scenario = getattr(inner, "scenario", None) or getattr(getattr(inner, "core", None),
                                                           "scenario", None)
    return getattr(scenario, "rewards", None)


def _grid(env: ParallelEnv) -> GridWorlds | None:
    """The dcbrl grid behind a `GridWorldParallelEnv` (its targets scope the sharing and its
    obstacles are what safety "sensed" senses), None for a foreign env."""
    core = getattr(getattr(env, "unwrapped", env), "core", None)
    return core if isinstance(core, GridWorlds) else None


def _allowed(m: SpaceMap, core: GridWorlds | None, raw_obs: dict[str, Any]) -> Bool | None:
    """[1, N, A] what safety "sensed" keeps to now (SPEC 6.3): a dcbrl grid's sensing, else the
    env's own ``action_mask``s, else nothing (None)."""
    return core.sensed_mask() if core is not None else m.masks(raw_obs)


def _info_flags(m: SpaceMap, infos: dict[str, dict[str, Any]], key: str) -> Bool:
    """[1, N] the boolean `key` of each agent's info dict (False where absent)."""
    return np.array([[bool(infos.get(a, {}).get(key, False)) for a in m.agents]])


def _episode(
    env: ParallelEnv,
    m: SpaceMap,
    learner: Learner,
    links: tuple[Channel, Channel],
    seed: int | None,
    success_fn: SuccessFn | None,
    max_steps: int | None,
    liars: _Liars | None = None,
    index: int = 0,
) -> Episode:
    """One training episode (the `index`-th): the loop.py step order, then `end_episodes` for
    the one world; `liars` rewrite the faulty senders' messages before the channel.

    On a dcbrl grid world the infos give what the safety rules and outcome "own" read: the
    obstacle hits (``hit_obstacle``), who is at its target (``at_target``) and the failure."""
    link, hazards = links
    core = _grid(env)
    learned = learner.params.safety == "learned"
    raw_obs, infos = env.reset(seed=seed)
    obs, keys = m.read(raw_obs)
    tracker = _Tracker(m, infos)
    hits = interventions = 0
    while env.agents:
        acting = _acting(m, env)
        actions = learner.act(obs, acting, _allowed(m, core, raw_obs), keys)
        raw_next, rewards, terms, truncs, infos = env.step(m.env_actions(actions, acting))
        next_obs, next_keys = m.read(raw_next, obs, keys)
        r, absorbing = tracker.step(acting, rewards, terms, truncs, infos)
        hit = _info_flags(m, infos, "hit_obstacle") & acting
        hits += int(hit.sum())
        next_allowed = _allowed(m, core, raw_next)  # at s', where the target's max runs
        out = learner.learn(obs, actions, r, next_obs, absorbing, acting, hit, next_allowed)
        if liars is not None:  # SPEC 6.4: what the faulty senders send instead
            liars.corrupt(index, out)
        cells = core.pos if core is not None else None  # after the move, as in the loop
        link.send(out.mask & acting, out.payload, cells)
        delivery = link.deliver()
        if learned:  # hazards: a message kind of its own, to every agent (SPEC 6.3)
            new = learner.hazards()
            if liars is not None:
                liars.silence(index, new)
            hazards.send(new.mask & acting, new.payload, cells)
            learner.receive_hazards(hazards.deliver())
        learner.receive(delivery)
        obs, keys, raw_obs = next_obs, next_keys, raw_next
        if max_steps is not None and tracker.cycles >= max_steps:
            tracker.truncated |= _acting(m, env)[0]
            break
    # what is still in flight arrives before the end-of-episode work (SPEC 2), as in the loop
    for delivery, hazard in zip(link.flush(), hazards.flush(), strict=True):
        if learned:
            learner.receive_hazards(hazard)
        learner.receive(delivery)
    success = tracker.success(success_fn)
    reached = _info_flags(m, tracker.infos, "at_target")
    failure = np.array([any(bool(i.get("failure", False)) for i in tracker.infos.values())])
    interventions = int(learner.interventions()[0])
    learner.reset_interventions(np.array([True]))
    learner.end_episodes(np.array([0]), np.array([success]), tracker.returns[None], reached,
                         failure)
    episode = tracker.record(success)
    episode["messages"] = int(link.messages[0] + hazards.messages[0])
    episode["bytes"] = int(link.bytes[0] + hazards.bytes[0])
    episode["hits"], episode["interventions"] = hits, interventions
    link.reset_counts(np.array([True]))
    hazards.reset_counts(np.array([True]))
    return episode


class _Tracker:
    """An episode's per-agent bookkeeping: returns, steps, terminations, last infos."""

    def __init__(self, m: SpaceMap, infos: dict[str, dict[str, Any]]) -> None:
        self.m = m
        n = m.n_agents
        self.returns = np.zeros(n)
        self.steps = np.zeros(n, dtype=np.int64)
        self.terminated = np.zeros(n, dtype=bool)
        self.truncated = np.zeros(n, dtype=bool)
        self.infos: dict[str, dict[str, Any]] = {a: dict(infos.get(a, {})) for a in m.agents}
        self.cycles = 0
        #: the env's latest success verdict (`SUCCESS_KEYS`), None while it gave none
        self.verdict: bool | None = None

    def step(
        self,
        acting: Bool,
        rewards: dict[str, float],
        terms: dict[str, bool],
        truncs: dict[str, bool],
        infos: dict[str, dict[str, Any]],
    ) -> tuple[F, Bool]:
        """Rewards [1, N] and absorbing [1, N] of this step (absorbing = terminated, acting)."""
        r = np.zeros((1, self.m.n_agents))
        absorbing = np.zeros((1, self.m.n_agents), dtype=bool)
        for i, agent in enumerate(self.m.agents):
            if not acting[0, i]:
                continue
            r[0, i] = float(rewards.get(agent, 0.0))
            term, trunc = bool(terms.get(agent, False)), bool(truncs.get(agent, False))
            absorbing[0, i] = term
            self.terminated[i] |= term
            self.truncated[i] |= trunc and not term
            if agent in infos:
                self.infos[agent] = dict(infos[agent])
        self.returns += r[0]
        self.steps += acting[0]
        self.cycles += 1
        verdicts = [_verdict(info) for info in infos.values()]
        given = [v for v in verdicts if v is not None]
        if given:
            self.verdict = all(given)
        return r, absorbing

    def success(self, success_fn: SuccessFn | None) -> bool:
        if success_fn is not None:
            returns = {a: float(x) for a, x in zip(self.m.agents, self.returns, strict=True)}
            return bool(success_fn(self.infos, returns))
        if self.verdict is not None:
            return self.verdict
        return bool(self.terminated.all() and not self.truncated.any())

    def record(self, success: bool) -> Episode:
        return {
            "return": float(self.returns.sum()),
            "returns": {a: float(x) for a, x in zip(self.m.agents, self.returns, strict=True)},
            "steps": int(self.steps.sum()),
            "cycles": self.cycles,
            "success": success,
        }


def _verdict(info: dict[str, Any]) -> bool | None:
    """The env's success verdict in one info dict (`SUCCESS_KEYS`), None when it gives none."""
    for key in SUCCESS_KEYS:
        if key in info:
            return bool(info[key])
    return None


def acting_copy(learner: Learner, greedy: bool,
                generators: Sequence[np.random.Generator]) -> Learner:
    """A copy of `learner` that acts through its own `act` (the one action choice: cases, the
    solver, the safety mask) and leaves `learner` unchanged: greedy (SPEC 6.1: epsilon 0, p_cb
    1) or exploring with the learner's own parameters; its draws (exploration, ties among
    maximal Q, p_cb) come from `generators`, one per world."""
    player = copy.deepcopy(learner)
    if greedy:
        player.kernel_params = player.kernel_params._replace(epsilon=0.0, epsilon_min=0.0,
                                                             p_cb=1.0)
    player.uniforms = UniformStream(generators, player.uniforms.shape)
    return player


def play_episode(
    env: ParallelEnv,
    learner: Learner,
    greedy: bool = True,
    *,
    seed: int | None = None,
    rng: np.random.Generator | None = None,
    success_fn: SuccessFn | None = None,
    max_steps: int | None = None,
) -> Episode:
    """Play one episode without learning, the learner's own action choice on a copy
    (`acting_copy`): greedy, or (greedy=False) exploring as in training; its draws from `rng`,
    else from `seed`'s "evaluation" stream. The safety mask applies as in training.

    Returns the same per-episode dict as `train_parallel_env` (no messages: nothing is sent).
    """
    m = space_map(env, "dcbrl")
    draws = [rng] if rng is not None else world_generators([seed or 0], "evaluation")
    player = acting_copy(learner, greedy, draws)

    def choose(obs: I, keys: F32 | None, acting: Bool, allowed: Bool | None) -> I:
        return player.act(obs, acting, allowed, keys)

    return _play(env, m, choose, seed, success_fn, max_steps)


def _play(env: ParallelEnv, m: SpaceMap,
          choose: Callable[[I, F32 | None, Bool, Bool | None], I],
          seed: int | None, success_fn: SuccessFn | None, max_steps: int | None) -> Episode:
    """One episode in which `choose(obs, keys, acting, allowed)` picks the actions (allowed: the
    sensed mask, `_allowed`) and nothing is learned or sent (greedy evaluation,
    `play_episode`); the per-episode dict of training, no messages."""
    raw_obs, infos = env.reset(seed=seed)
    obs, keys = m.read(raw_obs)
    tracker = _Tracker(m, infos)
    core = _grid(env)
    while env.agents:
        acting = _acting(m, env)
        allowed = _allowed(m, core, raw_obs)
        raw_obs, rewards, terms, truncs, infos = env.step(
            m.env_actions(choose(obs, keys, acting, allowed), acting))
        tracker.step(acting, rewards, terms, truncs, infos)
        obs, keys = m.read(raw_obs, obs, keys)
        if max_steps is not None and tracker.cycles >= max_steps:
            tracker.truncated |= _acting(m, env)[0]
            break
    episode = tracker.record(tracker.success(success_fn))
    episode["messages"], episode["bytes"] = 0, 0
    return episode
