"""Grid-world environments: scenarios, the batched core and the PettingZoo façade.

Importing this package registers ``"dcbrl/GridWorld-v0"`` with PettingZoo's registry (PettingZoo
1.27 does not load the ``pettingzoo.envs`` entry-point group by itself).
"""

from dcbrl.envs.grid import GridWorlds, StepResult
from dcbrl.envs.pettingzoo_env import ENV_ID, GridWorldParallelEnv, register_envs
from dcbrl.envs.scenario import Scenario, ScenarioError, load_scenario, preset_names

__all__ = [
    "ENV_ID",
    "GridWorldParallelEnv",
    "GridWorlds",
    "Scenario",
    "ScenarioError",
    "StepResult",
    "load_scenario",
    "preset_names",
    "register_envs",
]

register_envs()
