"""The batched grid-world core (SPEC section 1): hand-worked dynamics and property tests.

The property tests compare the core with a plain one-world, one-agent-at-a-time reference written
from the SPEC's rules, on random valid scenarios and random actions.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dcbrl.envs.grid import GridWorlds, StepResult, phase_of
from dcbrl.envs.scenario import MOVES, Scenario, ScenarioError, load_scenario, parse_scenario

UP, DOWN, LEFT, RIGHT, STAY = range(5)


def scenario(**kw: Any) -> Scenario:
    """A small scenario: 3 x 3, one agent from the top-left to the bottom-right, no obstacles."""
    data: dict[str, Any] = {
        "width": 3,
        "height": 3,
        "max_steps": 10,
        "agents": [{"start": [0, 0], "target": [2, 2]}],
        "phases": [{"episodes": 1, "obstacles": []}],
    }
    data.update(kw)
    return parse_scenario(data)


def one(sc: Scenario) -> GridWorlds:
    env = GridWorlds(sc, 1)
    env.reset()
    return env


def act(env: GridWorlds, *actions: int) -> StepResult:
    return env.step(np.array([actions], dtype=np.int64))


# ---- hand-worked dynamics on the paper preset ---------------------------------------------------


@pytest.fixture
def paper() -> GridWorlds:
    return one(load_scenario("paper"))


def test_reset_puts_agents_on_their_starts(paper: GridWorlds) -> None:
    assert paper.observe().tolist() == [[0, 4]]  # (0,0) and (0,4) on the 5 x 5 grid
    assert paper.phase.tolist() == [0]
    assert not paper.at_target.any() and paper.t.tolist() == [0]


def test_step_reward_and_moves(paper: GridWorlds) -> None:
    res = act(paper, DOWN, LEFT)  # agent 0 (0,0) -> (1,0); agent 1 (0,4) -> (0,3)
    assert res.next_obs.tolist() == [[5, 3]]
    assert res.rewards.tolist() == [[-1.0, -1.0]]
    assert res.acting.all() and not res.absorbing.any() and not res.ended.any()
    assert paper.returns.tolist() == [[-1.0, -1.0]] and paper.steps.tolist() == [[1, 1]]


def test_off_grid_move_stays_and_costs_a_step(paper: GridWorlds) -> None:
    res = act(paper, UP, RIGHT)  # both would leave the grid
    assert res.next_obs.tolist() == [[0, 4]]
    assert res.rewards.tolist() == [[-1.0, -1.0]]
    res = act(paper, LEFT, UP)
    assert res.next_obs.tolist() == [[0, 4]]


def test_obstacle_hit_is_minus_100_and_ends_the_episode_for_all(paper: GridWorlds) -> None:
    act(paper, DOWN, DOWN)  # (1,0), (1,4)
    res = act(paper, RIGHT, DOWN)  # agent 0 -> (1,1); agent 1 -> (2,4)
    res = act(paper, DOWN, DOWN)  # agent 0 -> (2,1): obstacle; agent 1 -> (3,4)
    assert res.rewards.tolist() == [[-100.0, -1.0]]
    assert res.hit.tolist() == [[True, False]]
    assert res.failure.tolist() == [True] and not res.success.any() and not res.truncated.any()
    assert res.absorbing.tolist() == [[True, True]]  # the whole team terminates
    assert paper.returns.tolist() == [[-102.0, -3.0]]


def test_target_is_plus_100_then_the_agent_stops_acting(paper: GridWorlds) -> None:
    for a0, a1 in [(DOWN, DOWN)] * 4 + [(RIGHT, UP)]:
        act(paper, a0, a1)  # agent 0 down column 0 to (4,0), then (4,1); agent 1 to (3,4)
    res = act(paper, RIGHT, UP)  # agent 0 reaches the target (4,2) after 6 moves
    assert res.rewards.tolist() == [[100.0, -1.0]]
    assert res.absorbing.tolist() == [[True, False]] and not res.ended.any()
    assert paper.at_target.tolist() == [[True, False]]
    assert paper.returns[0, 0] == 100.0 - 5
    for a in (UP, LEFT, RIGHT):  # whatever it is told, it no longer moves and gets 0
        res = act(paper, a, DOWN)
        assert res.acting.tolist() == [[False, True]]
        assert res.rewards[0, 0] == 0.0 and res.next_obs[0, 0] == 22
    assert paper.steps[0, 0] == 6
    # agent 1 is at (4,4) after three downs from (2,4); two lefts reach the target
    act(paper, UP, LEFT)
    res = act(paper, UP, LEFT)
    assert res.rewards.tolist() == [[0.0, 100.0]]
    assert res.success.tolist() == [True] and not res.failure.any()
    assert res.absorbing.tolist() == [[False, True]]  # agent 0 was no longer acting


def test_truncation_at_exactly_max_steps(paper: GridWorlds) -> None:
    for t in range(1, 100):
        res = act(paper, UP, UP)  # both bump into the top edge forever
        assert not res.ended.any(), t
    res = act(paper, UP, UP)
    assert paper.t.tolist() == [100]
    assert res.truncated.tolist() == [True]
    assert not res.success.any() and not res.failure.any()
    assert not res.absorbing.any()  # truncation is not absorbing
    assert paper.returns.tolist() == [[-100.0, -100.0]]


def test_an_agent_arriving_on_the_last_step_is_terminated_the_other_truncated() -> None:
    env = one(scenario(max_steps=4, agents=[{"start": [0, 0], "target": [2, 2]}] * 2))
    for _ in range(3):
        act(env, DOWN if env.pos[0, 0] < 6 else RIGHT, UP)
    res = act(env, RIGHT, UP)  # agent 0: down, down, right, right: arrives at step 4
    assert res.rewards.tolist() == [[100.0, -1.0]]
    assert res.truncated.tolist() == [True] and res.absorbing.tolist() == [[True, False]]


# ---- the phase schedule -------------------------------------------------------------------------


def test_phases_switch_at_exactly_the_configured_episodes() -> None:
    sc = scenario(
        phases=[
            {"episodes": 2, "obstacles": []},
            {"episodes": 3, "obstacles": [[1, 1]]},
            {"episodes": 1, "obstacles": [[0, 1]]},
        ]
    )
    env = GridWorlds(sc, 2)
    env.reset()
    seen = [env.phase.tolist()]
    for _ in range(7):
        env.reset_worlds(np.ones(2, dtype=bool))
        seen.append(env.phase.tolist())
        # every world's phase at once is the kernels' phase_of of each
        assert seen[-1] == [phase_of(env.spec, int(e)) for e in env.episode]
    # episodes 0-1 phase 0, 2-4 phase 1, 5 phase 2, and the last phase stays after the schedule
    assert [p[0] for p in seen] == [0, 0, 1, 1, 1, 2, 2, 2]
    assert all(p[0] == p[1] for p in seen)
    env.reset()
    env.reset_worlds(np.array([True, False]))  # only world 0 advances
    env.reset_worlds(np.array([True, False]))
    assert env.episode.tolist() == [2, 0] and env.phase.tolist() == [1, 0]
    res = env.step(np.array([[RIGHT], [RIGHT]]))  # (0,1) is an obstacle only in phases[2]
    assert res.hit.tolist() == [[False], [False]]
    res = env.step(np.array([[DOWN], [DOWN]]))  # (1,1) is one in phases[1] (world 0's phase)
    assert res.hit.tolist() == [[True], [False]] and res.failure.tolist() == [True, False]


def test_paper_schedule_changes_phase_at_episodes_1000_and_2000() -> None:
    env = one(load_scenario("paper"))
    phases = []
    for _ in range(3001):
        phases.append(int(env.phase[0]))
        env.reset_worlds(np.ones(1, dtype=bool))
    assert phases.index(1) == 1000 and phases.index(2) == 2000
    assert phases.count(0) == phases.count(1) == 1000 and phases[-1] == 2
    env.reset()
    assert env.episode.tolist() == [0] and env.phase.tolist() == [0]  # reset starts over
    env.episode[:] = 2000
    env.reset_worlds(np.ones(1, dtype=bool), advance=False)
    act(env, DOWN, DOWN)
    res = act(env, DOWN, DOWN)  # phase 3 closes column 0 at (2,0)
    assert res.hit.tolist() == [[True, False]]


# ---- the live mask and collisions ---------------------------------------------------------------


def test_worlds_outside_the_live_mask_do_not_move() -> None:
    env = GridWorlds(scenario(), 2)
    env.reset()
    res = env.step(np.array([[DOWN], [DOWN]]), live=np.array([True, False]))
    assert res.next_obs.tolist() == [[3], [0]]
    assert res.rewards.tolist() == [[-1.0], [0.0]] and res.acting.tolist() == [[True], [False]]
    assert env.t.tolist() == [1, 0] and not res.ended[1]


def two_agents(collisions: bool, **kw: Any) -> GridWorlds:
    """3 x 3, agents at (0,0) and (0,2), both aiming at (2,1)."""
    agents = [{"start": [0, 0], "target": [2, 1]}, {"start": [0, 2], "target": [2, 1]}]
    return one(scenario(agents=agents, options={"collisions": collisions}, **kw))


def test_without_collisions_agents_share_cells() -> None:
    env = two_agents(collisions=False)
    res = act(env, RIGHT, LEFT)  # both into (0,1)
    assert res.next_obs.tolist() == [[1, 1]] and res.rewards.tolist() == [[-1.0, -1.0]]


def test_collisions_undo_moves_into_the_same_cell() -> None:
    env = two_agents(collisions=True)
    res = act(env, RIGHT, LEFT)  # both into (0,1): both undone, the move still costs a step
    assert res.next_obs.tolist() == [[0, 2]] and res.rewards.tolist() == [[-1.0, -1.0]]
    act(env, RIGHT, DOWN)  # agent 0 -> (0,1); agent 1 -> (1,2)
    res = act(env, DOWN, UP)  # agent 0 -> (1,1); agent 1 -> (0,2)
    assert res.next_obs.tolist() == [[4, 2]]
    res = act(env, RIGHT, DOWN)  # agent 0 into (1,2) where agent 1 arrives: both undone
    assert res.next_obs.tolist() == [[4, 2]]


def test_collisions_undo_a_move_into_a_staying_agent_and_chains() -> None:
    agents = [
        {"start": [0, 0], "target": [2, 2]},
        {"start": [0, 1], "target": [2, 2]},
        {"start": [0, 2], "target": [2, 2]},
    ]
    env = one(scenario(agents=agents, options={"collisions": True}))
    # agent 2 bumps into the edge (stays); agent 1 moves into it (undone); then agent 0, which
    # moved into agent 1's cell, is undone in the next round
    res = act(env, RIGHT, RIGHT, RIGHT)
    assert res.next_obs.tolist() == [[0, 1, 2]]


def test_collisions_let_agents_share_the_target() -> None:
    env = two_agents(collisions=True)
    act(env, DOWN, DOWN)  # (1,0), (1,2)
    act(env, DOWN, DOWN)  # (2,0), (2,2)
    res = act(env, RIGHT, LEFT)  # both into the shared target (2,1): allowed
    assert res.next_obs.tolist() == [[7, 7]] and res.success.tolist() == [True]
    assert res.rewards.tolist() == [[100.0, 100.0]]


def test_collisions_do_not_save_agents_moving_into_the_same_obstacle() -> None:
    env = two_agents(collisions=True, phases=[{"episodes": 1, "obstacles": [[0, 1]]}])
    res = act(env, RIGHT, LEFT)  # both into the obstacle (0,1): a hit, not a collision
    assert res.rewards.tolist() == [[-100.0, -100.0]] and res.failure.tolist() == [True]


def test_stay_action_is_a_fifth_action_costing_a_step() -> None:
    env = one(scenario(options={"stay_action": True}))
    assert env.next_cell.shape == (9, 5)
    res = act(env, STAY)
    assert res.next_obs.tolist() == [[0]] and res.rewards.tolist() == [[-1.0]]


# ---- observations -------------------------------------------------------------------------------


def test_cell_plus_neighbours_codes() -> None:
    """Bits, in order: NW, N, NE, W, E, SW, S, SE; set when the cell is an obstacle or off-grid."""
    sc = scenario(
        phases=[{"episodes": 1, "obstacles": [[1, 1]]}, {"episodes": 1, "obstacles": []}],
        options={"observation": "cell+neighbors"},
    )
    assert sc.n_observations == 9 * 256
    env = one(sc)
    # at (0,0): NW, N, NE, W, SW off the grid (bits 0,1,2,3,5), SE (1,1) an obstacle (bit 7)
    assert env.observe().tolist() == [[0 * 256 + 1 + 2 + 4 + 8 + 32 + 128]]
    res = act(env, RIGHT)  # at (0,1): the top row off the grid, S (1,1) an obstacle (bit 6)
    assert res.next_obs.tolist() == [[1 * 256 + 1 + 2 + 4 + 64]]
    env.reset_worlds(np.ones(1, dtype=bool))  # phase 2: no obstacle, only the edges
    assert env.observe().tolist() == [[1 + 2 + 4 + 8 + 32]]
    env.pos[:] = 4  # the centre sees nothing
    assert env.observe().tolist() == [[4 * 256]]


# ---- property tests: a reference model from the SPEC --------------------------------------------


@dataclass
class RefWorld:
    """One world stepped agent by agent with plain Python, straight from SPEC section 1."""

    sc: Scenario
    episode: int = 0
    pos: list[int] = field(default_factory=list)
    at_target: list[bool] = field(default_factory=list)
    t: int = 0

    def __post_init__(self) -> None:
        self.reset(0)

    def reset(self, episode: int) -> None:
        self.episode = episode
        self.pos = [self.sc.index(a.start) for a in self.sc.agents]
        self.at_target = [False] * self.sc.n_agents
        self.t = 0

    @property
    def phase(self) -> int:
        ends = np.cumsum([p.episodes for p in self.sc.phases])
        return min(int(np.sum(ends <= self.episode)), len(self.sc.phases) - 1)

    def obstacles(self) -> set[int]:
        return {int(i) for i in np.flatnonzero(self.sc.obstacle_masks[self.phase])}

    def blocked(self, r: int, c: int, obstacles: set[int]) -> bool:
        inside = 0 <= r < self.sc.height and 0 <= c < self.sc.width
        return not inside or r * self.sc.width + c in obstacles

    def observe(self) -> list[int]:
        if self.sc.options.observation == "cell":
            return list(self.pos)
        out, obstacles = [], self.obstacles()
        for p in self.pos:
            r, c = divmod(p, self.sc.width)
            near = [(dr, dc) for dr in (-1, 0, 1) for dc in (-1, 0, 1) if (dr, dc) != (0, 0)]
            code = sum(
                1 << b for b, (dr, dc) in enumerate(near) if self.blocked(r + dr, c + dc, obstacles)
            )
            out.append(p * 256 + code)
        return out

    def step(self, actions: list[int]) -> dict[str, Any]:
        sc, n, w = self.sc, self.sc.n_agents, self.sc.width
        targets = [sc.index(a.target) for a in sc.agents]
        obstacles = self.obstacles()
        acting = [not x for x in self.at_target]
        proposed = list(self.pos)
        for i in range(n):
            if acting[i]:
                r, c = divmod(self.pos[i], w)
                dr, dc = MOVES[actions[i]]
                if 0 <= r + dr < sc.height and 0 <= c + dc < w:
                    proposed[i] = (r + dr) * w + c + dc
        hit = [acting[i] and proposed[i] in obstacles for i in range(n)]
        if sc.options.collisions:  # undo moves into a cell another agent will hold (not a target)
            while True:
                undo = [
                    i
                    for i in range(n)
                    if acting[i]
                    and not hit[i]
                    and proposed[i] != self.pos[i]
                    and proposed[i] != targets[i]
                    and any(proposed[j] == proposed[i] for j in range(n) if j != i)
                ]
                if not undo:
                    break
                for i in undo:
                    proposed[i] = self.pos[i]
        arrived = [acting[i] and not hit[i] and proposed[i] == targets[i] for i in range(n)]
        rw = sc.rewards
        rewards = [
            0.0
            if not acting[i]
            else rw.obstacle
            if hit[i]
            else rw.target
            if arrived[i]
            else rw.step
            for i in range(n)
        ]
        self.pos = proposed
        self.at_target = [a or b for a, b in zip(self.at_target, arrived, strict=True)]
        self.t += 1
        failure = any(hit)
        success = all(self.at_target) and not failure
        truncated = self.t >= sc.max_steps and not success and not failure
        absorbing = [acting[i] and (arrived[i] or hit[i] or failure or success) for i in range(n)]
        return {
            "next_obs": self.observe(),
            "rewards": rewards,
            "acting": acting,
            "absorbing": absorbing,
            "hit": hit,
            "success": success,
            "failure": failure,
            "truncated": truncated,
        }


@st.composite
def scenarios(draw: st.DrawFn) -> Scenario:
    """Random valid scenarios on small grids; invalid draws (unreachable targets) are rejected."""
    h, w = draw(st.integers(2, 5)), draw(st.integers(2, 5))
    cells = [[r, c] for r in range(h) for c in range(w)]
    n = draw(st.integers(1, 3))
    agents = [
        {"start": draw(st.sampled_from(cells)), "target": draw(st.sampled_from(cells))}
        for _ in range(n)
    ]
    assume(all(a["start"] != a["target"] for a in agents))
    keep = [a["start"] for a in agents] + [a["target"] for a in agents]
    free = [c for c in cells if c not in keep]
    phases = [
        {
            "episodes": draw(st.integers(1, 3)),
            "obstacles": draw(st.lists(st.sampled_from(free), max_size=3, unique_by=tuple))
            if free
            else [],
        }
        for _ in range(draw(st.integers(1, 3)))
    ]
    data = {
        "width": w,
        "height": h,
        "max_steps": draw(st.integers(h + w, 20)),
        "agents": agents,
        "phases": phases,
        "options": {
            "collisions": draw(st.booleans()),
            "stay_action": draw(st.booleans()),
            "observation": draw(st.sampled_from(["cell", "cell+neighbors"])),
        },
    }
    try:
        return parse_scenario(data)
    except ScenarioError:
        assume(False)
        raise  # unreachable: assume(False) raises


PROPS = settings(
    max_examples=40, deadline=None, suppress_health_check=[HealthCheck.filter_too_much]
)


def as_lists(res: StepResult, b: int) -> dict[str, Any]:
    return {
        "next_obs": res.next_obs[b].tolist(),
        "rewards": res.rewards[b].tolist(),
        "acting": res.acting[b].tolist(),
        "absorbing": res.absorbing[b].tolist(),
        "hit": res.hit[b].tolist(),
        "success": bool(res.success[b]),
        "failure": bool(res.failure[b]),
        "truncated": bool(res.truncated[b]),
    }


@PROPS
@given(sc=scenarios(), seed=st.integers(0, 2**32 - 1))
def test_core_matches_the_reference_and_its_invariants(sc: Scenario, seed: int) -> None:
    """On the grid, rewards in {-100, -1, +100} (0 when not acting), every episode over within
    max_steps, phases switching at the configured episodes, and every step as the reference's."""
    rng = np.random.default_rng(seed)
    env, ref = GridWorlds(sc, 1), RefWorld(sc)
    obs = env.reset()
    n_episodes = sc.total_episodes + 1  # one past the schedule: the last phase stays
    expected_phase = [p for p, ph in enumerate(sc.phases) for _ in range(ph.episodes)]
    for episode in range(n_episodes):
        assert int(env.phase[0]) == (expected_phase + [len(sc.phases) - 1])[episode]
        assert int(env.phase[0]) == ref.phase
        assert obs[0].tolist() == ref.observe()
        t = 0
        while t < sc.max_steps:
            t += 1
            actions = rng.integers(sc.n_actions, size=sc.n_agents)
            res = env.step(actions[None, :])
            got = as_lists(res, 0)
            assert got == ref.step(actions.tolist())
            assert ((env.pos >= 0) & (env.pos < sc.n_cells)).all()
            acting = res.acting[0]
            assert set(res.rewards[0][acting].tolist()) <= {-100.0, -1.0, 100.0}
            assert (res.rewards[0][~acting] == 0).all()
            assert res.success[0] + res.failure[0] + res.truncated[0] <= 1
            if res.ended[0]:
                break
        assert res.ended[0] and t <= sc.max_steps
        assert res.truncated[0] == (t == sc.max_steps and not res.success[0] | res.failure[0])
        obs = env.reset_worlds(np.ones(1, dtype=bool))
        ref.reset(episode + 1)


