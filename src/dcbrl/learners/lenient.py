"""Lenient Q-learning's update rule [lit: Palmer et al., AAMAS 2018; Wei & Luke, JMLR 2016].

Each pair (s, a) has a temperature T, starting at T0 and decayed by nu at each update of the pair.
A negative TD error is ignored with probability l = 1 - exp(-K * T), the leniency; a positive one
is always applied. Early on, teammates' exploratory mistakes are forgiven; later, less so.
"""

from __future__ import annotations

import math

from dcbrl._jit import ufunc


@ufunc("float64(float64, float64)")
def leniency(temperature: float, k: float) -> float:
    """l = 1 - exp(-K * T): the probability of ignoring a negative TD error."""
    return 1.0 - math.exp(-k * temperature)


@ufunc("float64(float64, float64, float64, float64, float64, float64)")
def update(q_sa: float, target: float, alpha: float, temperature: float, k: float, u: float
           ) -> float:
    """Apply alpha * delta unless delta < 0 and the uniform draw u falls below the leniency."""
    delta = target - q_sa
    if delta >= 0 or u >= leniency(temperature, k):
        return q_sa + alpha * delta
    return q_sa


@ufunc("float64(float64, float64)")
def decay(temperature: float, nu: float) -> float:
    """T <- nu * T, after each update of the pair."""
    return temperature * nu
