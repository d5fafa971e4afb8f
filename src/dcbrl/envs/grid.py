"""The dynamic grid world: B independent worlds of N agents; `step_world` is one world's step.

The per-world kernels (`step_world`, `reset_world`, `phase_of`, `observe_world`) read the
scenario's lookup tables as an `EnvSpec` and one world's `WorldState`; the training kernel calls
them directly, and `GridWorlds` (the step-by-step API behind the PettingZoo façade) calls them for
each of its worlds. `GridWorlds` holds the state in arrays over worlds and agents (DESIGN.md, "The
core is batched"): positions [B, N], which agents reached their target [B, N], the step within
the episode [B], the episode index [B] (from which each world's obstacle phase follows), and the
running returns and step counts [B, N]; `GridWorlds.world(b)` is world b's `WorldState` (views).
The rules are SPEC section 1: -100 for moving into an obstacle (the whole team's episode ends, a
failure), +100 for reaching the target (the agent then stops acting), -1 for any other move;
success when every agent is at its target; truncation (a failure) at the step cap.

With the scenario option ``targets = "team"`` (see `dcbrl.envs.scenario`, whose docstring gives
the exact rule) an agent stops at whichever target cell it claims first, a cell being claimed
once per episode ([B, K] array `claimed`), and success is every target cell claimed. The default
``"own"`` rule is the code path above, unchanged.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass, replace
from typing import Any, NamedTuple

import numpy as np

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import F32, Bool, F, I
from dcbrl.envs.features import agent_code, encode_agent
from dcbrl.envs.scenario import MOVES, Scenario


class EnvSpec(NamedTuple):
    """A scenario's lookup tables, what the kernels read (`GridWorlds.spec`, never changed)."""

    starts: I  #: [N] start cell of each agent
    targets: I  #: [N] own target cell of each agent
    target_cells: I  #: [K] the distinct target cells, sorted ("team" targets)
    team: bool  #: targets = "team": any unclaimed target cell stops an agent
    collisions: bool  #: moves into a cell another agent will hold are undone [ours]
    next_cell: I  #: [S, A] the cell reached by action a from s (off the grid: stays)
    obstacles: Bool  #: [P, S] obstacle cells of each phase
    phase_starts: I  #: [P] first episode of each phase
    codes: I  #: [P, S] neighbour code of each cell, or [1, 0] when o^p is the cell alone
    r_obstacle: float  #: reward of a move into an obstacle (-100)
    r_target: float  #: reward of reaching the target (+100)
    r_step: float  #: reward of any other move (-1)
    max_steps: int  #: the step cap of an episode (truncation)
    height: int  #: grid rows
    width: int  #: grid columns
    feature_radix: I  #: [D] mixed radix of the feature index (SPEC 6.5), or [0]: no features
    feature_max_distance: int  #: the clip of the distance feature


class WorldState(NamedTuple):
    """One world's episode state, arrays [N] unless marked; `GridWorlds` holds them over B."""

    pos: I  #: cell of each agent
    at_target: Bool  #: reached its target (no longer acting)
    claimed: Bool  #: [K] target cells claimed this episode ("team")
    t: I  #: [1] step within the episode
    episode: I  #: [1] episode index (the obstacle phase follows from it)
    returns: F  #: episode return of each agent
    steps: I  #: steps each agent took this episode


class StepOut(NamedTuple):
    """What `step_world` writes, one world's arrays [N]."""

    rewards: F
    acting: Bool  #: the agent moved this step (it had not reached its target)
    absorbing: Bool  #: no further action after this transition (arrived, hit, episode over)
    hit: Bool  #: moved into an obstacle
    arrived: Bool  #: reached its target this step
    proposed: I  #: work array: the cell each move proposes, before collisions


@jit_inline
def step_out(n_agents: int) -> StepOut:
    """Zeroed `StepOut` arrays for N agents."""
    return StepOut(np.zeros(n_agents), np.zeros(n_agents, np.bool_), np.zeros(n_agents, np.bool_),
                   np.zeros(n_agents, np.bool_), np.zeros(n_agents, np.bool_),
                   np.zeros(n_agents, np.int64))


