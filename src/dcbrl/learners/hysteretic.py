"""Hysteretic Q-learning's update rule [lit: Matignon, Laurent, Le Fort-Piat, IROS 2007].

Two learning rates: alpha for a non-negative TD error, the smaller beta for a negative one, so that
an agent is slow to unlearn what a teammate's exploration punished.
"""

from __future__ import annotations

from dcbrl._jit import ufunc


@ufunc("float64(float64, float64, float64, float64)")
def update(q_sa: float, target: float, alpha: float, beta: float) -> float:
    """Q += alpha * delta if delta >= 0 else beta * delta, with delta = target - Q."""
    delta = target - q_sa
    return q_sa + (alpha if delta >= 0 else beta) * delta
