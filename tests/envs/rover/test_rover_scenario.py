"""Rover scenarios: the preset loads, and each invalid input fails with a message naming it."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from dcbrl.envs.rover.scenario import (
    MAX_ROVERS,
    RoverScenarioError,
    bfs_grid,
    load_rover_scenario,
    parse_rover_scenario,
    rover_preset_names,
)
from dcbrl.envs.scenario import ScenarioError

BASE: dict[str, Any] = {
    "width": 10.0,
    "height": 10.0,
    "max_steps": 50,
    "rovers": [{"start": [1.0, 5.0], "target": 0}],
    "targets": [{"centre": [9.0, 5.0], "radius": 1.0}],
    "craters": [{"centre": [5.0, 5.0], "radius": 1.0}],
    "phases": [{"episodes": 3}],
}


def make(**changes: Any) -> dict[str, Any]:
    data = copy.deepcopy(BASE)
    data.update(changes)
    return data


def fails(data: dict[str, Any], *fragments: str) -> None:
    with pytest.raises(RoverScenarioError) as err:
        parse_rover_scenario(data)
    for fragment in fragments:
        assert fragment in str(err.value), str(err.value)


def test_preset_loads_and_is_listed() -> None:
    assert "rover-crater" in rover_preset_names()
    sc = load_rover_scenario("rover-crater")
    assert sc.n_agents == 8 and len(sc.targets) == 4 and len(sc.phases) == 4
    paths = sc.reachability()
    assert paths.shape == (4, 8) and (paths > 0).all()
    assert (paths <= sc.max_steps * sc.dynamics.stride).all()
    # the storm matters: some rover's shortest path changes between phases
    assert not np.allclose(paths, paths[0])


def test_base_is_valid_and_defaults() -> None:
    sc = parse_rover_scenario(make())
    assert sc.clearance == sc.dynamics.stride == 1.0 and sc.resolution == 0.25
    assert sc.n_actions == 8 and sc.phase_starts == [0]


def test_errors_are_rover_scenario_errors_and_scenario_errors() -> None:
    assert issubclass(RoverScenarioError, ScenarioError)  # the CLI's handler catches both


@pytest.mark.parametrize(
    ("changes", "fragments"),
    [
        ({"width": float("inf")}, ["width", "finite"]),
        ({"width": "10"}, ["width"]),
        ({"max_steps": 10.5}, ["max_steps"]),
        ({"max_steps": 0}, ["max_steps"]),
        ({"craters": [{"centre": [5.0, 5.0], "radius": 0.0}]}, ["craters.0.radius"]),
        ({"targets": [{"centre": [9.0, 5.0], "radius": -1.0}]}, ["targets.0.radius"]),
        ({"rovers": [{"start": [1.0, 5.0], "target": 1}]}, ["rovers[0].target 1"]),
        ({"rovers": [{"start": [1.0, float("nan")], "target": 0}]}, ["rovers.0.start"]),
        ({"rovers": [{"start": [1.0, 5.0], "target": 0}] * (MAX_ROVERS + 1)}, ["rovers"]),
        ({"rovers": []}, ["rovers"]),
        ({"rovers": [{"start": [11.0, 5.0], "target": 0}]}, ["rovers[0].start", "off the plane"]),
        ({"rovers": [{"start": [5.0, 5.5], "target": 0}]}, ["rovers[0].start", "inside craters"]),
        ({"rovers": [{"start": [3.5, 5.0], "target": 0}]}, ["rovers[0].start", "craters[0]"]),
        ({"targets": [{"centre": [5.0, 6.2], "radius": 1.0}]}, ["targets[0].centre", "craters[0]"]),
        ({"rovers": [{"start": [8.5, 5.0], "target": 0}]}, ["inside its target"]),
        ({"phases": []}, ["phases"]),
        ({"phases": [{"episodes": 0}]}, ["phases.0.episodes"]),
        ({"colour": "red"}, ["colour", "unknown key"]),
        ({"dynamics": {"stride": 20.0}}, ["dynamics.stride"]),
        ({"dynamics": {"resolution": 0.001}}, ["dynamics.resolution"]),
        ({"storm": {"width": 1.0, "gaps": [[3.0, 2.0]]}}, ["gaps[0]"]),
        ({"max_steps": 3}, ["max_steps 3", "rovers[0]"]),
    ],
)
def test_invalid_inputs_name_the_field(changes: dict[str, Any], fragments: list[str]) -> None:
    fails(make(**changes), *fragments)


def test_a_wall_of_craters_makes_the_target_unreachable() -> None:
    wall = [{"centre": [5.0, y], "radius": 1.0} for y in (0.5, 2.0, 3.5, 5.0, 6.5, 8.0, 9.5)]
    fails(make(craters=wall), "targets[0] is unreachable from rovers[0].start", "phases[0]")


def test_storm_band_blocks_without_a_gap_and_gaps_open_it() -> None:
    storm_phases = [{"episodes": 1}, {"episodes": 1, "storm_x": 4.5}]
    fails(make(craters=[], phases=storm_phases), "unreachable", "phases[1]")
    sc = parse_rover_scenario(
        make(craters=[], phases=storm_phases, storm={"width": 1.0, "gaps": [[6.0, 9.0]]})
    )
    rects, count = sc.storm_rects
    assert count.tolist() == [0, 2]
    assert rects[1, :2].tolist() == [[4.5, 0.0, 5.5, 6.0], [4.5, 9.0, 5.5, 10.0]]
    paths = sc.reachability()
    assert paths[1, 0] > paths[0, 0]  # the detour through the gap is longer


def test_clearance_narrows_the_free_space() -> None:
    gap = [{"centre": [5.0, 0.0], "radius": 4.4}, {"centre": [5.0, 10.0], "radius": 4.4}]
    parse_rover_scenario(make(craters=gap, dynamics={"clearance": 0.3}))  # 1.2 gap, 0.6 needed
    fails(make(craters=gap, dynamics={"clearance": 0.7}), "unreachable")  # 1.4 needed


def test_bfs_grid_by_hand() -> None:
    free = np.array([[1, 1, 1], [0, 0, 1], [1, 1, 1]], dtype=bool)
    goal = np.zeros_like(free)
    goal[0, 0] = True
    assert bfs_grid(free, goal).tolist() == [[0, 1, 2], [-1, -1, 3], [6, 5, 4]]


def test_files_errors(tmp_path: Path) -> None:
    with pytest.raises(RoverScenarioError, match="no such rover scenario"):
        load_rover_scenario(tmp_path / "missing.toml")
    bad = tmp_path / "bad.toml"
    bad.write_text("width = [", encoding="utf-8")
    with pytest.raises(RoverScenarioError, match="not valid TOML"):
        load_rover_scenario(bad)
    good = tmp_path / "good.toml"
    good.write_text(
        'width = 10.0\nheight = 10.0\n[[rovers]]\nstart = [1.0, 5.0]\ntarget = 0\n'
        '[[targets]]\ncentre = [9.0, 5.0]\n[[phases]]\nepisodes = 2\n', encoding="utf-8"
    )
    assert load_rover_scenario(good).targets[0].radius == 1.0
