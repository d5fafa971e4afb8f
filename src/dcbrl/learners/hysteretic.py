"""Hysteretic Q-learning's update rule [lit: Matignon, Laurent, Le Fort-Piat, IROS 2007].

Two learning rates: alpha for a non-negative TD error, the smaller beta for a negative one, so that
an agent is slow to unlearn what a teammate's exploration punished.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]


def update(q_sa: F, target: F, alpha: float, beta: float) -> F:
    """Q += alpha * delta if delta >= 0 else beta * delta, with delta = target - Q."""
    delta = target - q_sa
    return q_sa + np.where(delta >= 0, alpha, beta) * delta
