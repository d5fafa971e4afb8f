"""The presets beyond the paper: lander-32 (the team-size study's map with 8 agents, 2 per
target) and ridge-8 (the faults study's map where sharing pays)."""

from __future__ import annotations

from collections import Counter

from dcbrl.envs.generate import lander_cells
from dcbrl.envs.scenario import load_scenario, preset_names


def test_lander_32_is_listed_and_valid() -> None:
    assert "lander-32" in preset_names()
    sc = load_scenario("lander-32")
    assert (sc.height, sc.width, sc.n_agents, len(sc.phases)) == (32, 32, 8, 1)
    assert sc.phases[0].episodes == 2000


def test_lander_32_agents_at_the_lander_two_per_target() -> None:
    sc = load_scenario("lander-32")
    starts = [tuple(a.start) for a in sc.agents]
    assert starts == lander_cells(32, 32, (16, 16), 8)
    targets = Counter(tuple(a.target) for a in sc.agents)
    assert sorted(targets) == [(8, 16), (16, 8), (16, 24), (24, 16)]
    assert set(targets.values()) == {2}
    # every shortest path exists (BFS) and is at least the Manhattan distance
    for agent, length in zip(sc.agents, sc.shortest_paths()[0], strict=True):
        manhattan = abs(agent.start[0] - agent.target[0]) + abs(agent.start[1] - agent.target[1])
        assert length >= manhattan


def test_ridge_8_is_a_ridge_with_one_pass_and_one_target() -> None:
    """8 agents down the west edge, one target east, a ridge down column 8 but for rows 14-15:
    the BFS paths go through the pass, so the agents above it walk down to it first."""
    assert "ridge-8" in preset_names()
    sc = load_scenario("ridge-8")
    assert (sc.height, sc.width, sc.n_agents, len(sc.phases)) == (16, 16, 8, 1)
    assert sc.phases[0].episodes == 1000
    assert {tuple(a.target) for a in sc.agents} == {(8, 15)}
    assert sorted(tuple(o) for o in sc.phases[0].obstacles) == [(r, 8) for r in range(14)]
    for agent, length in zip(sc.agents, sc.shortest_paths()[0], strict=True):
        row = agent.start[0]
        assert length == (14 - row) + 15 + 6 if row < 14 else abs(row - 8) + 15
