"""Grid-world environments: scenarios, the batched core and the PettingZoo façade.

``import dcbrl`` already registers ``"dcbrl/GridWorld-v0"`` with PettingZoo's registry, lazily
(`dcbrl.register_envs`; PettingZoo 1.27 loads no entry-point group by itself); importing this
package, which imports PettingZoo, completes it.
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
