"""REUSE [paper]: act on the retrieved case's action, mark the case used, make a^c to broadcast."""

from __future__ import annotations

from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool, F
from dcbrl.cbr.case_base import CaseBase


@jit_inline
def reuse_case(cb: CaseBase, used: Bool, n: int, o: int, message: F) -> int:
    """Mark agent n's case for o^p used; write a^c = <o, a, tv, er> into message[n] ([N, 4]);
    return a.

    cb and used are the world's agents' [N, O] (indexed in place: no per-agent views, each a
    reference count per step); the message follows `dcbrl.comms.messages.CASE`.
    """
    used[n, o] = True
    a = cb.action[n, o]
    message[n, 0], message[n, 1], message[n, 2], message[n, 3] = o, a, cb.tv[n, o], cb.er[n, o]
    return int(a)
