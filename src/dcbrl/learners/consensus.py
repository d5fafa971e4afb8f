"""Q-value sharing (consensus) of the baselines [paper, SPEC section 3].

A receiver blends a shared entry into its own: ``convex`` (default [ours]) computes
alpha1 * Q_self + alpha2 * Q_shared; ``as-printed`` computes the paper's printed formula
(1 - alpha1) * Q_self + alpha2 * Q_shared, whose weights 0.3 + 0.3 shrink every shared value.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import ufunc

Mode = Literal["convex", "as-printed"]


def self_weight(alpha1: float, mode: Mode) -> float:
    """The weight of Q_self: alpha1 (convex) or 1 - alpha1 (as printed in the paper)."""
    return alpha1 if mode == "convex" else 1.0 - alpha1


@ufunc("float64(float64, float64, float64, float64)")
def weighted(q_self: float, q_shared: float, w_self: float, alpha2: float) -> float:
    """w_self * Q_self + alpha2 * Q_shared."""
    return w_self * q_self + alpha2 * q_shared


def blend(
    q_self: NDArray[np.float64] | float,
    q_shared: NDArray[np.float64] | float,
    alpha1: float,
    alpha2: float,
    mode: Mode = "convex",
) -> NDArray[np.float64]:
    """Q_updated(s, a) from the agent's own value and the shared one."""
    out: NDArray[np.float64] = weighted(q_self, q_shared, self_weight(alpha1, mode), alpha2)
    return out
