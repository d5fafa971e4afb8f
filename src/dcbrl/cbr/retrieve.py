"""RETRIEVE [paper]: find the case for the current observation o^p in the agent's CB.

Retrieval is an exact match on o^p [ours, SPEC section 4]: the CB has one slot per observation.
"""

from __future__ import annotations

from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool


@jit_inline
def retrieve_case(present: Bool, n: int, o: int) -> bool:
    """Whether agent n's CB holds a case for o^p (present [N, O]: the world's agents, indexed
    in place, since a per-agent view costs a reference count at every step)."""
    return bool(present[n, o])
