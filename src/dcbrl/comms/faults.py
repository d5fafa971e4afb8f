"""Faulty and lying senders (SPEC 6.4): what a faulty agent's broadcast becomes on the link.

A faulty agent learns for itself like any other; only what it sends lies. The transform
`corrupt_world` rewrites one world's outgoing messages (buf.send, buf.message) in one place, after
the learners decided what to send and before the channel (`dcbrl.experiments.loop.run_world`),
for DCBRL's cases a^c = <o, a, tv, er> and the baselines' Q-entries (o, a, Q) alike:

- ``silent``: sends nothing (no message is counted);
- ``random-cases``: the message's action a is replaced by a uniform random action [ours: for a
  Q-entry too, so the true value is reported for a random action];
- ``inverted``: a becomes the opposite move, up <-> down, left <-> right (stay stays);
- ``inflated``: er (a case) or Q (a Q-entry) is reported `INFLATE` above the truth [ours].

Under ``sender_trust = "beta-finder"`` a case message also names the case's finder (its last
field, `dcbrl.comms.messages.with_finder`). What a liar puts there is the fault model's choice
[ours], per group of liars (`Fault`'s fourth element, an experiment file's ``finder``): by
default ("self") a liar names itself as the finder of every case it corrupts (the liar owns its
lie), or ("honest", `FaultTable.frame`) a uniform random honest teammate (the attack the field
opens: blaming an honest agent for the lie), drawn from the same "faults" stream after the
kind's own draw. A silent agent sends nothing; a sleeper before its start sends the true
finder. Under ``"beta-finder-signed"`` the finder signs the case (`FaultTable.signed`): a liar
cannot sign as another agent, so a framing liar's message carries a finder that fails
verification (`dcbrl.comms.messages.FORGED`, dropped by every receiver), and one that names
itself is signed by itself.

A ``silent`` agent sends no hazard message either (SPEC 6.3's "learned" safety; `silence_hazards`);
the other kinds report hazards truthfully [ours: a hazard is about the map, and the kinds of SPEC
6.4 lie about cases and Q-entries].

Each fault starts at its episode `start` (a sleeper is honest before). Random actions come from
the world's own "faults" stream (`dcbrl.streams`), drawn only when a random-cases liar sends, so
runs without faults draw nothing and stay bit for bit what they were.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import NamedTuple

import numpy as np
from numpy.typing import NDArray

from dcbrl._jit import jit, jit_inline
from dcbrl.comms.messages import FORGED

#: Kind codes of the kernel; index = code, 0 = honest.
KINDS: tuple[str, ...] = ("honest", "silent", "random-cases", "inverted", "inflated")
HONEST, SILENT, RANDOM_CASES, INVERTED, INFLATED = range(5)
#: What a liar names as a case's finder ("beta-finder" messages): itself, or an honest teammate
LIAR_FINDERS = ("self", "honest")
#: What an inflated liar adds to er or Q [ours]: ten times the paper's target reward (100), far
#: above any return or Q-value of the presets (whose rewards are at most 100 in magnitude).
INFLATE = 1000.0


class FaultTable(NamedTuple):
    """One world's faults as the kernel reads them: per agent, its kind code and start episode."""

    kind: NDArray[np.int8]  #: [N] a `KINDS` code (0: honest)
    start: NDArray[np.int64]  #: [N] first faulty episode (0: faulty from the start)
    inflate: float  #: the `inflated` offset on er or Q (`INFLATE`)
    #: the case message's finder field (its last, "beta-finder"), -1: the messages have none
    finder_field: int
    #: [N] the liar names a random honest teammate as the finder, not itself [ours]
    frame: NDArray[np.bool_]
    #: the finder signs its case ("beta-finder-signed"): a finder named by a liar other than
    #: itself fails verification (`FORGED`)
    signed: bool
    #: some agent is faulty: `corrupt_world` is called at all (it is compiled apart)
    active: bool = False


#: One group of faulty senders: (agents, kind, start), or (agents, kind, start, finder) with the
#: finder they name, one of `LIAR_FINDERS` ("self" when left out).
Fault = tuple[Sequence[int], str, int] | tuple[Sequence[int], str, int, str]


