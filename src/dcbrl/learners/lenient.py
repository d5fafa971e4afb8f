"""Lenient Q-learning's update rule [lit: Palmer et al., AAMAS 2018; Wei & Luke, JMLR 2016].

Each pair (s, a) has a temperature T, starting at T0 and decayed by nu at each update of the pair.
A negative TD error is ignored with probability l = 1 - exp(-K * T), the leniency; a positive one
is always applied. Early on, teammates' exploratory mistakes are forgiven; later, less so.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]


def leniency(temperature: F, k: float) -> F:
    """l = 1 - exp(-K * T): the probability of ignoring a negative TD error."""
    return 1.0 - np.exp(-k * temperature)


def update(q_sa: F, target: F, alpha: float, temperature: F, k: float, u: F) -> F:
    """Apply alpha * delta unless delta < 0 and the uniform draw u falls below the leniency."""
    delta = target - q_sa
    apply = (delta >= 0) | (u >= leniency(temperature, k))
    return np.where(apply, q_sa + alpha * delta, q_sa)


def decay(temperature: F, nu: float) -> F:
    """T <- nu * T, after each update of the pair."""
    return temperature * nu
