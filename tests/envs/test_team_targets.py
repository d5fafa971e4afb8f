"""The "team" target rule (`dcbrl.envs.scenario` docstring), hand-worked on tiny grids, its
validation, and that the new options leave existing scenarios' serialization unchanged."""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import ScenarioError, load_scenario, parse_scenario

UP, DOWN, LEFT, RIGHT = 0, 1, 2, 3


def corridor(targets: str = "team", n: int = 2, **extra: Any) -> dict[str, Any]:
    """3 x 3 open grid; agent i starts at row i, column 0; targets (0, 2) and (2, 2)."""
    starts = [[0, 0], [2, 0], [1, 0]][:n]
    goals = [[0, 2], [2, 2], [0, 2]][:n]
    return {
        "width": 3, "height": 3, "max_steps": 20,
        "agents": [{"start": s, "target": t} for s, t in zip(starts, goals, strict=True)],
        "phases": [{"episodes": 5}],
        "options": {"targets": targets, **extra},
    }


def step(env: GridWorlds, *actions: int) -> Any:
    return env.step(np.array([list(actions)], dtype=np.int64))


def test_each_agent_claims_a_target_and_the_team_succeeds() -> None:
    env = GridWorlds(parse_scenario(corridor()), 1)
    env.reset()
    res = step(env, RIGHT, RIGHT)
    assert res.rewards.tolist() == [[-1, -1]] and not res.ended[0]
    res = step(env, RIGHT, RIGHT)
    assert res.rewards.tolist() == [[100, 100]]
    assert res.success[0] and res.absorbing.all()
    assert env.claimed.tolist() == [[True, True]]


def test_an_agent_may_claim_another_agents_listed_target() -> None:
    """Agent 1 goes to (0, 2), agent 0's listed target: it counts in "team", not in "own"."""
    moves = [(DOWN, UP), (RIGHT, UP), (RIGHT, RIGHT), (DOWN, RIGHT)]
    team = GridWorlds(parse_scenario(corridor("team")), 1)
    own = GridWorlds(parse_scenario(corridor("own")), 1)
    team.reset()
    own.reset()
    # agent 0 walks (0,0)->(1,0)->(1,1)->(1,2)->(2,2); agent 1 (2,0)->(1,0)->(0,0)->(0,1)->(0,2)
    rewards_team, rewards_own = [], []
    for a0, a1 in moves:
        rt, ro = step(team, a0, a1), step(own, a0, a1)
        rewards_team.append(rt.rewards[0].tolist())
        rewards_own.append(ro.rewards[0].tolist())
    assert rewards_team[-1] == [100, 100] and rt.success[0]
    assert 100 not in sum(rewards_own, []) and not ro.success[0]


def test_simultaneous_arrival_lowest_index_claims_the_other_moves_on() -> None:
    sc = parse_scenario(corridor(n=3))  # agent 2 starts at (1, 0), aims at (0, 2) too
    env = GridWorlds(sc, 1)
    env.reset()
    env.pos[0] = [sc.index((0, 1)), sc.index((2, 0)), sc.index((1, 2))]
    res = step(env, RIGHT, UP, UP)  # agents 0 and 2 both move onto (0, 2)
    assert res.rewards[0].tolist() == [100, -1, -1]
    assert env.at_target[0].tolist() == [True, False, False]
    assert res.acting[0].all() and not res.ended[0]
    # agent 2 now stands on the claimed cell: moving there again is an ordinary move
    res = step(env, UP, UP, RIGHT)
    assert res.rewards[0].tolist() == [0, -1, -1] and not env.at_target[0, 2]


def test_success_as_soon_as_every_target_is_claimed_even_with_agents_left() -> None:
    sc = parse_scenario(corridor(n=3))
    env = GridWorlds(sc, 1)
    env.reset()
    env.pos[0] = [sc.index((0, 1)), sc.index((2, 1)), sc.index((1, 0))]
    res = step(env, RIGHT, RIGHT, DOWN)
    assert res.success[0]
    assert res.rewards[0].tolist() == [100, 100, -1]
    assert res.absorbing[0].tolist() == [True, True, True]  # the third agent stops too


