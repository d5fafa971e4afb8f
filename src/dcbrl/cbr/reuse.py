"""REUSE [paper]: act on the retrieved case's action, mark the case used, make a^c to broadcast."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl.cbr.case_base import Cases


def reuse(
    cb: Cases, used: NDArray[np.bool_], obs: NDArray[np.int64], reusing: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """Mark the reused cases in `used` [B, N, O]; return the broadcast payload <o, a, tv, er>.

    The payload [B, N, 4] follows `dcbrl.comms.messages.CASE`; only rows in `reusing` are sent.
    """
    b = np.arange(obs.shape[0])[:, None]
    n = np.arange(obs.shape[1])[None, :]
    used[b, n, obs] |= reusing
    return np.stack(
        [obs, cb.action[b, n, obs], cb.tv[b, n, obs], cb.er[b, n, obs]], axis=-1
    ).astype(np.float64)
