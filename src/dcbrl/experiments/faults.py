"""The ``[[faults]]`` tables of an experiment file (SPEC 6.4): which agents lie, how, from when.

    [[faults]]
    agents = [0, 3]        # agent indices of the scenario
    kind = "inverted"      # silent | random-cases | inverted | inflated
    start = 500            # first faulty episode (a sleeper is honest before); default 0
    finder = "self"        # under the beta-finder defences, the finder its cases name:
                           # self (default) | honest (a random honest teammate: framing)

The faults are part of the experiment's identity (its hash and run ids) when there are any, so an
experiment without faults keeps the identity it had (and a table's ``finder`` only when it is not
"self", so a table without one keeps its identity too). The kernel's side is `dcbrl.comms.faults`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import TYPE_CHECKING, Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import BaseModel, ConfigDict, Field

from dcbrl.limits import MAX_EPISODES

if TYPE_CHECKING:  # (the kernels' types: not imported by the report, which reads this module)
    from dcbrl.learners.base import TeamState

FaultKind = Literal["silent", "random-cases", "inverted", "inflated"]
#: (agents, kind, start), with the finder named as a fourth element when it is not "self"
Triple = tuple[tuple[int, ...], str, int] | tuple[tuple[int, ...], str, int, str]


class FaultSpec(BaseModel):
    """One ``[[faults]]`` table: the agents, the kind of lie, and the first faulty episode."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True)

    agents: Annotated[list[Annotated[int, Field(ge=0)]], Field(min_length=1)] = Field(
        description="indices of the faulty agents in the scenario's [[agents]] (from 0)"
    )
    kind: FaultKind = Field(description="what the agent sends instead of the truth [SPEC 6.4]")
    start: Annotated[int, Field(ge=0, le=MAX_EPISODES)] = Field(
        0, description="first faulty episode; honest before it (a sleeper) [SPEC 6.4]"
    )
    finder: Literal["self", "honest"] = Field(
        "self", description="under the beta-finder defences, the finder the liar's cases name: "
        "itself, or a uniform random honest teammate (framing) [ours]"
    )


def check_faults(faults: Sequence[FaultSpec], n_agents: int) -> None:
    """Agent indices within the scenario's team, each agent faulty at most once (ValueError)."""
    seen: set[int] = set()
    for i, f in enumerate(faults):
        for a in f.agents:
            if a >= n_agents:
                raise ValueError(f"table {i + 1}: agent {a} is not in the scenario "
                                 f"(agents 0..{n_agents - 1})")
            if a in seen:
                raise ValueError(f"table {i + 1}: agent {a} is named by two fault tables")
            seen.add(a)


def fault_triples(faults: Sequence[FaultSpec]) -> tuple[Triple, ...]:
    """The plain (agents, kind, start[, finder]) tuples that travel in a job and
    `train(faults=...)` (`dcbrl.comms.faults.Fault`; the finder only when not "self")."""
    return tuple((tuple(f.agents), f.kind, f.start) if f.finder == "self"
                 else (tuple(f.agents), f.kind, f.start, f.finder) for f in faults)


def describe_faults(faults: Sequence[Sequence[Any]]) -> str:
    """One line for a report: which agents were faulty and how ("none" without faults)."""
    if not faults:
        return "none"
    framing = " naming an honest teammate as finder"
    return "; ".join(f"agents {list(f[0])} {f[1]}" + (f" from episode {f[2]}" if f[2] else "")
                     + (framing if tuple(f[3:]) == ("honest",) else "") for f in faults)


def fault_lines(config_json: str | None) -> list[str]:
    """The report's "Faults" section from the stored experiment identity (none: no lines)."""
    try:
        faults = json.loads(config_json or "{}").get("faults")
    except (ValueError, AttributeError):
        return []
    if not isinstance(faults, list) or not faults:
        return []
    try:
        triples = [(list(f[0]), str(f[1]), int(f[2]), *(str(x) for x in f[3:4]))
                   for f in faults if 3 <= len(f) <= 4]
    except (TypeError, ValueError, KeyError):
        return []
    return ["", "### Faults (SPEC 6.4)", "", f"- {describe_faults(triples)}"]


#: The columns of a run's sender table (`sender_table`, the store's `senders` table), in order.
SENDER_COLUMNS = ("receiver", "sender", "trust_up", "trust_down", "distrusted_at", "cases")


def sender_table(team: TeamState, world: int) -> dict[str, NDArray[np.generic]]:
    """World `world`'s final per-(receiver, sender) reputation (SPEC 6.4), one entry per pair.

    trust_up / trust_down: the beta counts r_s, s_s; distrusted_at: the first episode at whose
    end the receiver held the sender below ``sender_trust_min`` (by the run's rule, by the mean
    under "none"), -1 never; cases: the receiver's final CB cases merged from the sender, and on
    the diagonal (sender = receiver) its own (RETAIN). Kept under every defence, so a stored run
    answers "who distrusted whom, and when" without its team (the study's metrics).
    """
    t = team.trust
    n = int(t.up.shape[1])
    receiver, sender = (a.ravel() for a in np.meshgrid(np.arange(n), np.arange(n),
                                                       indexing="ij"))
    present = team.cases.cb.present[world]  # [N, O]; O = 0 for the baselines
    origin = t.origin[world].astype(np.int64)
    own = np.where(origin < 0, np.arange(n)[:, None], origin)  # OWN -> the receiver itself
    cases = np.zeros((n, n), np.int64)
    if present.shape != own.shape:  # no slot case base (similarity retrieval): no CB count
        present = np.zeros(own.shape, bool)
    r_idx = np.broadcast_to(np.arange(n)[:, None], own.shape)
    np.add.at(cases, (r_idx[present], own[present]), 1)
    return {"receiver": receiver.astype(np.int64), "sender": sender.astype(np.int64),
            "trust_up": t.up[world].ravel().astype(np.float64),
            "trust_down": t.down[world].ravel().astype(np.float64),
            "distrusted_at": t.distrusted_at[world].ravel().astype(np.int64),
            "cases": cases.ravel()}
