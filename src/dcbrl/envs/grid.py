"""The batched dynamic grid world: B independent worlds of N agents stepped with array operations.

State is held in arrays over worlds and agents (DESIGN.md, "The core is batched"): positions [B, N],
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

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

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
        self._earlier = np.tri(self.n_agents, k=-1, dtype=bool)  # [i, j]: j < i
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
        b = self.n_worlds
        live_w = np.ones(b, dtype=bool) if live is None else live
        acting = ~self.at_target & live_w[:, None]
        proposed = np.where(acting, self.next_cell[self.pos, actions], self.pos)
        # A move into an obstacle is a hit whatever the other agents do: it is decided before
        # collisions, which only undo moves between free cells.
        hit = acting & self.obstacles[self.phase[:, None], proposed]
        if self.scenario.options.collisions:
            proposed = self._resolve_collisions(proposed, acting & ~hit)
        if self.team:
            arrived = self._claim(proposed, acting & ~hit)
        else:
            arrived = acting & ~hit & (proposed == self.targets)
        r = self.rewards
        rewards = np.where(hit, r.obstacle, np.where(arrived, r.target, r.step)) * acting
        self.pos = proposed
        self.at_target |= arrived
        self.t += live_w
        self.returns += rewards
        self.steps += acting
        failure = hit.any(axis=1) & live_w
        done = self.claimed.all(axis=1) if self.team else self.at_target.all(axis=1)
        success = done & ~failure & live_w
        truncated = (self.t >= self.scenario.max_steps) & ~success & ~failure & live_w
        absorbing = acting & (arrived | hit | (failure | success)[:, None])
        return StepResult(
            next_obs=self.observe(),
            rewards=rewards,
            acting=acting,
            absorbing=absorbing,
            hit=hit,
            success=success,
            failure=failure,
            truncated=truncated,
        )

    def _claim(self, proposed: IntArray, moving: BoolArray) -> BoolArray:
        """The "team" rule: [B, N] agents that claim a target cell this step (and mark it).

        An agent claims the target cell it moves onto if the cell is unclaimed and no
        lower-numbered agent moves onto it in the same step.
        """
        k = np.searchsorted(self.target_cells, proposed).clip(max=self.target_cells.size - 1)
        on_target = moving & (self.target_cells[k] == proposed)
        free = ~np.take_along_axis(self.claimed, k, axis=1)
        candidate = on_target & free
        rival = (k[:, :, None] == k[:, None, :]) & candidate[:, None, :] & self._earlier
        arrived: BoolArray = candidate & ~rival.any(axis=2)
        w, i = np.nonzero(arrived)
        self.claimed[w, k[w, i]] = True
        return arrived

    def _resolve_collisions(self, proposed: IntArray, acting: BoolArray) -> IntArray:
        """With collisions on [ours], a move into a cell another agent will hold is undone.

        Agents at a target may share it (in the "team" mode: any target cell). Repeats until no
        two agents hold the same cell (at most N rounds, each undoing at least one move).
        """
        for _ in range(self.n_agents):
            same = proposed[:, :, None] == proposed[:, None, :]
            same &= ~np.eye(self.n_agents, dtype=bool)
            if self.team:
                same &= ~np.isin(proposed, self.target_cells)[:, :, None]
            else:
                same &= proposed[:, :, None] != self.targets[None, :, None]
            clash = same.any(axis=2) & acting & (proposed != self.pos)
            if not clash.any():
                break
            proposed = np.where(clash, self.pos, proposed)
        return proposed
