"""RETAIN [paper]: keep the episode's new cases after a success; adopt received cases; forget.

Adoption, for retained and received cases alike: insert where the CB has no case for o, replace
the stored case where the candidate's er is higher [ours, after QCBRL's "replaced by better ones"].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl.cbr.case_base import INITIAL_TRUST, Cases


def adopt(cb: Cases, candidates: Cases, tv0: float = INITIAL_TRUST) -> None:
    """Store each candidate case where the slot is empty or holds a case of lower er; tv = tv0."""
    better = candidates.present & (~cb.present | (candidates.er > cb.er))
    cb.present |= better
    cb.action = np.where(better, candidates.action, cb.action)
    cb.er = np.where(better, candidates.er, cb.er)
    cb.tv = np.where(better, tv0, cb.tv)


def retain(
    cb: Cases,
    tcb: Cases,
    success: NDArray[np.bool_],
    returns: NDArray[np.float64],
    tv0: float = INITIAL_TRUST,
) -> None:
    """On success, give each TCB case er = the agent's return and adopt it; on failure, nothing.

    Arrays are over the ended worlds: cb, tcb [W, N, O], success [W], returns [W, N].
    """
    tcb.er = np.where(tcb.present, returns[:, :, None], tcb.er)
    adopt(cb, Cases(tcb.present & success[:, None, None], tcb.action, tcb.tv, tcb.er), tv0)


def merge_shared(cb: Cases, others: Cases, tv0: float = INITIAL_TRUST) -> None:
    """Adopt the cases received this episode (TCB_others), trust reset to tv0 (0.5) [ours]."""
    adopt(cb, others, tv0)


#: Slack in the removal test: trust values move in float steps (0.5 + 0.1 + 0.1 - 0.2 - 0.2 is
#: 0.29999999999999993), and a case whose exact trust equals trust_min must not be removed.
TRUST_TOLERANCE = 1e-9


def forget(cb: Cases, trust_min: float) -> None:
    """Delete the cases whose trust value fell below trust_min [paper: trust-value removal]."""
    cb.present &= cb.tv >= trust_min - TRUST_TOLERANCE
