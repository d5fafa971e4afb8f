"""The dynamic grid world: B independent worlds of N agents; `step_world` is one world's step.

`step_world` is a compiled kernel; the training kernel calls it directly, and `GridWorlds.step`
(the step-by-step API behind the PettingZoo façade) calls it for each of its worlds. State is
held in arrays over worlds and agents (DESIGN.md, "The core is batched"): positions [B, N],
which agents reached their target [B, N], the step within the episode [B], the episode index [B]
(from which each world's obstacle phase follows), and the running returns and step counts [B, N].
The rules are SPEC section 1: -100 for moving into an obstacle (the whole team's episode ends, a
failure), +100 for reaching the target (the agent then stops acting), -1 for any other move;
success when every agent is at its target; truncation (a failure) at the step cap.

With the scenario option ``targets = "team"`` (see `dcbrl.envs.scenario`, whose docstring gives
the exact rule) an agent stops at whichever target cell it claims first, a cell being claimed
once per episode ([B, K] array `claimed`), and success is every target cell claimed. The default
``"own"`` rule is the code path above, unchanged.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit
from dcbrl.envs.scenario import MOVES, Scenario

IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class StepResult:
    """What one step of B worlds returns. Arrays are [B, N] unless marked [B].

    ``next_obs`` is the observation after the move, before any reset: the s' of the transition.
    ``absorbing`` marks transitions after which the agent takes no further action in this episode
    (it reached its target, or the episode ended by success or failure); truncation is not
    absorbing.
    """

    next_obs: IntArray
    rewards: FloatArray
    acting: BoolArray
    absorbing: BoolArray
    hit: BoolArray
    success: BoolArray  # [B]
    failure: BoolArray  # [B] an agent hit an obstacle
    truncated: BoolArray  # [B] step cap reached without success or failure

    @property
    def ended(self) -> BoolArray:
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
        self.neighbour_code = self._neighbour_codes() if sc.options.observation != "cell" else None
        self.pos = np.zeros((n_worlds, self.n_agents), dtype=np.int64)
        self.at_target = np.zeros((n_worlds, self.n_agents), dtype=bool)
        self.t = np.zeros(n_worlds, dtype=np.int64)
        self.episode = np.zeros(n_worlds, dtype=np.int64)
        self.returns = np.zeros((n_worlds, self.n_agents), dtype=np.float64)
        self.steps = np.zeros((n_worlds, self.n_agents), dtype=np.int64)

    def _neighbour_codes(self) -> NDArray[np.int64]:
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

    # ---- observations and the schedule ---------------------------------------------------------
    @property
    def phase(self) -> IntArray:
        """[B] obstacle phase of each world, from its own episode count [paper: pre-defined]."""
        return np.searchsorted(self.phase_starts, self.episode, side="right") - 1

    def observe(self, pos: IntArray | None = None) -> IntArray:
        """o^p of every agent [B, N]: the cell index, with the neighbour code if enabled."""
        p = self.pos if pos is None else pos
        if self.neighbour_code is None:
            return p.copy()
        return p * 256 + self.neighbour_code[self.phase[:, None], p]

    def reset(self) -> IntArray:
        """Start episode 0 in every world; returns the observations [B, N]."""
        self.episode[:] = 0
        self.reset_worlds(np.ones(self.n_worlds, dtype=bool), advance=False)
        return self.observe()

    def reset_worlds(self, mask: BoolArray, advance: bool = True) -> IntArray:
        """Start the next episode in the worlds of `mask` (automatic reset); returns all obs."""
        if advance:
            self.episode[mask] += 1
        self.pos[mask] = self.starts
        self.at_target[mask] = False
        self.claimed[mask] = False
        self.t[mask] = 0
        self.returns[mask] = 0.0
        self.steps[mask] = 0
        return self.observe()

    # ---- dynamics ------------------------------------------------------------------------------
    def step(self, actions: IntArray, live: BoolArray | None = None) -> StepResult:
        """Move every acting agent of the `live` worlds (default all) by its action [B, N]."""
        b, n = self.pos.shape
        live_w = np.ones(b, dtype=bool) if live is None else live
        out = StepResult(
            next_obs=self.pos, rewards=np.zeros((b, n)), acting=np.zeros((b, n), dtype=bool),
            absorbing=np.zeros((b, n), dtype=bool), hit=np.zeros((b, n), dtype=bool),
            success=np.zeros(b, dtype=bool), failure=np.zeros(b, dtype=bool),
            truncated=np.zeros(b, dtype=bool),
        )
        phase = self.phase
        r = self.rewards
        arrived = np.zeros(n, dtype=bool)
        for w in range(b):
            if not live_w[w]:
                continue
            out.success[w], out.failure[w], out.truncated[w] = step_world(
                self.pos[w], self.at_target[w], self.claimed[w], self.t[w : w + 1],
                self.returns[w], self.steps[w], actions[w], int(phase[w]), self.next_cell,
                self.obstacles, self.targets, self.target_cells, self.team,
                self.scenario.options.collisions, float(r.obstacle), float(r.target),
                float(r.step), self.scenario.max_steps, out.rewards[w], out.acting[w],
                out.absorbing[w], out.hit[w], arrived,
            )
        return replace(out, next_obs=self.observe())


@jit
def step_world(
    pos: IntArray, at_target: BoolArray, claimed: BoolArray, t: IntArray,
    returns: FloatArray, steps: IntArray, actions: IntArray, phase: int,
    next_cell: IntArray, obstacles: BoolArray, targets: IntArray, target_cells: IntArray,
    team: bool, collisions: bool, r_obstacle: float, r_target: float, r_step: float,
    max_steps: int, rewards: FloatArray, acting: BoolArray, absorbing: BoolArray, hit: BoolArray,
    arrived: BoolArray,
) -> tuple[bool, bool, bool]:
    """One step of one world (SPEC section 1): every acting agent moves at once.

    An agent moving into an obstacle hits it (-100; the team's episode ends, a failure); one
    reaching its target (+100) stops there; any other move costs -1. Collisions (an option) undo
    moves into a cell another agent will hold. Outputs [N]: rewards, acting, absorbing, hit,
    arrived (reached its target this step). Returns (success, failure, truncated).
    """
    n_agents = pos.shape[0]
    # collisions compare the proposed moves with the cells held now: only they need a copy
    proposed = pos.copy() if collisions else pos
    for n in range(n_agents):
        acting[n] = not at_target[n]
        if acting[n]:
            proposed[n] = next_cell[pos[n], actions[n]]
        # a move into an obstacle is a hit whatever the others do: decided before collisions
        hit[n] = acting[n] and obstacles[phase, proposed[n]]
    if collisions:
        _resolve_collisions(proposed, pos, acting & ~hit, targets, target_cells, team)
    if team:
        _claim(proposed, acting & ~hit, claimed, target_cells, arrived)
    else:
        for n in range(n_agents):
            arrived[n] = acting[n] and not hit[n] and proposed[n] == targets[n]
    failure = False
    for n in range(n_agents):
        rewards[n] = 0.0
        if acting[n]:
            rewards[n] = r_obstacle if hit[n] else (r_target if arrived[n] else r_step)
        pos[n] = proposed[n]
        at_target[n] |= arrived[n]
        returns[n] += rewards[n]
        steps[n] += acting[n]
        failure |= hit[n]
    t[0] += 1
    done = bool(claimed.all()) if team else bool(at_target.all())
    success = done and not failure
    truncated = bool(t[0] >= max_steps) and not success and not failure
    for n in range(n_agents):
        absorbing[n] = acting[n] and (arrived[n] or hit[n] or failure or success)
    return success, failure, truncated


@jit
def _claim(proposed: IntArray, moving: BoolArray, claimed: BoolArray, target_cells: IntArray,
           arrived: BoolArray) -> None:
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
    proposed: IntArray, pos: IntArray, moving: BoolArray, targets: IntArray,
    target_cells: IntArray, team: bool,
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
