"""One entry point for scenarios of either world: a grid `Scenario` or a `RoverScenario`.

A name is looked up among the grid presets (``dcbrl/envs/presets``) and the rover presets
(``dcbrl/envs/rover/presets``); a path is read as TOML and is a rover scenario when it has a
``rovers`` table array, else a grid scenario (whose ``agents`` the grid's validation asks for).
Every problem is a `ScenarioError` (the rover's `RoverScenarioError` is one) naming it.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from dcbrl.envs.rover.scenario import (
    RoverScenario,
    parse_rover_scenario,
    rover_preset_names,
)
from dcbrl.envs.scenario import (
    Scenario,
    ScenarioError,
    parse_scenario,
    preset_names,
    read_scenario_toml,
)

AnyScenario = Scenario | RoverScenario


def is_rover_data(data: dict[str, Any]) -> bool:
    """Whether a scenario mapping (as read from TOML) describes the rover world."""
    return "rovers" in data


def parse_any_scenario(data: dict[str, Any], source: str = "scenario") -> AnyScenario:
    """Validate a mapping into a rover scenario (it has ``rovers``) or a grid scenario."""
    if not isinstance(data, dict):
        raise ScenarioError(f"{source}: a scenario must be a table, got {type(data).__name__}")
    if is_rover_data(data):
        if "agents" in data:
            raise ScenarioError(f"{source}: both `agents` (a grid scenario) and `rovers` (a rover "
                                "scenario) are given; keep one")
        return parse_rover_scenario(data, source)
    return parse_scenario(data, source)


def load_any_scenario(name_or_path: str | Path) -> AnyScenario:
    """A preset of either world by name (``"paper"``, ``"rover-crater"``) or a scenario TOML
    file of either world by path."""
    rover_presets = rover_preset_names()
    if isinstance(name_or_path, str) and name_or_path in rover_presets:
        data = read_scenario_toml(name_or_path, "dcbrl.envs.rover")
    else:
        data = read_scenario_toml(name_or_path, also=rover_presets)
    return parse_any_scenario(data, str(name_or_path))


def scenario_names() -> list[str]:
    """Every preset name, grid then rover."""
    return preset_names() + rover_preset_names()