@jit_inline
def phase_of(env: EnvSpec, episode: int) -> int:
    """The obstacle phase of an episode [paper: pre-defined schedule]."""
    return int(np.searchsorted(env.phase_starts, episode, side="right")) - 1


@jit_inline
def observe_world(env: EnvSpec, pos: I, phase: int, obs: I) -> None:
    """o^p of one world's agents into obs [N]: the cell, times 256 plus the neighbour code when
    the scenario observes neighbours; with features the exact index of the agent's feature
    vector (`dcbrl.envs.features.agent_code`, towards its own target)."""
    codes = env.codes
    if env.feature_radix.shape[0] > 0:
        for n in range(pos.shape[0]):
            obs[n] = agent_code(pos[n], env.targets[n], env.obstacles, phase, env.height,
                                env.width, env.feature_max_distance, env.feature_radix)
    elif codes.shape[1] == 0:
        for n in range(pos.shape[0]):
            obs[n] = pos[n]
    else:
        for n in range(pos.shape[0]):
            obs[n] = pos[n] * 256 + codes[phase, pos[n]]


@jit_inline
def observe_keys_world(env: EnvSpec, pos: I, phase: int, obs: I, keys: F32) -> None:
    """`observe_world` into obs [N], and with keys [N, D] of D > 0 (``observation =
    "features"``) each agent's feature vector as float32 (`dcbrl.envs.features.encode_agent`):
    the vector o^p that similarity RETRIEVE reads (SPEC 6.5)."""
    observe_world(env, pos, phase, obs)
    if keys.shape[1] > 0:
        for n in range(pos.shape[0]):
            encode_agent(pos[n], env.targets[n], env.obstacles, phase, env.height, env.width,
                         env.feature_max_distance, keys[n])


@jit
def new_world_state(env: EnvSpec) -> WorldState:
    """A world's episode state at its starts (episode 0)."""
    n_agents = env.starts.shape[0]
    return WorldState(env.starts.copy(), np.zeros(n_agents, np.bool_),
                      np.zeros(env.target_cells.shape[0], np.bool_), np.zeros(1, np.int64),
                      np.zeros(1, np.int64), np.zeros(n_agents), np.zeros(n_agents, np.int64))


@jit_inline
def sensed_mask_world(env: EnvSpec, pos: I, phase: int, allowed: Bool) -> None:
    """Safety "sensed" (SPEC 6.3): allowed [N, A] is False for each move into a cell that is an
    obstacle now (the 4 neighbours' obstacle bits of this phase); a move off the grid, which
    leaves the agent where it is, stays allowed, so an allowed action always exists."""
    next_cell, obstacles = env.next_cell, env.obstacles
    for n in range(pos.shape[0]):
        for a in range(allowed.shape[1]):
            allowed[n, a] = not obstacles[phase, next_cell[pos[n], a]]


def share_targets(env: EnvSpec, share_scope: str) -> I | None:
    """The targets that define the sharing scope (SPEC 2, `comms.channel.scope_peers`): each
    agent's own target under "same-target", none (every agent) under "all" or team targets."""
    return env.targets if share_scope == "same-target" and not env.team else None


@jit_inline
def reset_world(env: EnvSpec, s: WorldState) -> None:
    """Start an episode in one world (its `episode` index set by the caller): agents at start."""
    s.pos[:] = env.starts
    s.at_target[:] = False
    s.claimed[:] = False
    s.t[0] = 0
    s.returns[:] = 0.0
    s.steps[:] = 0


@dataclass(frozen=True)
class StepResult:
    """What one step of B worlds returns. Arrays are [B, N] unless marked [B].

    ``next_obs`` is the observation after the move, before any reset: the s' of the transition.
    ``absorbing`` marks transitions after which the agent takes no further action in this episode
    (it reached its target, or the episode ended by success or failure); truncation is not
    absorbing.
    """

    next_obs: I
    rewards: F
    acting: Bool
    absorbing: Bool
    hit: Bool
    success: Bool  # [B]
    failure: Bool  # [B] an agent hit an obstacle
    truncated: Bool  # [B] step cap reached without success or failure

    @property
    def ended(self) -> Bool:
        """[B] worlds whose episode is over after this step."""
        return self.success | self.failure | self.truncated