def fault_table(n_agents: int, faults: Sequence[Fault] = (), finder_field: int = -1,
                signed: bool = False) -> FaultTable:
    """The kernel's table from `Fault` entries (a later entry naming the same agent overrides an
    earlier one); ValueError naming an unknown kind or finder, an agent outside the team or a
    negative start (an experiment file's `FaultSpec` says so earlier, with its table).
    `finder_field`: the messages' finder field (-1: none); `signed`: the finder field is signed
    (`FaultTable.signed`)."""
    kind = np.zeros(n_agents, np.int8)
    start = np.zeros(n_agents, np.int64)
    frame = np.zeros(n_agents, np.bool_)
    for agents, name, first, *named in faults:
        names = str(named[0]) if named else LIAR_FINDERS[0]
        if name not in KINDS[1:]:
            raise ValueError(f"faults: unknown kind {name!r} (known: {', '.join(KINDS[1:])})")
        if names not in LIAR_FINDERS:
            raise ValueError(f"faults: unknown finder {names!r} (known: "
                             f"{', '.join(LIAR_FINDERS)})")
        if int(first) < 0:
            raise ValueError(f"faults: start {first} must be >= 0")
        for a in agents:
            if not 0 <= int(a) < n_agents:
                raise ValueError(f"faults: agent {a} is not in the team (agents 0..{n_agents - 1})")
            kind[a] = KINDS.index(name)
            start[a] = first
            frame[a] = names == "honest"
    return FaultTable(kind, start, INFLATE, finder_field, frame, signed, bool((kind > 0).any()))


@jit_inline
def opposite(action: int) -> int:
    """The opposite move of the grid's codes (0 up, 1 down, 2 left, 3 right; 4 stay stays)."""
    return action ^ 1 if action < 4 else action


@jit
def corrupt_world(faults: FaultTable, episode: int, cases: bool, send: NDArray[np.bool_],
                  message: NDArray[np.float64], n_actions: int, rng: np.random.Generator
                  ) -> None:
    """Rewrite the faulty senders' messages of one world in place (send [N], message [N, F]).

    `cases`: the messages are DCBRL cases <o, a, tv, er> (else Q-entries (o, a, Q)). Compiled
    apart, and called only when `faults.active`: the paper's runs have no faults, and their
    training kernel compiles without a copy of the rewrite.
    """
    kind, start = faults.kind, faults.start
    for n in range(send.shape[0]):
        k = kind[n]
        if k == HONEST or not send[n] or episode < start[n]:
            continue
        if k == SILENT:
            send[n] = False
        elif k == RANDOM_CASES:
            message[n, 1] = float(min(int(rng.random() * n_actions), n_actions - 1))
        elif k == INVERTED:
            message[n, 1] = float(opposite(int(message[n, 1])))
        elif k == INFLATED:
            message[n, 3 if cases else 2] += faults.inflate
        if k != SILENT and faults.finder_field >= 0:  # "beta-finder": the finder it names
            f = framed(faults, n, rng) if faults.frame[n] else n
            # a liar signs only as itself: another agent's name fails verification
            message[n, faults.finder_field] = FORGED if faults.signed and f != n else f


@jit_inline
def framed(faults: FaultTable, n: int, rng: np.random.Generator) -> int:
    """The honest teammate a framing liar n names as its case's finder: uniform over the
    agents whose kind is honest (n itself when there is none)."""
    honest = 0
    for m in range(faults.kind.shape[0]):
        honest += faults.kind[m] == HONEST
    if honest == 0:
        return n
    pick = min(int(rng.random() * honest), honest - 1)
    for m in range(faults.kind.shape[0]):
        if faults.kind[m] == HONEST:
            if pick == 0:
                return m
            pick -= 1
    return n


@jit_inline
def silence_hazards(faults: FaultTable, episode: int, hazard_send: NDArray[np.bool_]) -> None:
    """A silent agent sends nothing, hazards included (hazard_send [N], cleared in place)."""
    for n in range(hazard_send.shape[0]):
        if faults.kind[n] == SILENT and episode >= faults.start[n]:
            hazard_send[n] = False
