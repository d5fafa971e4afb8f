"""Q-learning's update rule [paper, SPEC section 3]: Q(s,a) += alpha * (target - Q(s,a))."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]


def td_target(reward: F, q_next_max: F, absorbing: NDArray[np.bool_], gamma: float) -> F:
    """r + gamma * max_a' Q(s', a'), the max term being 0 after an absorbing transition."""
    return reward + gamma * np.where(absorbing, 0.0, q_next_max)


def update(q_sa: F, target: F, alpha: float) -> F:
    """The Q-learning step: move Q(s,a) by alpha of the TD error."""
    return q_sa + alpha * (target - q_sa)
