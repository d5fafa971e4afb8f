"""REVISE [paper]: raise the trust of the cases used in a successful episode, lower it if failed."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl.cbr.case_base import Cases


def revise(
    cb: Cases,
    used: NDArray[np.bool_],
    success: NDArray[np.bool_],
    returns: NDArray[np.float64],
    trust_up: float,
    trust_down: float,
) -> None:
    """tv +/- of every used case, clipped to [0, 1]; on success er <- the agent's return [ours].

    Arrays are over the ended worlds only: cb and used [W, N, O], success [W], returns [W, N].
    """
    won = success[:, None, None]
    delta = np.where(won, trust_up, -trust_down)
    cb.tv = np.where(used, np.clip(cb.tv + delta, 0.0, 1.0), cb.tv)
    cb.er = np.where(used & won, returns[:, :, None], cb.er)
