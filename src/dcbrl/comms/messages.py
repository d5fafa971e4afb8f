"""The message kinds agents exchange and their sizes in bytes: defined here and only here.

A message's payload travels as float64 fields inside the simulator; its *size* is what it would
take on a real link with the smallest sensible encoding [ours]: an observation index as uint32,
an action as uint8, a trust value, an episode reward or a Q-value as float32, an agent's index
as uint8 (teams of at most 256 agents).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class MessageKind:
    """A message kind: its payload fields (in order) and its size on the link in bytes."""

    name: str
    fields: tuple[str, ...]
    size_bytes: int


#: DCBRL's communication action a^c: a case c = <o, a, tv, er>: 4 + 1 + 4 + 4 bytes.
CASE = MessageKind("case", ("observation", "action", "tv", "er"), 13)
#: The field a case message gains under ``sender_trust = "beta-finder"`` (SPEC 6.4 [ours]): the
#: index of the agent that first found the case (its finder; a relayed case keeps it), 1 byte.
FINDER = "finder"
#: ``"beta-finder-signed"``: the finder signs <o, a, er, f> (an Ed25519 signature, 64 bytes [lit:
#: Bernstein et al. 2012]; tv is not signed, every holder revises its own). The simulator carries
#: no signature: a finder field that would fail verification (a liar naming another agent as the
#: finder of what it sends) holds `FORGED`, and every receiver drops that message.
SIGNATURE_BYTES = 64
FORGED = -2.0


def with_finder(kind: MessageKind, signed: bool = False) -> MessageKind:
    """A case kind (`CASE` or a `vector_case`) with the finder appended as its last field, one
    byte more on the link (uint8): what "beta-finder" sends [ours]; `signed`: and the finder's
    signature, `SIGNATURE_BYTES` more ("beta-finder-signed")."""
    extra = 1 + (SIGNATURE_BYTES if signed else 0)
    return MessageKind(kind.name, (*kind.fields, FINDER), kind.size_bytes + extra)


def finder_field(kind: MessageKind) -> int:
    """The index of the finder field in a kind's payload, -1 for a kind without one."""
    return kind.fields.index(FINDER) if FINDER in kind.fields else -1


#: Q-value sharing of the baselines: the updated entry (s, a, Q(s, a)): 4 + 1 + 4 bytes.
Q_VALUE = MessageKind("q-value", ("observation", "action", "q"), 9)
#: A learned hazard (SPEC 6.3, safety "learned"): the (o, a) whose execution hit an obstacle:
#: 4 + 1 bytes. Sent to every agent (a hazard is about the map, not a target).
HAZARD = MessageKind("hazard", ("observation", "action"), 5)


def vector_case(n_features: int, exact_code: bool) -> MessageKind:
    """a^c with a vector o (SPEC 6.5, similarity retrieval): the fields <o, a, tv, er> then the
    key's D values; on the link o is its exact code (uint32: a discrete key's code determines
    its vector) or the D values as float32 (a continuous key): 4 or 4 D, + 1 + 4 + 4 bytes."""
    keys = tuple(f"key_{j}" for j in range(n_features))
    size = (4 if exact_code else 4 * n_features) + 1 + 4 + 4
    return MessageKind("case", CASE.fields + keys, size)
