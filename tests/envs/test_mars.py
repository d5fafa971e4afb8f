"""The mars-crater preset: its layout, solvability of every phase (our own BFS), the moving dust
storm, its channel default and how experiments inherit it; the large-scenario helpers."""

from __future__ import annotations

import tomllib
from collections import deque

import numpy as np
import pytest
from numpy.typing import NDArray

from dcbrl.comms.config import ChannelConfig
from dcbrl.envs.generate import lander_cells, scenario_toml, with_team_size
from dcbrl.envs.scenario import Scenario, load_scenario, parse_scenario
from dcbrl.experiments.config import ExperimentConfig, plan

LANDER = (16, 3)


@pytest.fixture(scope="module")
def mars() -> Scenario:
    return load_scenario("mars-crater")


def bfs(sc: Scenario, mask: NDArray[np.bool_], start: tuple[int, int]) -> dict[int, int]:
    """Distances from start to every reachable cell index (independent of the package's BFS)."""
    w, h = sc.width, sc.height
    s0 = start[0] * w + start[1]
    dist = {s0: 0}
    queue = deque([s0])
    while queue:
        s = queue.popleft()
        r, c = divmod(s, w)
        for nr, nc in ((r - 1, c), (r + 1, c), (r, c - 1), (r, c + 1)):
            n = nr * w + nc
            if 0 <= nr < h and 0 <= nc < w and n not in dist and not mask[n]:
                dist[n] = dist[s] + 1
                queue.append(n)
    return dist


def test_layout_8_rovers_4_targets_32_by_32(mars: Scenario) -> None:
    assert (mars.width, mars.height, mars.n_agents, len(mars.phases)) == (32, 32, 8, 4)
    assert mars.max_steps == 200 and not mars.team_targets and not mars.options.collisions
    targets = [a.target for a in mars.agents]
    assert len(set(targets)) == 4
    assert all(targets.count(t) == 2 for t in targets)  # two rovers per science target
    starts = [a.start for a in mars.agents]
    assert len(set(starts)) == 8
    assert all(abs(r - LANDER[0]) + abs(c - LANDER[1]) <= 2 for r, c in starts)


def test_every_phase_solvable_for_every_rover(mars: Scenario) -> None:
    for p, mask in enumerate(mars.obstacle_masks):
        for i, a in enumerate(mars.agents):
            d = bfs(mars, mask, a.start).get(mars.index(a.target))
            assert d is not None, f"rover {i} cannot reach its target in phase {p}"
            assert d <= mars.max_steps
            assert d == mars.shortest_paths()[p][i]


def storm_columns(mars: Scenario, p: int) -> set[int]:
    """Columns blocked in every storm row (rows with row % 8 >= 2) away from starts/targets."""
    grid = mars.obstacle_masks[p].reshape(mars.height, mars.width)
    keep_rows = {a.start[0] for a in mars.agents} | {a.target[0] for a in mars.agents}
    rows = [r for r in range(mars.height) if r % 8 >= 2 and all(abs(r - k) > 1 for k in keep_rows)]
    return {c for c in range(mars.width) if grid[rows, c].all()}


def test_the_storm_sweeps_east_with_gaps(mars: Scenario) -> None:
    bands = [storm_columns(mars, p) for p in range(4)]
    assert [sorted(b) for b in bands] == [[6, 7], [12, 13], [18, 19], [24, 25]]
    for p in range(4):
        grid = mars.obstacle_masks[p].reshape(32, 32)
        lo = min(bands[p])
        # the gap rows let the band be crossed: some gap row is free across the whole band
        assert any(not grid[r, lo : lo + 2].any() for r in (0, 1, 8, 9, 16, 17, 24, 25))
    for p in range(3):  # the storm moves: each phase's band differs, so some path changes
        assert not np.array_equal(mars.obstacle_masks[p], mars.obstacle_masks[p + 1])
    lengths = mars.shortest_paths()
    assert any(lengths[p] != lengths[p + 1] for p in range(3))


def test_channel_default_range_8_delay_2_and_experiment_override(mars: Scenario) -> None:
    assert mars.channel == ChannelConfig(range=8, delay=2)
    assert load_scenario("paper").channel is None
    inherited = plan(ExperimentConfig(scenario="mars-crater", seeds=1, episodes=5,
                                      algorithms={"ma-ql": {}}))
    assert [v.channel for v in inherited.variants] == [ChannelConfig(range=8, delay=2)]
    override = plan(ExperimentConfig(scenario="mars-crater", seeds=1, episodes=5,
                                     algorithms={"ma-ql": {}}, channel={"delay": [0, 5]}))
    assert [v.channel for v in override.variants] == [
        ChannelConfig(range=8, delay=0), ChannelConfig(range=8, delay=5)]
    assert [v.values for v in override.variants] == [{"channel.delay": 0}, {"channel.delay": 5}]
    paper = plan(ExperimentConfig(scenario="paper", seeds=1, episodes=5, algorithms={"ma-ql": {}}))
    assert paper.variants[0].channel == ChannelConfig()


def test_a_scenario_channel_is_validated() -> None:
    data = tomllib.loads(scenario_toml(load_scenario("paper").model_dump(mode="json")))
    data["channel"] = {"delay": -1}
    with pytest.raises(ValueError, match="channel.delay"):
        parse_scenario(data)
    data["channel"] = {"latency": 1}
    with pytest.raises(ValueError, match="channel.latency: unknown key"):
        parse_scenario(data)


@pytest.mark.parametrize("name", ["paper", "mars-crater"])
def test_scenario_toml_round_trips(name: str) -> None:
    sc = load_scenario(name)
    assert parse_scenario(tomllib.loads(scenario_toml(sc.model_dump(mode="json")))) == sc


def test_lander_cells_cluster_and_team_sizes_up_to_64(mars: Scenario) -> None:
    cells = lander_cells(32, 32, LANDER, 64)
    assert cells[0] == LANDER and len(set(cells)) == 64
    dists = [abs(r - LANDER[0]) + abs(c - LANDER[1]) for r, c in cells]
    assert dists == sorted(dists)
    big = parse_scenario(with_team_size(mars.model_dump(mode="json"), 64, LANDER))
    assert big.n_agents == 64
    assert [a.target for a in big.agents[:8]] == [a.target for a in mars.agents]
    with pytest.raises(ValueError, match="do not fit"):
        lander_cells(2, 2, (0, 0), 5)
