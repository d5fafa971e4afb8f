"""Experiments on the rover world: config resolution, clear errors, the runner and its store."""

from __future__ import annotations

import json
import sqlite3
from pathlib import Path

import pytest
from store_queries import episodes_table

from dcbrl.envs.rover.scenario import RoverScenario
from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.config import ConfigError, ExperimentConfig, plan
from dcbrl.experiments.runner import run_plan

ROVER = {"scenario": "rover-crater", "seeds": 2, "episodes": 4,
         "eval_every": 2, "eval_episodes": 1, "algorithms": {"ma-ql": {}, "dcbrl": {}}}


def preset_text() -> str:
    from importlib import resources

    return (resources.files("dcbrl.envs.rover") / "presets" / "rover-crater.toml").read_text()


def test_a_rover_preset_and_a_grid_preset_resolve() -> None:
    assert isinstance(plan(ExperimentConfig.model_validate(ROVER)).scenario, RoverScenario)
    grid = plan(ExperimentConfig.model_validate(ROVER | {"scenario": "paper"}))
    assert isinstance(grid.scenario, Scenario) and grid.config.save_teams == 1


def test_a_rover_scenario_file_resolves_and_bad_ones_are_named(tmp_path: Path) -> None:
    text = preset_text()
    good = tmp_path / "good.toml"
    good.write_text(text)
    p = plan(ExperimentConfig.model_validate(ROVER | {"scenario": str(good)}))
    assert isinstance(p.scenario, RoverScenario) and p.scenario.n_agents == 8
    bad = tmp_path / "bad.toml"
    bad.write_text(text.replace("target = 0", "target = 9", 1))
    with pytest.raises(ConfigError, match=r"rovers\[0\]\.target 9 is not an index"):
        plan(ExperimentConfig.model_validate(ROVER | {"scenario": str(bad)}))
    both = tmp_path / "both.toml"
    both.write_text(text + "\n[[agents]]\nstart = [0, 0]\ntarget = [1, 1]\n")
    with pytest.raises(ConfigError, match="both `agents`"):
        plan(ExperimentConfig.model_validate(ROVER | {"scenario": str(both)}))
    with pytest.raises(ConfigError, match="rover-crater"):  # the hint lists the rover presets
        plan(ExperimentConfig.model_validate(ROVER | {"scenario": "rover-creator"}))


def test_saving_rover_teams_is_refused_clearly() -> None:
    """save_teams defaults to 0 on rover scenarios; asking for team files is a clear error."""
    assert plan(ExperimentConfig.model_validate(ROVER)).config.save_teams == 0
    assert plan(ExperimentConfig.model_validate(ROVER | {"save_teams": 0})).config.save_teams == 0
    with pytest.raises(ConfigError, match="save_teams = 1: team files of rover scenarios"):
        plan(ExperimentConfig.model_validate(ROVER | {"save_teams": 1}))


def test_runner_stores_a_rover_experiment(tmp_path: Path) -> None:
    """The runner trains the rover runs and the store records the rover scenario."""
    p = plan(ExperimentConfig.model_validate(ROVER))
    summary = run_plan(p, tmp_path, show_progress=False)
    assert (summary.stored, summary.skipped) == (4, 0)
    with sqlite3.connect(tmp_path / "results.sqlite") as db:
        meta = dict(db.execute("select key, value from meta").fetchall())
    n_episodes = len(episodes_table(tmp_path))
    assert json.loads(meta["scenario"])["name"] == "rover-crater"
    assert "rovers" in json.loads(meta["scenario"])
    assert n_episodes == 4 * 4
    again = run_plan(p, tmp_path, show_progress=False)
    assert (again.stored, again.skipped) == (0, 4)
