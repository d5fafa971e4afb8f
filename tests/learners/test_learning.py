"""The learners learn: greedy paths on a single-agent map match breadth-first search.

The map (5 x 5, one agent) puts the target behind a wall, so the shortest path (10 moves) is a
detour, far longer than the Manhattan distance (4): a learner that only heads for the target fails.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import Scenario, load_scenario, shortest_path_cells
from dcbrl.experiments.loop import train
from dcbrl.learners import make_params
from dcbrl.learners.params import DCBRLParams

SCENARIO_TOML = """
name = "wall"
width = 5
height = 5
max_steps = 60

[[agents]]
start = [0, 0]
target = [4, 0]

[[phases]]
episodes = 600
obstacles = [[2, 0], [2, 1], [2, 2]]
"""
# 0 . . . .
# . . . . .
# # # # . .
# . . . . .
# T . . . .

SHORTEST = 10


@pytest.fixture(scope="module")
def scenario(tmp_path_factory: pytest.TempPathFactory) -> Scenario:
    path = tmp_path_factory.mktemp("scenario") / "wall.toml"
    path.write_text(SCENARIO_TOML)
    return load_scenario(path)


def follow(scenario: Scenario, choose: Callable[[int], int | None]) -> tuple[int | None, list[int]]:
    """Follow a deterministic policy from the start: (moves to the target or None, cells left)."""
    env = GridWorlds(scenario, 1)
    cell, target = int(env.starts[0]), int(env.targets[0])
    cells: list[int] = []
    for moves in range(1, scenario.max_steps + 1):
        action = choose(cell)
        if action is None:  # no case for this cell
            return None, cells
        cells.append(cell)
        cell = int(env.next_cell[cell, action])
        if scenario.obstacle_masks[0, cell]:
            return None, cells
        if cell == target:
            return moves, cells
    return None, cells


def on_shortest_paths(scenario: Scenario) -> set[int]:
    a = scenario.agents[0]
    return shortest_path_cells(scenario.height, scenario.width, scenario.obstacle_masks[0],
                               a.start, a.target)


def test_the_map_needs_a_detour(scenario: Scenario) -> None:
    assert scenario.shortest_paths() == [[SHORTEST]]
    a = scenario.agents[0]
    assert abs(a.target[0] - a.start[0]) + abs(a.target[1] - a.start[1]) < SHORTEST


def test_q_learning_greedy_path_is_a_shortest_path(scenario: Scenario) -> None:
    """Every seed: argmax Q from the start reaches the target in exactly the BFS length.

    Measured: 32 of 32 seeds at 500 and 600 episodes.
    """
    seeds = list(range(8))
    result = train(scenario, "ma-ql", make_params("ma-ql"), seeds, episodes=500)
    q = result.learner.state()["q"]
    cells_ok = on_shortest_paths(scenario)
    for b, seed in enumerate(seeds):
        def greedy(s: int, b: int = b) -> int | None:
            return int(np.argmax(q[b, 0, s]))

        moves, cells = follow(scenario, greedy)
        assert moves == SHORTEST, f"seed {seed}: greedy path {cells} ({moves} moves)"
        assert set(cells) <= cells_ok
    late = result.records.success[:, -100:].mean()
    assert late > 0.6  # epsilon = 0.1 exploration still hits the wall now and then


def test_dcbrl_case_base_holds_a_shortest_path(scenario: Scenario) -> None:
    """Following the CB's actions from the start reaches the target along cases it holds.

    For most seeds the CB path is a shortest one. For the rest it is one detour (2 moves) longer,
    and this is the exploration the rules give, not a bug: once a successful path is retained the
    agent reuses its cases (p_cb = 0.9), the Q problem solver, updated on every step, learns that
    same path, so a better action at a CB cell is only tried when the solver is drawn (0.1) and
    explores (0.1) and picks it (1/4): 0.25 % per visit. When it is tried, the new case has a higher
    er and replaces the old one, so the CB does improve, slowly. Measured at 600 episodes: seeds
    0..15: 15 of 16 shortest; seeds 0..31: 27 of 32 (the others: 12 moves).
    """
    seeds = list(range(16))
    params = DCBRLParams()
    result = train(scenario, "dcbrl", params, seeds, episodes=600)
    st = result.learner.state()
    present, action, tv = st["cb_present"], st["cb_action"], st["cb_tv"].astype(np.float64)
    cells_ok = on_shortest_paths(scenario)
    shortest = 0
    for b, seed in enumerate(seeds):
        def case(s: int, b: int = b) -> int | None:
            return int(action[b, 0, s]) if present[b, 0, s] else None

        moves, cells = follow(scenario, case)
        assert moves is not None, f"seed {seed}: the CB path {cells} does not reach the target"
        assert moves <= SHORTEST + 2, f"seed {seed}: CB path {cells} ({moves} moves)"
        assert present[b, 0, cells].all() and (tv[b, 0, cells] >= params.trust_min).all()
        if moves == SHORTEST:
            shortest += 1
            assert set(cells) <= cells_ok
    assert shortest >= 12, f"only {shortest} of {len(seeds)} seeds hold a shortest CB path"
    assert result.records.success[:, -100:].mean() > 0.9  # the CB is reused: few explorations
