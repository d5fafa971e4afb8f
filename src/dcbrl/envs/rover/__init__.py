"""The continuous-state rover world (issue 16, docs/rover.md): scenarios, the batched compiled
core, tile coding for tabular learners, and the PettingZoo façade ``dcbrl/Rover-v0``.

``import dcbrl`` registers `dcbrl/Rover-v0` with PettingZoo (lazily); `register_rover` does it now.
"""

from dcbrl import ROVER_ENV_ID
from dcbrl.envs.rover.dynamics import (
    HEADINGS,
    N_HEADINGS,
    OBS_DIM,
    OBS_HIGH,
    OBS_LOW,
    RoverStepResult,
    RoverWorlds,
    safe_headings,
    world_rngs,
)
from dcbrl.envs.rover.pettingzoo_env import RoverParallelEnv, register_rover
from dcbrl.envs.rover.scenario import (
    RoverScenario,
    RoverScenarioError,
    load_rover_scenario,
    parse_rover_scenario,
    rover_preset_names,
)
from dcbrl.envs.rover.tiles import TileCoder, position_coder

__all__ = [
    "HEADINGS",
    "N_HEADINGS",
    "OBS_DIM",
    "OBS_HIGH",
    "OBS_LOW",
    "ROVER_ENV_ID",
    "RoverParallelEnv",
    "RoverScenario",
    "RoverScenarioError",
    "RoverStepResult",
    "RoverWorlds",
    "TileCoder",
    "load_rover_scenario",
    "parse_rover_scenario",
    "position_coder",
    "register_rover",
    "rover_preset_names",
    "safe_headings",
    "world_rngs",
]
