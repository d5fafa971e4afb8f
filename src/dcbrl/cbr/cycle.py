"""The end of DCBRL's CBR cycle (SPEC section 4, steps 5-8), composed from the per-case rules.

At a world's episode end, for every agent and every slot the episode touched (a case used, made
or received): REVISE the used case (`revise`), RETAIN the TCB case on success (`retain`), merge
the TCB_others case after a success (`retain.adopt_case`; after every episode with merge_shared
"always"), remove the case if its tv fell below trust_min; then the episode's stores are
emptied. A stored case elsewhere keeps its tv, which passed the removal test when it last
changed, so visiting only the touched slots gives the same CB. The slots are the stores'
`Touched` list, visited in increasing order as a full scan would (the sender reputation read by
a merge depends on the REVISE credits of the slots before it). Under the "beta-filter" defence
(SPEC 6.4) the cases an agent merged from a sender it now distrusts then leave its CB, wherever
they are (`reputation.distrusted_cases`); under "beta-finder" also those whose finder it now
distrusts, whoever relayed them.
"""

from __future__ import annotations

from typing import NamedTuple

from dcbrl._jit import jit
from dcbrl.arrays import Bool, F
from dcbrl.cbr.case_base import CaseBase, CaseStores, touched_slots
from dcbrl.cbr.reputation import (  # sender trust (SPEC 6.4)
    SenderTrust,
    TrustGate,
    credit_sender,
    distrusted_cases,
    end_trust,
    merge_received,
    retain_own,
)
from dcbrl.cbr.retain import forget_case
from dcbrl.cbr.revise import revise_case


class TrustRules(NamedTuple):
    """The trust-value parameters of steps 5-8 (`dcbrl.learners.params.DCBRLParams`)."""

    trust_up: float  #: tv increase of a used case after a success [ours]
    trust_down: float  #: tv decrease of a used case after a failure [ours]
    trust_min: float  #: cases with tv below are removed [ours]
    tv0: float  #: tv of a retained or merged case [paper: 0.5]
    merge_always: bool = False  #: merge TCB_others after failures too (merge_shared "always")
    own_outcome: bool = False  #: each agent's own outcome, not the team's (outcome "own")


@jit
def end_episode(stores: CaseStores, outcome: Bool, returns: F, rules: TrustRules,
                trust: SenderTrust, gate: TrustGate) -> int:
    """Steps 5-8 for one world's agents (stores [N, O], returns [N]); outcome [N] is the success
    each agent learns from (`learners.step.end_world`); trust and gate, the sender reputation
    (SPEC 6.4), credited with that same outcome. Returns the change in stored cases."""
    change = 0
    for n in range(stores.cb.present.shape[0]):
        success = bool(outcome[n])
        merge = success or rules.merge_always
        cb = CaseBase(stores.cb.present[n], stores.cb.action[n], stores.cb.tv[n], stores.cb.er[n])
        used, tcb, others = stores.used[n], stores.tcb, stores.others
        for o in touched_slots(stores.touched, n):
            if not (used[o] or tcb.present[n, o] or others.present[n, o]):
                continue
            if used[o]:  # 5. REVISE
                revise_case(cb, o, success, returns[n], rules.trust_up, rules.trust_down)
                credit_sender(trust, gate, n, o, success)  # SPEC 6.4: the sender's r or s
            if tcb.present[n, o] and success:  # 6. RETAIN, er = this episode's return
                change += retain_own(trust, cb, n, o, tcb.action[n, o], returns[n], rules.tv0)
            if others.present[n, o] and merge:  # 7. merge TCB_others
                change += merge_received(trust, gate, cb, n, o, others.action[n, o],
                                         others.er[n, o], rules.tv0)
            change -= forget_case(cb, o, rules.trust_min)  # 8. removal
            used[o] = tcb.present[n, o] = others.present[n, o] = False  # the stores emptied
        if gate.filter:  # SPEC 6.4, beta-filter: the cases of a distrusted sender go
            gone = distrusted_cases(trust, gate, n, cb.present)
            for o in range(gone.shape[0]):
                if gone[o]:
                    cb.present[o] = False
                    change -= 1
    end_trust(trust, gate)  # SPEC 6.4: who fell below sender_trust_min
    return change
