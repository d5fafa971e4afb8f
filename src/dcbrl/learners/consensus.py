"""Q-value sharing (consensus) of the baselines [paper, SPEC section 3].

A receiver blends a shared entry into its own: ``convex`` (default [ours]) computes
alpha1 * Q_self + alpha2 * Q_shared; ``as-printed`` computes the paper's printed formula
(1 - alpha1) * Q_self + alpha2 * Q_shared, whose weights 0.3 + 0.3 shrink every shared value.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import NDArray

F = NDArray[np.float64]
Mode = Literal["convex", "as-printed"]


def blend(q_self: F, q_shared: F, alpha1: float, alpha2: float, mode: Mode = "convex") -> F:
    """Q_updated(s, a) from the agent's own value and the shared one."""
    w_self = alpha1 if mode == "convex" else 1.0 - alpha1
    return w_self * q_self + alpha2 * q_shared
