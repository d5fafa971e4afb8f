"""The four learners: DCBRL and the MA-QL, MA-LQL, MA-HQL baselines, batched over worlds.

`base` (algorithm codes, `LearnParams`, `TeamState`, the `Learner` protocol), `step` (the
per-world step every caller runs), `team` (the teams' step-by-step API), `dcbrl` and
`independent` (each algorithm's part of the step), `tabular` (Q-table rules), the update rules
`qlearning`, `hysteretic`, `lenient`, `consensus`, and `params`, `io`, `pettingzoo_driver`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from dcbrl.learners.base import KeySpace, Learner, Outgoing
from dcbrl.learners.params import ALGORITHMS, LABELS, LearnerParams
from dcbrl.learners.team import DCBRL, HystereticQ, IndependentQ, LenientQ

CLASSES: dict[str, type[Any]] = {
    "dcbrl": DCBRL,
    "ma-ql": IndependentQ,
    "ma-lql": LenientQ,
    "ma-hql": HystereticQ,
}

__all__ = ["ALGORITHMS", "CLASSES", "LABELS", "KeySpace", "Learner", "Outgoing", "make_learner",
           "make_params"]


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
    learner: Learner = CLASSES[algorithm](params, n_agents, n_obs, n_actions, generators, keys)
    return learner
