"""REVISE [paper]: raise the trust of used cases after a success, lower it after a failure."""

from __future__ import annotations

from dcbrl._jit import jit_inline, ufunc
from dcbrl.cbr.case_base import CaseBase


@ufunc("float64(float64, boolean, float64, float64)")
def revised_trust(tv: float, success: bool, trust_up: float, trust_down: float) -> float:
    """tv + trust_up on success, tv - trust_down on failure, clipped to [0, 1]."""
    return min(max(tv + (trust_up if success else -trust_down), 0.0), 1.0)


@jit_inline
def revise_case(cb: CaseBase, o: int, success: bool, episode_return: float, trust_up: float,
                trust_down: float) -> None:
    """REVISE one used case (one agent's CB [O], slot o): its tv, and on success er <- the
    episode's return [ours: er]."""
    cb.tv[o] = revised_trust(cb.tv[o], success, trust_up, trust_down)
    if success:
        cb.er[o] = episode_return
