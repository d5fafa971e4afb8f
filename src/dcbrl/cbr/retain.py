"""RETAIN [paper]: adopt a candidate case into the CB; the removal of low-trust cases.

Adoption, for retained and received cases alike: insert where the CB has no case for o, replace
the stored case where the candidate's er is higher [ours, after QCBRL's "replaced by better ones"].
"""

from __future__ import annotations

from dcbrl._jit import jit_inline, ufunc
from dcbrl.cbr.case_base import CaseBase

#: Slack in the removal test: trust values move in float steps (0.5 + 0.1 + 0.1 - 0.2 - 0.2 is
#: 0.29999999999999993), and a case whose exact trust equals trust_min must not be removed.
TRUST_TOLERANCE = 1e-9


@ufunc("boolean(boolean, float64, float64)")
def better(present: bool, er: float, candidate_er: float) -> bool:
    """A candidate case is adopted where the slot is empty or holds a case of lower er."""
    return not present or candidate_er > er


@ufunc("boolean(float64, float64)")
def trusted(tv: float, trust_min: float) -> bool:
    """A case is kept while tv >= trust_min (removed when below) [paper: trust-value removal]."""
    return tv >= trust_min - TRUST_TOLERANCE


@jit_inline
def adopt_case(cb: CaseBase, o: int, candidate_action: int, candidate_er: float, tv0: float
               ) -> int:
    """Adopt one candidate case <o, a, er> into one agent's CB [O] if `better`, with trust tv0.

    Returns 1 when the CB gained a case (the slot was empty), else 0.
    """
    if not better(cb.present[o], cb.er[o], candidate_er):
        return 0
    grew = 0 if cb.present[o] else 1
    cb.present[o] = True
    cb.action[o] = candidate_action
    cb.er[o] = candidate_er
    cb.tv[o] = tv0
    return grew


@jit_inline
def forget_case(cb: CaseBase, o: int, trust_min: float) -> int:
    """Delete one agent's case for o if its tv fell below trust_min; returns 1 if deleted."""
    if cb.present[o] and not trusted(cb.tv[o], trust_min):
        cb.present[o] = False
        return 1
    return 0
