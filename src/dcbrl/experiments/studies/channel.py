"""``dcbrl study channel``: the four algorithms under channel faults, delay x drop.

One experiment whose ``[channel]`` sweeps ``delay`` x ``drop`` as a full grid (default
{0, 1, 2, 5, 10} x {0, 0.1, 0.3, 0.5}, 20 variants per algorithm). A full grid rather than two
one-dimensional sweeps: the two slices the figure shows (success against delay without loss,
against loss without delay) are part of it, the table adds every combination (does loss hurt
more when messages are also late?), and on the small paper preset the 2.5 x cost is affordable.
``study.md`` gives success, messages and bytes per successful episode for every (algorithm,
delay, drop); ``study.json`` one row per (algorithm, delay, drop).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

from matplotlib import pyplot as plt
from pydantic import Field, field_validator

from dcbrl.experiments import stats
from dcbrl.experiments.config import ConfigError, ExperimentConfig
from dcbrl.experiments.plots import GroupData
from dcbrl.experiments.report import Results, SummaryRow, load_results, summary_rows
from dcbrl.experiments.runner import Execution, run_experiment
from dcbrl.experiments.store import FILENAME
from dcbrl.experiments.studies.common import (
    Folder,
    StudyOutcome,
    StudySettings,
    algorithm_order,
    colors,
    distinct,
    errorbar,
    format_interval,
    markdown_table,
    save_figure,
    study_row,
    write_study_json,
)
from dcbrl.learners import ALGORITHMS
from dcbrl.learners.params import LABELS
from dcbrl.limits import MAX_DELAY, MAX_EPISODES, MAX_SEEDS

NAME = "channel"


class ChannelStudy(StudySettings):
    """The study's settings: scenario (preset or TOML), seeds per variant, the grid's axes."""

    scenario: str = "paper"
    seeds: Annotated[int, Field(ge=1, le=MAX_SEEDS)] = 10
    #: None: the scenario's phases summed
    episodes: Annotated[int, Field(ge=1, le=MAX_EPISODES)] | None = None
    delays: tuple[Annotated[int, Field(ge=0, le=MAX_DELAY)], ...] = (0, 1, 2, 5, 10)
    drops: tuple[Annotated[float, Field(ge=0.0, le=1.0)], ...] = (0.0, 0.1, 0.3, 0.5)
    out: Folder = Path("results/study-channel")

    @field_validator("delays", "drops")
    @classmethod
    def _distinct(cls, values: tuple[float, ...]) -> tuple[float, ...]:
        return distinct(values)


def run(study: ChannelStudy, execution: Execution) -> StudyOutcome:
    """Run (or resume) the channel study into ``study.out``, then write its figure and tables."""
    config = ExperimentConfig(
        name="study-channel", scenario=study.scenario, seeds=study.seeds,
        episodes=study.episodes, out=str(study.out),
        channel={"delay": list(study.delays), "drop": list(study.drops)},
        algorithms={name: {} for name in ALGORITHMS},
    )
    outcome = run_experiment(config, study.out, execution)
    return StudyOutcome([outcome], outputs(study.out))


@dataclass(frozen=True)
class _Cell:
    """One (algorithm, delay, drop) of the channel grid, summarised over seeds."""

    algorithm: str
    delay: float
    drop: float
    row: SummaryRow
    group: GroupData


def _cells(res: Results) -> list[_Cell]:
    cells = []
    for row in summary_rows(res):
        v = row.group.variant
        delay, drop = v.get("channel.delay"), v.get("channel.drop")
        if not isinstance(delay, int | float) or not isinstance(drop, int | float):
            raise ConfigError(f"{res.path}: not a channel study store (runs lack a "
                              "channel.delay x channel.drop variant)")
        cells.append(_Cell(row.algorithm, float(delay), float(drop), row, row.group))
    return cells


def _pct(iv: stats.Interval, digits: int) -> str:
    return format_interval(iv, scale=100, digits=digits, unit=" %")


def outputs(out: Path) -> list[Path]:
    """``channel.png``/``.svg``, ``study.md`` and ``study.json`` of a channel study folder."""
    res = load_results(out / FILENAME)
    cells = _cells(res)
    algos = algorithm_order([c.algorithm for c in cells])
    delays = sorted({c.delay for c in cells})
    drops = sorted({c.drop for c in cells})
    by_key = {(c.algorithm, c.delay, c.drop): c for c in cells}
    base_drop, base_delay = drops[0], delays[0]

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), layout="constrained")
    for algo, color in zip(algos, colors(len(algos)), strict=True):
        label = LABELS.get(algo, algo)
        xs = [d for d in delays if (algo, d, base_drop) in by_key]
        errorbar(axes[0], xs, [by_key[(algo, d, base_drop)].row.metrics["success"]
                               for d in xs], 100, color=color, label=label)
        xs = [p for p in drops if (algo, base_delay, p) in by_key]
        errorbar(axes[1], xs, [by_key[(algo, base_delay, p)].row.metrics["success"]
                               for p in xs], 100, color=color, label=label)
    axes[0].set_xlabel("channel delay (steps)")
    axes[0].set_title(f"(a) success vs delay, drop = {base_drop:g}")
    axes[1].set_xlabel("channel drop probability")
    axes[1].set_title(f"(b) success vs drop, delay = {base_delay:g}")
    for ax in axes:
        ax.set_ylabel("success rate (%)")
        ax.set_ylim(0, 105)
        ax.grid(True, alpha=0.3)
    axes[0].legend(fontsize=8, loc="lower left")
    n_seeds = sorted({c.row.seeds for c in cells})
    fig.suptitle(f"Channel study, scenario {res.scenario_name}: success rate over all episodes, "
                 f"mean over {'/'.join(map(str, n_seeds))} seeds, 95 % percentile bootstrap "
                 f"interval ({stats.RESAMPLES} resamples)", fontsize=9)
    written = save_figure(fig, out, "channel")

    episodes = sorted({r.n_episodes for r in res.runs})
    lines = [
        f"# Channel study: scenario `{res.scenario_name}`",
        "",
        f"Made from `{FILENAME}`: {len(res.runs)} finished runs, {len(algos)} algorithms x "
        f"{len(delays)} delays x {len(drops)} drops (a full grid), "
        f"episodes per run: {', '.join(map(str, episodes))}. Every number is computed from "
        "the store. Success = successful episodes / all episodes, per seed, then mean over "
        f"seeds with a {int(100 * stats.LEVEL)} % percentile bootstrap interval over seeds. "
        "Messages and bytes per successful episode: mean over the successful episodes of each "
        "seed (a broadcast counts once), then over seeds. Delay in steps; drop = probability "
        "that a receiver misses a message; other channel fields as the scenario's default.",
        "",
        "## Success rate against delay (rows) and drop (columns)",
        "",
    ]
    for algo in algos:
        lines += [f"### {LABELS.get(algo, algo)}", ""]
        body = []
        for d in delays:
            row_cells = [by_key.get((algo, d, p)) for p in drops]
            body.append([f"{d:g}"] + [_pct(c.row.metrics["success"], 1) if c else "n/a"
                                      for c in row_cells])
        lines += markdown_table(["delay \\ drop", *(f"{p:g}" for p in drops)], body)
        lines.append("")
    lines += ["## Every variant", ""]
    body = []
    for algo in algos:
        for d in delays:
            for p in drops:
                c = by_key.get((algo, d, p))
                if c is None:
                    continue
                m = c.row.metrics
                body.append([
                    LABELS.get(algo, algo), f"{d:g}", f"{p:g}", str(c.row.seeds),
                    _pct(m["success"], 2),
                    format_interval(m["messages_per_episode"], digits=1),
                    format_interval(m["messages_per_success"], digits=1),
                    format_interval(m["bytes_per_success"], digits=0),
                ])
    lines += markdown_table(["algorithm", "delay", "drop", "seeds", "success [95 % CI]",
                             "messages / episode", "messages / successful ep.",
                             "bytes / successful ep."], body)
    channels = sorted({json.dumps(r.channel, sort_keys=True) for r in res.runs})
    lines += ["", f"Channel configs stored: {len(channels)}.", "",
              f"![channel]({written[0].name})", ""]
    md = out / "study.md"
    md.write_text("\n".join(lines), encoding="utf-8")

    n_agents = len(res.scenario.get("agents") or []) or 1
    rows = []
    for key in sorted(by_key, key=lambda k: (algos.index(k[0]), k[1], k[2])):
        v = by_key[key].group.variant
        axis = {"delay": v["channel.delay"], "drop": v["channel.drop"]}
        rows.append(study_row(res, by_key[key].group, axis, n_agents))
    return [*written, md, write_study_json(out, NAME, rows)]
