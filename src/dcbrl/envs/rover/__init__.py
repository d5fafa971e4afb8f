"""The continuous-state rover world (docs/rover.md): scenarios, the batched compiled
core, tile coding for tabular learners, and the PettingZoo façade ``dcbrl/Rover-v0``.

``import dcbrl`` registers `dcbrl/Rover-v0` with PettingZoo (lazily); `register_rover` does it now.
The façade (`RoverParallelEnv`, `register_rover`) is imported, and with it PettingZoo and
Gymnasium, on its first use, not by the training loop.
"""

from typing import TYPE_CHECKING, Any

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
from dcbrl.envs.rover.scenario import (
    RoverScenario,
    RoverScenarioError,
    load_rover_scenario,
    parse_rover_scenario,
    rover_preset_names,
)
from dcbrl.envs.rover.tiles import TileCoder, position_coder

if TYPE_CHECKING:
    from dcbrl.envs.rover.pettingzoo_env import RoverParallelEnv, register_rover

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

_FACADE = ("RoverParallelEnv", "register_rover")


def __getattr__(name: str) -> Any:
    """The façade's names, imported from `dcbrl.envs.rover.pettingzoo_env` on first use."""
    if name in _FACADE:
        from dcbrl.envs.rover import pettingzoo_env

        return getattr(pettingzoo_env, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
