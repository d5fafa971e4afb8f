"""REUSE [paper]: act on the retrieved case's action, mark the case used, make a^c to broadcast."""

from __future__ import annotations

from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool, F
from dcbrl.cbr.case_base import CaseBase


@jit_inline
def reuse_case(cb: CaseBase, used: Bool, o: int, message: F) -> int:
    """Mark one agent's case for o^p used; write a^c = <o, a, tv, er> into message [4]; return a.

    cb and used are that agent's [O]; the message follows `dcbrl.comms.messages.CASE`.
    """
    used[o] = True
    message[0], message[1], message[2], message[3] = o, cb.action[o], cb.tv[o], cb.er[o]
    return int(cb.action[o])
