"""The ``[[faults]]`` tables of an experiment file (SPEC 6.4): which agents lie, how, from when.

    [[faults]]
    agents = [0, 3]        # agent indices of the scenario
    kind = "inverted"      # silent | random-cases | inverted | inflated
    start = 500            # first faulty episode (a sleeper is honest before); default 0

The faults are part of the experiment's identity (its hash and run ids) when there are any, so an
experiment without faults keeps the identity it had. The kernel's side is `dcbrl.comms.faults`.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from typing import Annotated, Literal

from pydantic import BaseModel, ConfigDict, Field

from dcbrl.limits import MAX_EPISODES

FaultKind = Literal["silent", "random-cases", "inverted", "inflated"]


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


def fault_triples(faults: Sequence[FaultSpec]) -> tuple[tuple[tuple[int, ...], str, int], ...]:
    """The plain (agents, kind, start) triples that travel in a job and `train(faults=...)`."""
    return tuple((tuple(f.agents), f.kind, f.start) for f in faults)


def describe_faults(faults: Sequence[tuple[Sequence[int], str, int]]) -> str:
    """One line for a report: which agents were faulty and how ("none" without faults)."""
    if not faults:
        return "none"
    return "; ".join(f"agents {list(a)} {kind}" + (f" from episode {start}" if start else "")
                     for a, kind, start in faults)


def fault_lines(config_json: str | None) -> list[str]:
    """The report's "Faults" section from the stored experiment identity (none: no lines)."""
    try:
        faults = json.loads(config_json or "{}").get("faults")
    except (ValueError, AttributeError):
        return []
    if not isinstance(faults, list) or not faults:
        return []
    try:
        triples = [(list(a), str(k), int(s)) for a, k, s in faults]
    except (TypeError, ValueError):
        return []
    return ["", "### Faults (SPEC 6.4)", "", f"- {describe_faults(triples)}"]
