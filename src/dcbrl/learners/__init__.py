"""The four learners: DCBRL and the MA-QL, MA-LQL, MA-HQL baselines, batched over worlds.

`base` (algorithm codes, `LearnParams`, `TeamState`, the `Learner` protocol), `step` (the
per-world step every caller runs), `team` (the teams' step-by-step API), `dcbrl` and
`independent` (each algorithm's part of the step), `tabular` (Q-table rules), the update rules
`qlearning`, `hysteretic`, `lenient`, `consensus`, and `params`, `io` (the PettingZoo driver is
`dcbrl.integration.driver`).

The parameters (`params`: pydantic only) are imported with the package; the teams, and with
them numba and the kernels, on first use of `make_learner`, `CLASSES` or a name of `base`, so
that what reads only the parameters and labels (the report, the command line) stays light.
"""

from __future__ import annotations

import functools
from typing import TYPE_CHECKING, Any

import numpy as np

from dcbrl.learners.params import ALGORITHMS, LABELS, LearnerParams

if TYPE_CHECKING:
    from dcbrl.envs.keys import KeySpace
    from dcbrl.learners.base import Learner, Outgoing

__all__ = ["ALGORITHMS", "CLASSES", "LABELS", "KeySpace", "Learner", "Outgoing", "make_learner",
           "make_params"]


@functools.cache
def classes() -> dict[str, type[Any]]:
    """The team class of each algorithm name (imports the kernels); the one dict `CLASSES`
    names."""
    from dcbrl.learners.team import DCBRL, HystereticQ, IndependentQ, LenientQ

    return {"dcbrl": DCBRL, "ma-ql": IndependentQ, "ma-lql": LenientQ, "ma-hql": HystereticQ}


def __getattr__(name: str) -> Any:
    """`CLASSES` and `base`'s `KeySpace`, `Learner`, `Outgoing`, imported on first use."""
    if name == "CLASSES":
        return classes()
    if name == "KeySpace":  # (an environment's observation space: `dcbrl.envs.keys`)
        from dcbrl.envs.keys import KeySpace

        return KeySpace
    if name in ("Learner", "Outgoing"):
        from dcbrl.learners import base

        return getattr(base, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def make_params(algorithm: str, values: dict[str, Any] | None = None) -> LearnerParams:
    """Validate an algorithm's parameters (unknown names and bad values raise ValidationError)."""
    if algorithm not in ALGORITHMS:
        raise KeyError(f"unknown algorithm {algorithm!r} (known: {', '.join(ALGORITHMS)})")
    return ALGORITHMS[algorithm].model_validate(values or {})


def make_learner(
    algorithm: str,
    params: LearnerParams,
    n_agents: int,
    n_obs: int,
    n_actions: int,
    generators: list[np.random.Generator],
    keys: KeySpace | None = None,
) -> Learner:
    """A learner team of `algorithm` for len(generators) worlds; `keys`, the vector form of the
    observations (SPEC 6.5: DCBRL's similarity retrieval), None for cell indices."""
    learner: Learner = classes()[algorithm](params, n_agents, n_obs, n_actions, generators, keys)
    return learner
