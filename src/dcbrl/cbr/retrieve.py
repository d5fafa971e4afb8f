"""RETRIEVE [paper]: find the case for the current observation o^p in the agent's CB."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl.cbr.case_base import Cases


def retrieve(cb: Cases, obs: NDArray[np.int64]) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """(found [B, N], action [B, N]) of the exact-match case for each agent's o^p [ours: exact]."""
    b = np.arange(obs.shape[0])[:, None]
    n = np.arange(obs.shape[1])[None, :]
    return cb.present[b, n, obs], cb.action[b, n, obs]
