"""Grid-world environments: scenarios, the batched core and the PettingZoo façade.

``import dcbrl`` already registers ``"dcbrl/GridWorld-v0"`` with PettingZoo's registry, lazily
(`dcbrl.register_envs`; PettingZoo 1.27 loads no entry-point group by itself): on PettingZoo's
import. The façade (`GridWorldParallelEnv`) is imported, and with it PettingZoo and Gymnasium
(about 0.2 s), on its first use, not by the training loop that needs only the batched core.
"""

from typing import TYPE_CHECKING, Any

from dcbrl import ENV_ID, register_envs
from dcbrl.envs.grid import GridWorlds, StepResult
from dcbrl.envs.scenario import Scenario, ScenarioError, load_scenario, preset_names

if TYPE_CHECKING:
    from dcbrl.envs.pettingzoo_env import GridWorldParallelEnv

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


def __getattr__(name: str) -> Any:
    """`GridWorldParallelEnv`, imported from `dcbrl.envs.pettingzoo_env` on first use."""
    if name == "GridWorldParallelEnv":
        from dcbrl.envs.pettingzoo_env import GridWorldParallelEnv

        return GridWorldParallelEnv
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
