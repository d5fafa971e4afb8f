"""RETAIN [paper]: keep the episode's new cases after a success; adopt received cases; forget.

Adoption, for retained and received cases alike: insert where the CB has no case for o, replace
the stored case where the candidate's er is higher [ours, after QCBRL's "replaced by better ones"].
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline, ufunc
from dcbrl.cbr.case_base import INITIAL_TRUST, Cases

#: Slack in the removal test: trust values move in float steps (0.5 + 0.1 + 0.1 - 0.2 - 0.2 is
#: 0.29999999999999993), and a case whose exact trust equals trust_min must not be removed.
TRUST_TOLERANCE = 1e-9


@ufunc("boolean(boolean, float64, boolean, float64)")
def better(present: bool, er: float, candidate_present: bool, candidate_er: float) -> bool:
    """A candidate case is adopted where the slot is empty or holds a case of lower er."""
    return candidate_present and (not present or candidate_er > er)


@ufunc("boolean(float64, float64)")
def trusted(tv: float, trust_min: float) -> bool:
    """A case is kept while tv >= trust_min (removed when below) [paper: trust-value removal]."""
    return tv >= trust_min - TRUST_TOLERANCE


@jit_inline
def adopt_case(
    present: NDArray[np.bool_],
    action: NDArray[np.int64],
    tv: NDArray[np.float64],
    er: NDArray[np.float64],
    o: int,
    candidate_action: int,
    candidate_er: float,
    tv0: float,
) -> int:
    """Adopt one candidate case <o, a, er> into one agent's CB [O] if `better`, with trust tv0.

    Returns 1 when the CB gained a case (the slot was empty), else 0.
    """
    if not better(present[o], er[o], True, candidate_er):
        return 0
    grew = 0 if present[o] else 1
    present[o] = True
    action[o] = candidate_action
    er[o] = candidate_er
    tv[o] = tv0
    return grew


@jit_inline
def forget_case(present: NDArray[np.bool_], tv: NDArray[np.float64], o: int, trust_min: float
                ) -> int:
    """Delete one agent's case for o if its tv fell below trust_min; returns 1 if deleted."""
    if present[o] and not trusted(tv[o], trust_min):
        present[o] = False
        return 1
    return 0


@jit_inline
def adopt_agent(
    present: NDArray[np.bool_],
    action: NDArray[np.int64],
    tv: NDArray[np.float64],
    er: NDArray[np.float64],
    cand_present: NDArray[np.bool_],
    cand_action: NDArray[np.int64],
    cand_er: NDArray[np.float64],
    tv0: float,
) -> None:
    """Adopt one agent's candidate cases [O] into its CB [O], each with trust tv0."""
    for o in range(present.shape[0]):
        if cand_present[o]:
            adopt_case(present, action, tv, er, o, cand_action[o], cand_er[o], tv0)


@jit_inline
def retain_agent(
    present: NDArray[np.bool_],
    action: NDArray[np.int64],
    tv: NDArray[np.float64],
    er: NDArray[np.float64],
    tcb_present: NDArray[np.bool_],
    tcb_action: NDArray[np.int64],
    tcb_er: NDArray[np.float64],
    success: bool,
    episode_return: float,
    tv0: float,
) -> None:
    """On success, one agent's TCB cases get er = its return and are adopted; else none."""
    for o in range(tcb_present.shape[0]):
        if tcb_present[o]:
            tcb_er[o] = episode_return
    if success:
        adopt_agent(present, action, tv, er, tcb_present, tcb_action, tcb_er, tv0)


@jit_inline
def forget_agent(present: NDArray[np.bool_], tv: NDArray[np.float64], trust_min: float) -> None:
    """Delete one agent's cases whose tv fell below trust_min."""
    for o in range(present.shape[0]):
        forget_case(present, tv, o, trust_min)


# ---- the same rules over the stores of W worlds [W, N, O] ------------------------------------
def adopt(cb: Cases, candidates: Cases, tv0: float = INITIAL_TRUST) -> None:
    """Store each candidate case where the slot is empty or holds a case of lower er; tv = tv0."""
    for w, n in np.ndindex(*cb.present.shape[:2]):
        adopt_agent(cb.present[w, n], cb.action[w, n], cb.tv[w, n], cb.er[w, n],
                    candidates.present[w, n], candidates.action[w, n], candidates.er[w, n], tv0)


def retain(
    cb: Cases,
    tcb: Cases,
    success: NDArray[np.bool_],
    returns: NDArray[np.float64],
    tv0: float = INITIAL_TRUST,
) -> None:
    """RETAIN for the ended worlds: cb, tcb [W, N, O], success [W], returns [W, N]."""
    for w, n in np.ndindex(*returns.shape):
        retain_agent(cb.present[w, n], cb.action[w, n], cb.tv[w, n], cb.er[w, n],
                     tcb.present[w, n], tcb.action[w, n], tcb.er[w, n], bool(success[w]),
                     float(returns[w, n]), tv0)


def merge_shared(cb: Cases, others: Cases, tv0: float = INITIAL_TRUST) -> None:
    """Adopt the cases received this episode (TCB_others), trust reset to tv0 (0.5) [ours]."""
    adopt(cb, others, tv0)


def forget(cb: Cases, trust_min: float) -> None:
    """Delete the cases whose trust value fell below trust_min [paper: trust-value removal]."""
    for w, n in np.ndindex(*cb.present.shape[:2]):
        forget_agent(cb.present[w, n], cb.tv[w, n], trust_min)
