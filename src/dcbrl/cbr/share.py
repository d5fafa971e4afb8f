"""Receiving cases: the a^c_others delivered by the channel go into TCB_others [paper].

When several cases for one observation arrive in an episode, the one with the higher er is kept
[ours]; among equal er, the one already held (then the lowest sender index).
"""

from __future__ import annotations

import numpy as np

from dcbrl.cbr.case_base import Cases
from dcbrl.comms.channel import Delivery


def collect(others: Cases, delivery: Delivery) -> None:
    """Put each delivered case <o, a, tv, er> into the receiver's TCB_others [B, N, O]."""
    b, sender, receiver = np.nonzero(delivery.received)
    if b.size == 0:
        return
    msg = delivery.payload[b, sender]
    o, a, er = msg[:, 0].astype(np.int64), msg[:, 1].astype(np.int64), msg[:, 3]
    _, n_agents, n_obs = others.present.shape
    key = (b * n_agents + receiver) * n_obs + o
    order = np.lexsort((sender, -er, key))  # by key, then highest er first, then sender
    first = np.ones(order.size, dtype=bool)
    first[1:] = key[order][1:] != key[order][:-1]
    pick = order[first]
    bi, ri, oi = b[pick], receiver[pick], o[pick]
    held = others.present[bi, ri, oi]
    take = ~held | (er[pick] > others.er[bi, ri, oi])
    bi, ri, oi = bi[take], ri[take], oi[take]
    others.present[bi, ri, oi] = True
    others.action[bi, ri, oi] = a[pick][take]
    others.er[bi, ri, oi] = er[pick][take]
