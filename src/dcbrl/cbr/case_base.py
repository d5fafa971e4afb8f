"""Case bases as arrays: one slot per (world, agent, observation), since retrieval is exact [ours].

A case is c = <o, a, tv, er> [paper]: the observation is the slot's index, the action, the trust
value tv and the episode reward er (NaN while none). Three stores per agent [paper]: the case base
CB, the temporary case base TCB (cases made this episode: o and a; RETAIN gives them tv0 and the
episode's return) and TCB_others (cases received this episode: o, a and the sender's er; merged
with tv0). `used` marks the CB cases reused this episode, for REVISE. Every store is a NamedTuple
of arrays [..., O]: [B, N, O] in a learner, [N, O] for one world in the kernels (`world`).

`Touched` lists, per agent, the slots the episode touched (used, TCB, TCB_others), so that the
episode's end (`cbr.cycle.end_episode`) visits those slots only: O(touched), not O(O). Every
write of those stores goes through `touch`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline
from dcbrl.arrays import Bool, F, I
from dcbrl.cbr import INITIAL_TRUST


class CaseBase(NamedTuple):
    """The CB: which slots hold a case, and its a, tv and er."""

    present: Bool
    action: I
    tv: F
    er: F


class NewCases(NamedTuple):
    """The TCB: the episode's latest solver case <o^p, a^p> per observation."""

    present: Bool
    action: I


class Received(NamedTuple):
    """TCB_others: the best case <o, a, er> received this episode per observation."""

    present: Bool
    action: I
    er: F


class Touched(NamedTuple):
    """The slots the episode touched, per agent: slots[n, :filled[n]] in the order first touched;
    listed marks them (a slot is listed once, whatever clears its flags before the end)."""

    slots: NDArray[np.int32]
    filled: I
    listed: Bool


class CaseStores(NamedTuple):
    """One agent team's case stores: CB, the CB cases used this episode, TCB and TCB_others,
    and the list of the slots touched this episode."""

    cb: CaseBase
    used: Bool
    tcb: NewCases
    others: Received
    touched: Touched


def empty_stores(shape: tuple[int, ...]) -> CaseStores:
    """Empty stores of slot shape `shape` ([B, N, O]; O = 0 for learners without cases)."""
    return CaseStores(
        cb=CaseBase(np.zeros(shape, np.bool_), np.zeros(shape, np.int64),
                    np.full(shape, INITIAL_TRUST), np.full(shape, np.nan)),
        used=np.zeros(shape, np.bool_),
        tcb=NewCases(np.zeros(shape, np.bool_), np.zeros(shape, np.int64)),
        others=Received(np.zeros(shape, np.bool_), np.zeros(shape, np.int64),
                        np.full(shape, np.nan)),
        touched=Touched(np.zeros(shape, np.int32), np.zeros(shape[:-1], np.int64),
                        np.zeros(shape, np.bool_)),
    )


@jit_inline
def touch(touched: Touched, n: int, o: int) -> None:
    """List agent n's slot o as touched this episode (once)."""
    if not touched.listed[n, o]:
        touched.listed[n, o] = True
        touched.slots[n, touched.filled[n]] = o
        touched.filled[n] += 1


#: Up to this many touched slots an episode's list is sorted by insertion, above by numba's
#: quicksort, which costs about 0.9 us even for 7 slots (measured: most of DCBRL's end of episode
#: on the paper preset, where an agent touches 5-15 slots).
INSERTION_MAX = 32


@jit
def touched_slots(touched: Touched, n: int) -> NDArray[np.int64]:
    """Agent n's touched slots in increasing order (the order a full scan visits them), and the
    list emptied."""
    k = touched.filled[n]
    out = touched.slots[n, :k].astype(np.int64)
    if k > INSERTION_MAX:
        out.sort()
    else:
        for i in range(1, k):  # insertion sort (the slots are distinct)
            v, j = out[i], i - 1
            while j >= 0 and out[j] > v:
                out[j + 1] = out[j]
                j -= 1
            out[j + 1] = v
    for i in range(k):
        touched.listed[n, out[i]] = False
    touched.filled[n] = 0
    return out


def size(cb: CaseBase) -> I:
    """[B] cases held over the team, for a CB [B, N, O]."""
    out: I = cb.present.sum(axis=(1, 2)).astype(np.int64)
    return out