class GridWorlds:
    """B worlds of one scenario; `step` moves every acting agent of every world at once."""

    def __init__(self, scenario: Scenario, n_worlds: int) -> None:
        self.scenario = scenario
        self.n_worlds = n_worlds
        sc = scenario
        h, w = sc.height, sc.width
        self.n_agents = sc.n_agents
        self.starts = np.array([sc.index(a.start) for a in sc.agents], dtype=np.int64)
        self.targets = np.array([sc.index(a.target) for a in sc.agents], dtype=np.int64)
        self.team = sc.team_targets
        #: [K] the distinct target cells (sorted indices), and which are claimed [B, K] ("team").
        self.target_cells = np.array([sc.index(c) for c in sc.target_cells], dtype=np.int64)
        self.claimed = np.zeros((n_worlds, self.target_cells.size), dtype=bool)
        self.obstacles = sc.obstacle_masks  # [P, S]
        self.phase_starts = np.array(sc.phase_starts, dtype=np.int64)
        self.rewards = sc.rewards
        # next_cell[s, a]: the cell reached by action a from s; a move off the grid stays [ours].
        cells = np.arange(sc.n_cells)
        rows, cols = cells // w, cells % w
        self.next_cell = np.empty((sc.n_cells, sc.n_actions), dtype=np.int64)
        for a, (dr, dc) in enumerate(MOVES[: sc.n_actions]):
            nr, nc = rows + dr, cols + dc
            inside = (nr >= 0) & (nr < h) & (nc >= 0) & (nc < w)
            self.next_cell[:, a] = np.where(inside, nr * w + nc, cells)
        neighbours = sc.options.observation == "cell+neighbors"
        self.neighbour_code = self._neighbour_codes() if neighbours else None
        #: what the kernels read of the scenario
        self.spec = self._spec()
        self.pos = np.zeros((n_worlds, self.n_agents), dtype=np.int64)
        self.at_target = np.zeros((n_worlds, self.n_agents), dtype=bool)
        self.t = np.zeros(n_worlds, dtype=np.int64)
        self.episode = np.zeros(n_worlds, dtype=np.int64)
        self.returns = np.zeros((n_worlds, self.n_agents), dtype=np.float64)
        self.steps = np.zeros((n_worlds, self.n_agents), dtype=np.int64)

    @functools.cached_property
    def _worlds(self) -> list[WorldState]:
        """Each world's `WorldState` views, made on first use (the arrays are written, never
        replaced), as `dcbrl.learners.team.Team` makes its own."""
        return [WorldState(self.pos[w], self.at_target[w], self.claimed[w], self.t[w : w + 1],
                           self.episode[w : w + 1], self.returns[w], self.steps[w])
                for w in range(self.n_worlds)]

    def __getstate__(self) -> dict[str, Any]:
        """A copy's or a pickle's state, without the views (copied, they would be arrays of
        their own, no longer the copy's state); the copy makes its own on first use."""
        state = self.__dict__.copy()
        state.pop("_worlds", None)
        return state

    def _neighbour_codes(self) -> I:
        """[P, S] 8-bit code of which of the 8 surrounding cells are obstacles or off the grid."""
        sc = self.scenario
        h, w = sc.height, sc.width
        codes = np.zeros((len(sc.phases), sc.n_cells), dtype=np.int64)
        offsets = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
        for s in range(sc.n_cells):
            r, c = divmod(s, w)
            for bit, (dr, dc) in enumerate(offsets):
                nr, nc = r + dr, c + dc
                blocked = not (0 <= nr < h and 0 <= nc < w) or self.obstacles[:, nr * w + nc]
                codes[:, s] |= np.where(blocked, 1 << bit, 0)
        return codes

    def _spec(self) -> EnvSpec:
        """The scenario's lookup tables as the kernels read them."""
        r = self.rewards
        none = np.zeros((1, 0), np.int64)
        codes = self.neighbour_code if self.neighbour_code is not None else none
        return EnvSpec(self.starts, self.targets, self.target_cells, self.team,
                       self.scenario.options.collisions, self.next_cell, self.obstacles,
                       self.phase_starts, codes, float(r.obstacle), float(r.target), float(r.step),
                       self.scenario.max_steps, *self._feature_spec())

    def _feature_spec(self) -> tuple[int, int, I, int]:
        """EnvSpec's grid and feature fields (height, width, radix, clip); radix [0]: cells."""
        sc, layout = self.scenario, self.scenario.feature_layout
        if layout is None:
            return sc.height, sc.width, np.zeros(0, np.int64), 0
        return sc.height, sc.width, layout.radix, layout.max_distance

    def world(self, w: int) -> WorldState:
        """World w's state arrays (views: the kernels write into this object's arrays)."""
        return self._worlds[w]

    # ---- observations and the schedule ---------------------------------------------------------
    @property
    def phase(self) -> I:
        """[B] obstacle phase of each world, from its own episode count [paper: pre-defined]:
        `phase_of` of every world at once."""
        at: I = np.searchsorted(self.spec.phase_starts, self.episode, side="right") - 1
        return at.astype(np.int64)

    def observe(self, pos: I | None = None) -> I:
        """o^p of every agent [B, N]: the cell index, with the neighbour code if enabled."""
        p = self.pos if pos is None else pos
        spec, out, phase = self.spec, np.empty_like(p), self.phase
        for w in range(p.shape[0]):
            observe_world(spec, p[w], int(phase[w]), out[w])
        return out

    def sensed_mask(self) -> Bool:
        """[B, N, A] the moves safety "sensed" leaves each agent now (`sensed_mask_world`); the
        PettingZoo façade's action mask."""
        spec, phase = self.spec, self.phase
        out = np.ones((self.n_worlds, self.n_agents, spec.next_cell.shape[1]), dtype=bool)
        for w in range(self.n_worlds):
            sensed_mask_world(spec, self.pos[w], int(phase[w]), out[w])
        return out

    def reset(self) -> I:
        """Start episode 0 in every world; returns the observations [B, N]."""
        self.episode[:] = 0
        self.reset_worlds(np.ones(self.n_worlds, dtype=bool), advance=False)
        return self.observe()

    def reset_worlds(self, mask: Bool, advance: bool = True) -> I:
        """Start the next episode in the worlds of `mask` (automatic reset); returns all obs."""
        spec = self.spec
        for w in np.flatnonzero(mask):
            self.episode[w] += advance
            reset_world(spec, self.world(int(w)))
        return self.observe()

    # ---- dynamics ------------------------------------------------------------------------------
    def step(self, actions: I, live: Bool | None = None) -> StepResult:
        """Move every acting agent of the `live` worlds (default all) by its action [B, N]."""
        b, n = self.pos.shape
        live_w = np.ones(b, dtype=bool) if live is None else live
        out = StepResult(
            next_obs=self.pos, rewards=np.zeros((b, n)), acting=np.zeros((b, n), dtype=bool),
            absorbing=np.zeros((b, n), dtype=bool), hit=np.zeros((b, n), dtype=bool),
            success=np.zeros(b, dtype=bool), failure=np.zeros(b, dtype=bool),
            truncated=np.zeros(b, dtype=bool),
        )
        spec, phase = self.spec, self.phase
        arrived, proposed = np.zeros(n, dtype=bool), np.zeros(n, dtype=np.int64)
        for w in range(b):
            if not live_w[w]:
                continue
            moved = StepOut(out.rewards[w], out.acting[w], out.absorbing[w], out.hit[w], arrived,
                            proposed)
            out.success[w], out.failure[w], out.truncated[w] = step_world(
                spec, self.world(w), actions[w], int(phase[w]), moved)
        return replace(out, next_obs=self.observe())


