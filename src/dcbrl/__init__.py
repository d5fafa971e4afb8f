"""dcbrl: decentralized case-based reasoning and reinforcement learning (DCBRL) for teams of agents.

Importing the package registers the grid world as ``"dcbrl/GridWorld-v0"`` and the continuous
rover world as ``"dcbrl/Rover-v0"`` with PettingZoo, so that ``import dcbrl`` is enough for
``pettingzoo.make("parallel", "dcbrl/GridWorld-v0", ...)``.
The registration is lazy and costs nothing here: it names the environment by an entry-point string
(nothing of ``dcbrl.envs`` or numba is imported until ``make``), and when PettingZoo is not yet
imported it happens right after PettingZoo's own import, by a one-shot import hook, so that the
command line does not pay for importing PettingZoo.
"""

from __future__ import annotations

import importlib.abc
import importlib.machinery
import importlib.util
import sys
from collections.abc import Sequence
from types import ModuleType
from typing import Any

#: The PettingZoo id of `dcbrl.envs.GridWorldParallelEnv` (parallel and AEC registries).
ENV_ID = "dcbrl/GridWorld-v0"
#: The PettingZoo id of `dcbrl.envs.rover.RoverParallelEnv`.
ROVER_ENV_ID = "dcbrl/Rover-v0"

#: Each id with its (parallel, AEC) entry points, named by string so nothing is imported here.
_ENTRY_POINTS = {
    ENV_ID: ("dcbrl.envs.pettingzoo_env:GridWorldParallelEnv", "dcbrl.envs.pettingzoo_env:env"),
    ROVER_ENV_ID: ("dcbrl.envs.rover.pettingzoo_env:RoverParallelEnv",
                   "dcbrl.envs.rover.pettingzoo_env:rover_env"),
}

__all__ = ["ENV_ID", "ROVER_ENV_ID", "register_envs"]


def register_envs() -> None:
    """Register dcbrl's environments in PettingZoo's parallel and AEC registries (idempotent)."""
    import pettingzoo

    for env_id, (parallel, aec) in _ENTRY_POINTS.items():
        if env_id not in pettingzoo.parallel_registry:
            pettingzoo.register("parallel", env_id, entry_point=parallel)
        if env_id not in pettingzoo.aec_registry:
            pettingzoo.register("aec", env_id, entry_point=aec)


class _RegisteringLoader(importlib.abc.Loader):
    """PettingZoo's own loader, which calls `register_envs` once PettingZoo's module has run."""

    def __init__(self, inner: importlib.abc.Loader) -> None:
        self._inner = inner

    def create_module(self, spec: importlib.machinery.ModuleSpec) -> ModuleType | None:
        return self._inner.create_module(spec)

    def exec_module(self, module: ModuleType) -> None:
        self._inner.exec_module(module)
        register_envs()

    def __getattr__(self, name: str) -> Any:  # get_resource_reader, is_package, ...
        return getattr(self._inner, name)


class _RegisterOnImport(importlib.abc.MetaPathFinder):
    """A one-shot finder: on ``import pettingzoo`` it removes itself and wraps the real loader."""

    def find_spec(
        self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None
    ) -> importlib.machinery.ModuleSpec | None:
        if fullname != "pettingzoo":
            return None
        if self in sys.meta_path:
            sys.meta_path.remove(self)
        spec = importlib.util.find_spec(fullname)
        if spec is not None and spec.loader is not None:
            spec.loader = _RegisteringLoader(spec.loader)
        return spec


def _register_lazily() -> None:
    if "pettingzoo" in sys.modules:
        register_envs()
    elif not any(isinstance(f, _RegisterOnImport) for f in sys.meta_path):
        sys.meta_path.insert(0, _RegisterOnImport())


_register_lazily()
