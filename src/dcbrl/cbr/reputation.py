"""The sender-trust defence (SPEC 6.4): a beta reputation per (receiver, sender) [lit: Josang and
Ismail 2002, the beta reputation system].

Each receiver counts, per sender, the REVISE outcomes of the CB cases it adopted from that sender:
r (revised up, a success) and s (revised down, a failure); the sender's reputation is
(r + 1) / (r + s + 2), 0.5 before any outcome (the paper's tv0). With ``sender_trust = "beta"`` a
received case is collected and merged only while its sender's reputation is at least
``sender_trust_min``, and it enters the CB with tv0 = that reputation. The counts, the origin of
every CB case and the first episode each sender fell below the threshold are kept whatever the
defence (they change no decision under "none"), for the study's metrics.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool, F, I
from dcbrl.cbr.case_base import CaseBase
from dcbrl.cbr.retain import adopt_case, better

#: `origin` of a case the agent made itself (RETAIN), or of an empty slot.
OWN = -1


class TrustGate(NamedTuple):
    """The defence's parameters (`DCBRLParams.sender_trust`, `sender_trust_min`)."""

    beta: bool  #: sender_trust == "beta": gate adoption and set tv0 by reputation
    trust_min: float  #: a sender below this reputation is not adopted from [SPEC 6.4: 0.3]


class SenderTrust(NamedTuple):
    """A team's reputation state: [B, ...] in a learner, one world's [N, ...] in the kernels."""

    up: F  #: [N_receiver, N_sender] r: outcomes revised up
    down: F  #: [N_receiver, N_sender] s: outcomes revised down
    origin: NDArray[np.int16]  #: [N, O] sender of each CB case, OWN for the agent's own
    others_from: NDArray[np.int16]  #: [N, O] sender of each TCB_others case
    distrusted_at: I  #: [N_receiver, N_sender] first episode ending below trust_min, -1 never
    episodes: I  #: [1] episodes ended


def empty_trust(shape: tuple[int, ...], n_agents: int, n_slots: int) -> SenderTrust:
    """Fresh state for `shape` worlds (``(B,)``): no outcomes, every slot OWN, none distrusted."""
    pair = (*shape, n_agents, n_agents)
    return SenderTrust(np.zeros(pair), np.zeros(pair),
                       np.full((*shape, n_agents, n_slots), OWN, np.int16),
                       np.full((*shape, n_agents, n_slots), OWN, np.int16),
                       np.full(pair, -1, np.int64), np.zeros((*shape, 1), np.int64))


@jit_inline
def reputation(trust: SenderTrust, r: int, s: int) -> float:
    """Receiver r's beta reputation of sender s: (r + 1) / (r + s + 2)."""
    return float((trust.up[r, s] + 1.0) / (trust.up[r, s] + trust.down[r, s] + 2.0))


@jit_inline
def gate_world(trust: SenderTrust, gate: TrustGate, received: Bool) -> None:
    """With the beta defence, drop the deliveries received[s, r] from senders r distrusts."""
    if not gate.beta:
        return
    for s in range(received.shape[0]):
        for r in range(received.shape[1]):
            if received[s, r] and reputation(trust, r, s) < gate.trust_min:
                received[s, r] = False


@jit_inline
def credit_sender(trust: SenderTrust | None, n: int, o: int, success: bool) -> None:
    """REVISE of agent n's used case o: count the outcome against the case's sender."""
    if trust is None:
        return
    s = trust.origin[n, o]
    if s >= 0:
        if success:
            trust.up[n, s] += 1.0
        else:
            trust.down[n, s] += 1.0


@jit_inline
def retain_own(trust: SenderTrust | None, cb: CaseBase, n: int, o: int, action: int,
               er: float, tv0: float) -> int:
    """RETAIN agent n's own case (`adopt_case`), marking the slot OWN when adopted."""
    if trust is not None and better(cb.present[o], cb.er[o], er):
        trust.origin[n, o] = OWN
    return adopt_case(cb, o, action, er, tv0)


@jit_inline
def merge_received(trust: SenderTrust | None, gate: TrustGate | None, cb: CaseBase, n: int,
                   o: int, action: int, er: float, tv0: float) -> int:
    """Merge agent n's TCB_others case o (`adopt_case`), recording its sender as the origin.

    With the beta defence: refused while the sender is below trust_min, else tv0 = reputation.
    """
    if trust is None or gate is None:
        return adopt_case(cb, o, action, er, tv0)
    s = int(trust.others_from[n, o])
    tv = tv0
    if gate.beta and s >= 0:
        tv = reputation(trust, n, s)
        if tv < gate.trust_min:
            return 0
    if better(cb.present[o], cb.er[o], er):
        trust.origin[n, o] = s
    return adopt_case(cb, o, action, er, tv)


@jit_inline
def end_trust(trust: SenderTrust | None, gate: TrustGate | None) -> None:
    """After an episode's REVISE: count it, and note who first fell below the threshold."""
    if trust is None or gate is None:
        return
    trust.episodes[0] += 1
    n = trust.up.shape[0]
    for r in range(n):
        for s in range(n):
            if trust.distrusted_at[r, s] < 0 and reputation(trust, r, s) < gate.trust_min:
                trust.distrusted_at[r, s] = trust.episodes[0]
