"""RETRIEVE [paper]: find the case for the current observation o^p in the agent's CB.

Retrieval is an exact match on o^p [ours, SPEC section 4]: the CB has one slot per observation.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline
from dcbrl.cbr.case_base import Cases


@jit_inline
def retrieve_case(present: NDArray[np.bool_], action: NDArray[np.int64], o: int
                  ) -> tuple[bool, int]:
    """(found, action) of one agent's case for o^p; present and action are that agent's [O]."""
    return bool(present[o]), int(action[o])


def retrieve(cb: Cases, obs: NDArray[np.int64]) -> tuple[NDArray[np.bool_], NDArray[np.int64]]:
    """(found [B, N], action [B, N]) of the case for each agent's o^p."""
    b = np.arange(obs.shape[0])[:, None]
    n = np.arange(obs.shape[1])[None, :]
    return cb.present[b, n, obs], cb.action[b, n, obs]