@PROPS
@given(sc=scenarios(), seed=st.integers(0, 2**32 - 1))
def test_b_worlds_stepped_together_equal_each_stepped_alone(sc: Scenario, seed: int) -> None:
    b, n_steps = 3, 3 * sc.max_steps
    seeds = np.random.SeedSequence(seed).spawn(b)
    actions = [
        np.random.default_rng(s).integers(sc.n_actions, size=(n_steps, sc.n_agents)) for s in seeds
    ]
    together = GridWorlds(sc, b)
    together.reset()
    alone = [GridWorlds(sc, 1) for _ in range(b)]
    for e in alone:
        e.reset()
    for k in range(n_steps):
        res = together.step(np.stack([a[k] for a in actions]))
        for w, e in enumerate(alone):
            single = e.step(actions[w][k][None, :])
            assert as_lists(res, w) == as_lists(single, 0), (w, k)
            if single.ended[0]:
                e.reset_worlds(np.ones(1, dtype=bool))
        together.reset_worlds(res.ended)
        assert together.episode.tolist() == [int(e.episode[0]) for e in alone]
        assert together.pos.tolist() == [e.pos[0].tolist() for e in alone]


def test_a_copied_grid_steps_its_own_state() -> None:
    """The per-world views are remade by a copy or a pickle: a copy moves its own agents and
    counts its own episodes, and the original's stay."""
    import copy
    import pickle

    env = GridWorlds(scenario(), 2)
    env.reset()
    for twin in (copy.deepcopy(env), pickle.loads(pickle.dumps(env))):
        res = twin.step(np.array([[RIGHT], [DOWN]]))
        assert res.next_obs.tolist() == [[1], [3]] and twin.pos.tolist() == [[1], [3]]
        twin.reset_worlds(np.array([True, False]))
        assert twin.episode.tolist() == [1, 0]
        assert env.pos.tolist() == [[0], [0]] and env.episode.tolist() == [0, 0]