@jit_inline
def step_world(env: EnvSpec, s: WorldState, actions: I, phase: int, out: StepOut
               ) -> tuple[bool, bool, bool]:
    """One step of one world (SPEC section 1): every acting agent moves at once.

    An agent moving into an obstacle hits it (-100; the team's episode ends, a failure); one
    reaching its target (+100) stops there; any other move costs -1. Collisions (an option) undo
    moves into a cell another agent will hold. Writes `out`; returns (success, failure, truncated).
    """
    # the arrays as locals: reading a NamedTuple's array field in a loop costs a reference count
    pos, at_target, acting, hit, arrived = s.pos, s.at_target, out.acting, out.hit, out.arrived
    rewards, absorbing, returns, steps = out.rewards, out.absorbing, s.returns, s.steps
    next_cell, obstacles, targets = env.next_cell, env.obstacles, env.targets
    n_agents = pos.shape[0]
    # the proposed moves, beside the cells held now (collisions compare the two)
    proposed = out.proposed
    for n in range(n_agents):
        proposed[n] = pos[n]
        acting[n] = not at_target[n]
        if acting[n]:
            proposed[n] = next_cell[pos[n], actions[n]]
        # a move into an obstacle is a hit whatever the others do: decided before collisions
        hit[n] = acting[n] and obstacles[phase, proposed[n]]
    if env.collisions:
        _resolve_collisions(proposed, pos, acting & ~hit, targets, env.target_cells, env.team)
    if env.team:
        _claim(proposed, acting & ~hit, s.claimed, env.target_cells, arrived)
    else:
        for n in range(n_agents):
            arrived[n] = acting[n] and not hit[n] and proposed[n] == targets[n]
    failure = False
    for n in range(n_agents):
        rewards[n] = 0.0
        if acting[n]:
            rewards[n] = env.r_obstacle if hit[n] else (env.r_target if arrived[n] else env.r_step)
        pos[n] = proposed[n]
        at_target[n] |= arrived[n]
        returns[n] += rewards[n]
        steps[n] += acting[n]
        failure |= hit[n]
    s.t[0] += 1
    done = True  # every target claimed ("team") or every agent at its own (loops: no counts)
    if env.team:
        for k in range(s.claimed.shape[0]):
            done &= s.claimed[k]
    else:
        for n in range(n_agents):
            done &= at_target[n]
    success = done and not failure
    truncated = bool(s.t[0] >= env.max_steps) and not success and not failure
    for n in range(n_agents):
        absorbing[n] = acting[n] and (arrived[n] or hit[n] or failure or success)
    return success, failure, truncated


