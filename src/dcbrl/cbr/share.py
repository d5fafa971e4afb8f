"""Receiving cases: the a^c_others delivered by the channel go into TCB_others [paper].

When several cases for one observation arrive in an episode, the one with the higher er is kept
[ours]; among equal er, the one already held (then the lowest sender index).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit_inline
from dcbrl.arrays import Bool, F
from dcbrl.cbr.case_base import Received, Touched, touch
from dcbrl.cbr.reputation import TrustGate, claimed_finder
from dcbrl.cbr.retain import better


@jit_inline
def collect_world(others: Received, received: Bool, payload: F, sender: NDArray[np.int16],
                  touched: Touched, finder: NDArray[np.int16], gate: TrustGate) -> None:
    """One world's delivery: received [N_sender, N_receiver], payload [N, 4] = <o, a, tv, er>
    (and under "beta-finder" the finder, [N, 5]), into the receivers' TCB_others [N, O];
    `sender` [N, O] records who sent each and `finder` [N, O] the finder it named (the sender
    without "beta-finder": `reputation.claimed_finder`) (SPEC 6.4); `touched`, the stores' list
    of touched slots (`case_base.touch`)."""
    present, action, er = others.present, others.action, others.er
    n_agents = received.shape[0]
    for r in range(n_agents):
        for s in range(n_agents):
            if not received[s, r]:
                continue
            o = int(payload[s, 0])
            best = s  # the highest er for o among the senders from s on (first on ties)
            for s2 in range(n_agents):
                if received[s2, r] and int(payload[s2, 0]) == o and s2 != s:
                    if s2 < s and payload[s2, 3] >= payload[s, 3]:
                        best = -1  # an earlier sender with at least this er wins
                        break
                    if s2 > s and payload[s2, 3] > payload[s, 3]:
                        best = -1  # a later sender with a strictly higher er wins
                        break
            if best >= 0 and better(present[r, o], er[r, o], payload[s, 3]):
                touch(touched, r, o)
                present[r, o] = True
                action[r, o] = int(payload[s, 1])
                er[r, o] = payload[s, 3]
                sender[r, o] = s
                finder[r, o] = claimed_finder(gate, payload, s)