def test_a_hit_in_the_step_of_the_last_claim_is_a_failure() -> None:
    data = corridor(n=3)
    data["phases"] = [{"episodes": 5, "obstacles": [[1, 1]]}]
    sc = parse_scenario(data)
    env = GridWorlds(sc, 1)
    env.reset()
    env.pos[0] = [sc.index((0, 1)), sc.index((2, 1)), sc.index((1, 0))]
    res = step(env, RIGHT, RIGHT, RIGHT)  # agent 2 drives into the obstacle at (1, 1)
    assert res.failure[0] and not res.success[0]


def test_claims_are_per_world_and_reset_with_the_episode() -> None:
    env = GridWorlds(parse_scenario(corridor()), 2)
    env.reset()
    env.step(np.array([[RIGHT, RIGHT], [DOWN, DOWN]]))
    res = env.step(np.array([[RIGHT, UP], [DOWN, DOWN]]))
    assert env.claimed.tolist() == [[True, False], [False, False]]
    assert res.rewards.tolist() == [[100, -1], [-1, -1]]
    env.reset_worlds(np.array([True, False]))
    assert env.claimed.tolist() == [[False, False], [False, False]]


def test_collisions_on_let_agents_share_any_target_cell() -> None:
    sc = parse_scenario(corridor(n=3, collisions=True))
    env = GridWorlds(sc, 1)
    env.reset()
    env.pos[0] = [sc.index((0, 1)), sc.index((2, 0)), sc.index((1, 2))]
    res = step(env, DOWN, UP, UP)  # agent 2 claims (0, 2)
    assert res.rewards[0].tolist() == [-1, -1, 100]
    # agent 0 at (1, 1) moves up-right onto the claimed target cell: shared, an ordinary move
    step(env, UP, RIGHT, 0)
    res = step(env, RIGHT, RIGHT, 0)
    assert env.pos[0, 0] == env.pos[0, 2] == sc.index((0, 2)) and res.rewards[0, 0] == -1
    # a contested free cell stays exclusive: both moves into (1, 1) are undone
    env.pos[0, :2] = [sc.index((1, 0)), sc.index((1, 2))]
    step(env, RIGHT, LEFT, 0)
    assert env.pos[0, :2].tolist() == [sc.index((1, 0)), sc.index((1, 2))]


def test_validation_refuses_a_start_on_a_target_cell() -> None:
    data = corridor()
    data["agents"][1]["start"] = [0, 2]
    data["agents"][1]["target"] = [2, 2]
    with pytest.raises(ScenarioError, match=r"agents.1..start \[0, 2\] is a target cell"):
        parse_scenario(data)


def test_validation_refuses_a_target_no_agent_reaches() -> None:
    data = corridor()
    data["phases"] = [{"episodes": 1}, {"episodes": 1, "obstacles": [[1, 2], [2, 1]]}]
    with pytest.raises(ScenarioError, match=r"target cell \[2, 2\] is reachable by no agent.*"
                       r"phases\[1\]"):
        parse_scenario(data)


def test_validation_needs_distinct_agents_for_all_targets() -> None:
    """Both targets are reachable, but only by agent 0: no matching, refused (BFS alone would
    accept it). Agent 1 is walled into the bottom-left corner."""
    data = {
        "width": 4, "height": 3, "max_steps": 20,
        "agents": [{"start": [0, 0], "target": [0, 3]}, {"start": [2, 0], "target": [1, 3]}],
        "phases": [{"episodes": 1, "obstacles": [[1, 0], [2, 1]]}],
        "options": {"targets": "team"},
    }
    with pytest.raises(ScenarioError, match="cannot all be claimed"):
        parse_scenario(data)
    data["phases"] = [{"episodes": 1, "obstacles": [[1, 0]]}]
    sc = parse_scenario(data)
    assert sc.target_cells == [(0, 3), (1, 3)]
    assert sc.shortest_paths() == [[3, 4]]  # each agent to its nearest target cell


def test_new_options_are_left_out_of_the_serialized_model_at_their_defaults() -> None:
    """Existing scenarios hash as before the options existed (stores made then still resume)."""
    paper = load_scenario("paper").model_dump(mode="json")
    assert "channel" not in paper
    assert paper["options"] == {"stay_action": False, "collisions": False, "observation": "cell"}
    team = parse_scenario(corridor("team")).model_dump(mode="json")
    assert team["options"]["targets"] == "team"
    again = parse_scenario(team)
    assert again.team_targets and again == parse_scenario(corridor("team"))
