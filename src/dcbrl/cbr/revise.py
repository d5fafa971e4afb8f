"""REVISE [paper]: raise the trust of used cases after a success, lower it after a failure."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline, ufunc
from dcbrl.cbr.case_base import Cases


@ufunc("float64(float64, boolean, float64, float64)")
def revised_trust(tv: float, success: bool, trust_up: float, trust_down: float) -> float:
    """tv + trust_up on success, tv - trust_down on failure, clipped to [0, 1]."""
    return min(max(tv + (trust_up if success else -trust_down), 0.0), 1.0)


@jit_inline
def revise_case(
    tv: NDArray[np.float64],
    er: NDArray[np.float64],
    o: int,
    success: bool,
    episode_return: float,
    trust_up: float,
    trust_down: float,
) -> None:
    """REVISE one used case (one agent's CB arrays [O], slot o): its tv, and on success its er."""
    tv[o] = revised_trust(tv[o], success, trust_up, trust_down)
    if success:
        er[o] = episode_return


@jit_inline
def revise_agent(
    tv: NDArray[np.float64],
    er: NDArray[np.float64],
    used: NDArray[np.bool_],
    success: bool,
    episode_return: float,
    trust_up: float,
    trust_down: float,
) -> None:
    """One agent's REVISE over its CB [O]: each used case's tv, and on success er <- the return."""
    for o in range(used.shape[0]):
        if used[o]:
            revise_case(tv, er, o, success, episode_return, trust_up, trust_down)


def revise(
    cb: Cases,
    used: NDArray[np.bool_],
    success: NDArray[np.bool_],
    returns: NDArray[np.float64],
    trust_up: float,
    trust_down: float,
) -> None:
    """REVISE for the ended worlds: cb, used [W, N, O], success [W], returns [W, N] [ours: er]."""
    for w, n in np.ndindex(*returns.shape):
        revise_agent(cb.tv[w, n], cb.er[w, n], used[w, n], bool(success[w]), float(returns[w, n]),
                     trust_up, trust_down)
