"""The channel's settings, as scenarios and experiments write them (``[channel]``): a pydantic
model apart from the channel's kernels (`dcbrl.comms.channel`), so that reading a scenario
imports no numba code."""

from __future__ import annotations

from typing import Any

from pydantic import BaseModel, ConfigDict, Field, model_validator

from dcbrl.limits import check_channel


class ChannelConfig(BaseModel):
    """Channel faults [ours, SPEC section 2]; the paper's experiment uses none of them."""

    model_config = ConfigDict(extra="forbid", frozen=True)

    delay: int = Field(0, ge=0, description="steps between sending and delivery [ours]")
    drop: float = Field(0.0, ge=0.0, le=1.0, description="probability a receiver misses it [ours]")
    range: int | None = Field(None, ge=0, description="max Manhattan distance in cells [ours]")


def strict_channel(sweep: bool = False, unknown: str = "unknown key") -> Any:
    """A "before" model validator checking the raw ``channel`` table with
    `dcbrl.limits.check_channel`: the one definition the scenarios and experiments attach."""

    def check(cls: type[BaseModel], data: Any) -> Any:
        if isinstance(data, dict):
            check_channel(data.get("channel"), sweep=sweep, unknown=unknown)
        return data

    return model_validator(mode="before")(classmethod(check))  # type: ignore[arg-type]
