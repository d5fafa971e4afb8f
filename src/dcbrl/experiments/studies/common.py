"""What every study shares: its settings' base, its typed outcome, the rows of ``study.json``,
tables and error bars.

Markdown tables, interval formatting, colours and figure saving are the report's and the
figures' own functions (`report.markdown_table`, `report.format_interval`, `plots.colors`,
`plots.save_figure`), re-exported here, not copied.
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Self, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from dcbrl.experiments import stats
from dcbrl.experiments.config import ConfigError, ExperimentConfig
from dcbrl.experiments.plots import GroupData, colors, save_figure
from dcbrl.experiments.report import Results, format_interval, markdown_table
from dcbrl.experiments.runner import Outcome
from dcbrl.experiments.store import evaluation_rates
from dcbrl.learners import make_params
from dcbrl.learners.params import LABELS
from dcbrl.limits import describe
from dcbrl.results import Scalar

__all__ = ["Folder", "StudyOutcome", "StudyRow", "StudySettings", "algorithm_order",
           "check_params", "colors", "distinct", "errorbar", "format_interval", "greedy_success",
           "markdown_table", "one_of", "save_figure", "study_row", "write_if_changed",
           "write_study_json"]

T = TypeVar("T")

#: An output folder: a Path, or text taken as one.
Folder = Annotated[Path, Field(strict=False)]


class StudySettings(BaseModel):
    """A study's settings, validated as the package's other models are (frozen, unknown names
    refused, strict types, finite numbers); `parse` reports a bad value as a ConfigError."""

    model_config = ConfigDict(extra="forbid", frozen=True, strict=True, allow_inf_nan=False)

    @classmethod
    def parse(cls, values: Mapping[str, Any]) -> Self:
        """The settings from `values` (the command line's options); a bad one raises ConfigError
        naming it, one line per problem (`dcbrl.limits.describe`)."""
        try:
            return cls.model_validate(dict(values))
        except ValidationError as err:
            raise ConfigError(describe(err, unknown="unknown setting")) from None


def distinct(values: tuple[T, ...], what: str = "value") -> tuple[T, ...]:
    """`values` when there is at least one and none repeats (for a field validator)."""
    if not values:
        raise ValueError(f"give at least one {what}")
    if len(set(values)) != len(values):
        raise ValueError(f"a {what} is repeated ({', '.join(map(str, values))})")
    return values


def one_of(values: tuple[str, ...], known: Sequence[str], noun: str = "",
           repeats: bool = False) -> tuple[str, ...]:
    """`values` when there is at least one, each is `known` and (unless `repeats`) none is
    repeated (for a field validator); `noun` names a value in the message."""
    if not values:
        raise ValueError(f"give at least one of {', '.join(known)}")
    if not repeats and len(set(values)) != len(values):
        raise ValueError(f"a value is repeated ({', '.join(values)})")
    for name in values:
        if name not in known:
            raise ValueError(f"unknown {noun}{' ' if noun else ''}{name!r} "
                             f"(known: {', '.join(known)})")
    return values


def check_params(cells: Iterable[tuple[str, ExperimentConfig]]) -> None:
    """Every (label, config) cell's learner parameters checked before anything is written or
    trained: ConfigError naming the cell and the algorithm."""
    for label, config in cells:
        for algorithm, values in config.algorithms.items():
            try:
                make_params(algorithm, values)
            except ValidationError as err:
                raise ConfigError(describe(err, f"{label}, {algorithm}: ",
                                           "unknown parameter")) from None


def write_if_changed(path: Path, text: str) -> None:
    """Write a study's own generated file (a scenario TOML) unless it already holds `text`, so
    that a resumed study leaves it untouched."""
    path.parent.mkdir(parents=True, exist_ok=True)
    if not path.is_file() or path.read_text(encoding="utf-8") != text:
        path.write_text(text, encoding="utf-8")


@dataclass
class StudyOutcome:
    """A study's experiments (one `Outcome` each) and the study's own files."""

    experiments: list[Outcome] = field(default_factory=list)
    written: list[Path] = field(default_factory=list)

    @property
    def failed(self) -> bool:
        return any(o.summary.failures for o in self.experiments)


@dataclass(frozen=True)
class StudyRow:
    """One row of ``study.json``: one (variant, algorithm, axis value), summarised over seeds.

    `success` and `greedy_success` are means over seeds (fractions), `success_ci` the 95 %
    bootstrap interval of `success`, `success_last` the training success over the last quarter
    of the episodes (`stats.LAST_FRACTION`); `greedy_success` and `hits_per_episode` are None
    when the store has no greedy evaluations (table `evaluations`) or hit counts. `extra` holds
    a study's own keys (e.g. the variant's name).
    """

    variant: dict[str, Scalar]
    algorithm: str
    axis: dict[str, Scalar]
    success: float
    success_ci: tuple[float, float]
    greedy_success: float | None
    hits_per_episode: float | None
    messages_per_agent_episode: float
    seconds_per_agent_step: float
    seeds: int
    success_last: float = float("nan")
    extra: dict[str, Scalar] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        out: dict[str, Any] = {**self.extra, "variant": self.variant,
                               "algorithm": self.algorithm, **self.axis}
        out |= {
            "success": _finite(self.success), "success_last": _finite(self.success_last),
            "greedy_success": self.greedy_success,
            "success_ci": [_finite(self.success_ci[0]), _finite(self.success_ci[1])],
            "hits_per_episode": self.hits_per_episode,
            "messages_per_agent_episode": _finite(self.messages_per_agent_episode),
            "seconds_per_agent_step": _finite(self.seconds_per_agent_step),
            "seeds": self.seeds,
        }
        return out


def _finite(x: float) -> float | None:
    return x if math.isfinite(x) else None


def greedy_success(store: Path, run_ids: Sequence[str]) -> float | None:
    """Mean over the runs of their greedy success rate, from the store's `evaluations` table
    (SPEC 6.1; columns run_id, episode, phase, success, ...); None when the store has none.
    Read through `store.evaluation_rates`, for stores read without `load_results`;
    `study_row` takes the same numbers from the loaded runs."""
    rates = evaluation_rates(store, run_ids)
    return float(np.mean(rates)) if rates else None


def _mean_of(values: Sequence[float]) -> float | None:
    finite = [v for v in values if math.isfinite(v)]
    return float(np.mean(finite)) if finite else None


def study_row(res: Results, g: GroupData, axis: dict[str, Scalar], n_agents: int, *,
              variant: dict[str, Scalar] | None = None,
              extra: dict[str, Scalar] | None = None) -> StudyRow:
    """The `StudyRow` of group `g` of the store `res`; `axis` keys are left out of `variant`
    (default: the group's swept values; a study whose variants are separate experiments gives
    its own). Greedy success and hits per episode come from the loaded runs when they hold
    them (`RunData.metrics`)."""
    runs = {r.seed: r for r in res.group_runs(g)}
    metrics = [r.metrics(res.n_phases) for r in g.runs]
    per_step = [runs[r.seed].wall_seconds / max(float(np.sum(r.arrays["steps"])), 1.0)
                for r in g.runs]
    per_agent = [float(np.mean(r.arrays["messages"])) / n_agents for r in g.runs]
    success = g.success_interval()
    axis_keys = {f"channel.{k}" for k in axis} | set(axis)
    own = dict(g.variant) if variant is None else dict(variant)
    return StudyRow(
        variant={k: v for k, v in own.items() if k not in axis_keys},
        algorithm=g.algorithm, axis=axis,
        success=success.mean, success_ci=(success.low, success.high),
        greedy_success=_mean_of([m.get("greedy_success", math.nan) for m in metrics]),
        hits_per_episode=_mean_of([m.get("hits_per_episode", math.nan) for m in metrics]),
        messages_per_agent_episode=float(np.mean(per_agent)),
        seconds_per_agent_step=float(np.mean(per_step)),
        seeds=len(g.runs),
        success_last=float(np.mean([m["success_last"] for m in metrics])),
        extra=dict(extra or {}),
    )


def write_study_json(out: Path, name: str, rows: Sequence[StudyRow]) -> Path:
    """``study.json``: ``{"study": name, "rows": [...]}`` (strict JSON: no NaN)."""
    path = out / "study.json"
    text = json.dumps({"study": name, "rows": [r.to_json() for r in rows]}, indent=1,
                      allow_nan=False)
    path.write_text(text + "\n", encoding="utf-8")
    return path


def errorbar(ax: Any, x: Sequence[float], ivs: Sequence[stats.Interval], scale: float,
             **kw: Any) -> None:
    """Means with their intervals as error bars (scaled, e.g. 100 for %)."""
    m = np.array([scale * iv.mean for iv in ivs])
    lo = np.array([scale * (iv.mean - iv.low) for iv in ivs])
    hi = np.array([scale * (iv.high - iv.mean) for iv in ivs])
    ax.errorbar(np.asarray(x, dtype=float), m, yerr=np.nan_to_num(np.vstack([lo, hi])),
                marker="o", capsize=3, **kw)


def algorithm_order(names: Sequence[str]) -> list[str]:
    """The algorithms in the paper's order (DCBRL, MA-QL, MA-LQL, MA-HQL), others after."""
    order = list(LABELS)
    return sorted(dict.fromkeys(names), key=lambda a: (order.index(a) if a in order else 99, a))
