"""Q-learning's update rule [paper, SPEC section 3]: Q(s,a) += alpha * (target - Q(s,a))."""

from __future__ import annotations

from dcbrl._jit import ufunc


@ufunc("float64(float64, float64, boolean, float64)")
def td_target(reward: float, q_next_max: float, absorbing: bool, gamma: float) -> float:
    """r + gamma * max_a' Q(s', a'), the max term being 0 after an absorbing transition."""
    return reward + gamma * (0.0 if absorbing else q_next_max)


@ufunc("float64(float64, float64, float64)")
def update(q_sa: float, target: float, alpha: float) -> float:
    """The Q-learning step: move Q(s,a) by alpha of the TD error."""
    return q_sa + alpha * (target - q_sa)
