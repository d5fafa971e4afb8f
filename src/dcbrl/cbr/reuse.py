"""REUSE [paper]: act on the retrieved case's action, mark the case used, make a^c to broadcast."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline
from dcbrl.cbr.case_base import Cases


@jit_inline
def reuse_case(
    action: NDArray[np.int64],
    tv: NDArray[np.float64],
    er: NDArray[np.float64],
    used: NDArray[np.bool_],
    o: int,
    message: NDArray[np.float64],
) -> int:
    """Mark one agent's case for o^p used; write a^c = <o, a, tv, er> into message [4]; return a.

    Arrays are that agent's [O]; the message follows `dcbrl.comms.messages.CASE`.
    """
    used[o] = True
    message[0], message[1], message[2], message[3] = o, action[o], tv[o], er[o]
    return int(action[o])


def reuse(
    cb: Cases, used: NDArray[np.bool_], obs: NDArray[np.int64], reusing: NDArray[np.bool_]
) -> NDArray[np.float64]:
    """Reuse the cases of the agents in `reusing` [B, N]; return every agent's payload [B, N, 4]."""
    out = np.zeros((*obs.shape, 4))
    for b, n in np.ndindex(*obs.shape):
        if reusing[b, n]:
            reuse_case(cb.action[b, n], cb.tv[b, n], cb.er[b, n], used[b, n], int(obs[b, n]),
                       out[b, n])
        else:
            o = obs[b, n]
            out[b, n] = (o, cb.action[b, n, o], cb.tv[b, n, o], cb.er[b, n, o])
    return out