@jit
def _claim(proposed: I, moving: Bool, claimed: Bool, target_cells: I,
           arrived: Bool) -> None:
    """The "team" rule: which agents claim a target cell this step (into `arrived`; the cell is
    marked claimed). An agent claims the target cell it moves onto if the cell is unclaimed and
    no lower-numbered agent moves onto it in the same step.
    """
    n_agents = proposed.shape[0]
    k = np.minimum(np.searchsorted(target_cells, proposed), target_cells.shape[0] - 1)
    candidate = np.zeros(n_agents, dtype=np.bool_)
    for i in range(n_agents):
        candidate[i] = moving[i] and target_cells[k[i]] == proposed[i] and not claimed[k[i]]
    for i in range(n_agents):
        arrived[i] = candidate[i]
        for j in range(i):
            if candidate[j] and k[j] == k[i]:
                arrived[i] = False
    for i in range(n_agents):
        if arrived[i]:
            claimed[k[i]] = True


@jit
def _resolve_collisions(
    proposed: I, pos: I, moving: Bool, targets: I,
    target_cells: I, team: bool,
) -> None:
    """With collisions on [ours], a move into a cell another agent will hold is undone.

    Agents at a target may share it (in the "team" mode: any target cell). Repeats until no two
    agents hold the same cell (at most N rounds, each undoing at least one move).
    """
    n_agents = proposed.shape[0]
    clash = np.zeros(n_agents, dtype=np.bool_)
    for _ in range(n_agents):
        for i in range(n_agents):
            shared_ok = (proposed[i] in target_cells) if team else proposed[i] == targets[i]
            clash[i] = False
            if moving[i] and proposed[i] != pos[i] and not shared_ok:
                for j in range(n_agents):
                    clash[i] |= j != i and proposed[j] == proposed[i]
        if not clash.any():
            break
        for i in range(n_agents):
            if clash[i]:
                proposed[i] = pos[i]
