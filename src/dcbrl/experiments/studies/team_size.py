"""``dcbrl study team-size``: success and cost against the number of agents N.

N agents for N in `TeamSizeStudy.sizes` (default 2, 4, 8, 16, 32, 64), each N its own scenario
(agents on the cells nearest a lander, targets round-robin) and its own experiment in
``out/nN/``; the study's table, figure and ``study.json`` aggregate success, steps to success,
messages per agent per episode and wall time per agent-step over the N.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from matplotlib import pyplot as plt
from pydantic import Field, field_validator

from dcbrl.envs.generate import scenario_toml, with_team_size
from dcbrl.envs.scenario import ScenarioError, load_scenario, parse_scenario
from dcbrl.experiments import stats
from dcbrl.experiments.config import ConfigError, ExperimentConfig
from dcbrl.experiments.report import load_results, summary_rows
from dcbrl.experiments.runner import Execution, run_experiment
from dcbrl.experiments.store import FILENAME
from dcbrl.experiments.studies.common import (
    Folder,
    StudyOutcome,
    StudyRow,
    StudySettings,
    algorithm_order,
    colors,
    distinct,
    errorbar,
    format_interval,
    markdown_table,
    save_figure,
    study_row,
    write_if_changed,
    write_study_json,
)
from dcbrl.learners import ALGORITHMS
from dcbrl.learners.params import LABELS
from dcbrl.limits import MAX_EPISODES, MAX_SEEDS

NAME = "team-size"
#: Largest team size accepted (the documented limit of 64 agents).
MAX_AGENTS = 64
#: The team-size map [ours]: 32 x 32, a crater field (seed 3, discs of radius 1 until 8 % of the
#: grid is covered), the lander at the centre, 4 targets 8 cells north, east, south and west.
LANDER = (16, 16)
TARGET_DISTANCE = 8
#: Episodes per run on the built-in map.
LANDER_EPISODES = 2000


class TeamSizeStudy(StudySettings):
    """The study's settings; `scenario` None means the built-in 32 x 32 lander map."""

    sizes: tuple[Annotated[int, Field(ge=1, le=MAX_AGENTS)], ...] = (2, 4, 8, 16, 32, 64)
    scenario: str | None = None
    seeds: Annotated[int, Field(ge=1, le=MAX_SEEDS)] = 5
    #: None: LANDER_EPISODES, or the scenario's phases summed
    episodes: Annotated[int, Field(ge=1, le=MAX_EPISODES)] | None = None
    out: Folder = Path("results/study-team-size")

    @field_validator("sizes")
    @classmethod
    def _distinct(cls, sizes: tuple[int, ...]) -> tuple[int, ...]:
        return distinct(sizes, "team size")


def lander_map(episodes: int) -> dict[str, Any]:
    """The built-in base scenario of the team-size study [ours], as a scenario mapping.

    32 x 32 with a seeded crater field (8 % of the cells, discs of radius 1), one phase of
    `episodes` episodes, 4 targets `TARGET_DISTANCE` cells north, east, south and west of the
    lander at `LANDER`, step cap 100, targets "own"; agents are added by `with_team_size`.
    """
    r, c = LANDER
    k = TARGET_DISTANCE
    return {
        "name": "lander-32",
        "description": "32 x 32 crater field (8 %), a lander at the centre, 4 targets 8 cells "
                       "away; N agents at the lander, agent i to target i mod 4",
        "width": 32, "height": 32, "max_steps": 100,
        "agents": [{"start": [r, c], "target": t}
                   for t in ([r - k, c], [r, c + k], [r + k, c], [r, c - k])],
        "phases": [{"episodes": episodes,
                    "generator": {"seed": 3, "density": 0.08, "crater_radius": 1}}],
    }


def _base(study: TeamSizeStudy) -> tuple[dict[str, Any], tuple[int, int], int | None]:
    """(base scenario mapping, lander cell, episodes per run or None for the scenario's)."""
    if study.scenario is None:
        return lander_map(study.episodes or LANDER_EPISODES), LANDER, None
    try:
        sc = load_scenario(study.scenario)
    except ScenarioError as err:
        raise ConfigError(f"scenario: {err}") from None
    start = sc.agents[0].start
    return sc.model_dump(mode="json"), (start[0], start[1]), study.episodes


def run(study: TeamSizeStudy, execution: Execution) -> StudyOutcome:
    """Run (or resume) one experiment per team size into ``out/nN``, then aggregate."""
    base, lander, episodes = _base(study)
    plans: list[tuple[Path, dict[str, Any], ExperimentConfig]] = []
    for n in study.sizes:  # validate every scenario before running any
        try:
            data = with_team_size(base, n, lander)
            data["name"] = f"{base.get('name', 'custom')}-n{n}"
            parse_scenario(data, f"team size {n}")
        except (ScenarioError, ValueError) as err:
            raise ConfigError(f"team size {n}: {err}") from None
        folder = study.out / f"n{n}"
        plans.append((folder, data, ExperimentConfig(
            name=f"study-team-size n={n}", scenario=str((folder / "scenario.toml").resolve()),
            seeds=study.seeds, episodes=episodes, out=str(folder),
            algorithms={name: {} for name in ALGORITHMS},
        )))
    outcome = StudyOutcome()
    for folder, data, config in plans:
        folder.mkdir(parents=True, exist_ok=True)
        write_if_changed(folder / "scenario.toml", scenario_toml(data))
        outcome.experiments.append(run_experiment(config, folder, execution))
    outcome.written = outputs(study.out, study.sizes)
    return outcome


@dataclass(frozen=True)
class _SizeRow:
    """One (N, algorithm): intervals over seeds of the study's metrics, and its study.json row."""

    n: int
    algorithm: str
    seeds: int
    metrics: dict[str, stats.Interval]
    json_row: StudyRow
    episodes: list[int]
    scenario: str


def _rows(out: Path, sizes: Sequence[int]) -> list[_SizeRow]:
    rows = []
    for n in sizes:
        res = load_results(out / f"n{n}" / FILENAME)
        for row in summary_rows(res):
            g = row.group
            wall = {r.seed: r.wall_seconds for r in res.group_runs(g)}
            per_step = [wall[r.seed] / max(float(np.sum(r.arrays["steps"])), 1.0)
                        for r in g.runs]
            per_agent = [float(np.mean(r.arrays["messages"])) / n for r in g.runs]
            steps = [stats.steps_to_success(r.arrays["steps"], r.arrays["success"]) / n
                     for r in g.runs]
            rows.append(_SizeRow(
                n, g.algorithm, row.seeds,
                {"success": row.metrics["success"],
                 "steps_total": row.metrics["steps_to_success"],
                 "steps_agent": stats.bootstrap_mean(steps),
                 "messages_agent": stats.bootstrap_mean(per_agent),
                 "wall_us": stats.bootstrap_mean([1e6 * w for w in per_step]),
                 "wall_run": stats.bootstrap_mean(list(wall.values()))},
                study_row(res, g, {"agents": n}, n),
                sorted({r.n_episodes for r in res.runs}), res.scenario_name,
            ))
    return rows


def outputs(out: Path, sizes: Sequence[int]) -> list[Path]:
    """``team-size.png``/``.svg``, ``study.md`` and ``study.json`` from the stores ``out/nN``."""
    rows = _rows(out, sizes)
    algos = algorithm_order([r.algorithm for r in rows])
    panels = [("success", 100.0, "success rate (%)", "(a) success rate"),
              ("steps_agent", 1.0, "steps per agent", "(b) steps to success per agent"),
              ("messages_agent", 1.0, "messages per agent per episode", "(c) messages"),
              ("wall_us", 1.0, "µs per agent-step", "(d) wall time per agent-step")]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.4), layout="constrained")
    for algo, color in zip(algos, colors(len(algos)), strict=True):
        mine = sorted((r for r in rows if r.algorithm == algo), key=lambda r: r.n)
        for ax, (key, scale, _, _) in zip(axes, panels, strict=True):
            errorbar(ax, [r.n for r in mine], [r.metrics[key] for r in mine], scale,
                     color=color, label=LABELS.get(algo, algo))
    for ax, (key, _, ylabel, title) in zip(axes, panels, strict=True):
        ax.set_xscale("log", base=2)
        ax.set_xticks(list(sizes), [str(n) for n in sizes])
        ax.set_xlabel("agents N")
        ax.set_ylabel(ylabel)
        ax.set_title(title)
        ax.grid(True, alpha=0.3)
        if key == "success":
            ax.set_ylim(0, 105)
    axes[0].legend(fontsize=8)
    n_seeds = sorted({r.seeds for r in rows})
    fig.suptitle(f"Team-size study ({rows[0].scenario.rsplit('-n', 1)[0]}): mean over "
                 f"{'/'.join(map(str, n_seeds))} seeds, 95 % percentile bootstrap intervals",
                 fontsize=9)
    written = save_figure(fig, out, "team-size")

    lines = [
        "# Team-size study",
        "",
        "One experiment per team size N (folders `nN/`, each with its own store, report and "
        "`scenario.toml`): N agents on the cells nearest the lander, agent i aiming at target "
        "i mod K. Every number is computed from the stores. Success = successful episodes / all "
        "episodes. Steps to success = total steps of the successful episodes (sum over agents), "
        "shown also divided by N. Messages per agent per episode = messages / episode / N. Wall "
        "time per agent-step = `runs.wall_seconds` (the job's wall time divided by its seeds, "
        "run one after another in one process) / the run's total agent-steps (sum of "
        "`episodes.steps`). All: mean "
        f"over seeds, {int(100 * stats.LEVEL)} % percentile bootstrap interval over seeds.",
        "",
        f"Episodes per run: {', '.join(str(e) for e in rows[0].episodes)}.",
        "",
    ]
    body = []
    for algo in algos:
        for r in sorted((r for r in rows if r.algorithm == algo), key=lambda r: r.n):
            m = r.metrics
            body.append([
                LABELS.get(algo, algo), str(r.n), str(r.seeds),
                format_interval(m["success"], scale=100, digits=2, unit=" %"),
                format_interval(m["steps_total"]), format_interval(m["steps_agent"]),
                format_interval(m["messages_agent"], digits=2),
                format_interval(m["wall_us"], digits=2), format_interval(m["wall_run"]),
            ])
    lines += markdown_table(["algorithm", "N", "seeds", "success [95 % CI]",
                             "steps to success (total)", "steps to success / agent",
                             "messages / agent / episode", "µs / agent-step", "wall s / run"],
                            body)
    lines += ["", f"![team size]({written[0].name})", ""]
    md = out / "study.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    ordered = sorted(rows, key=lambda r: (algos.index(r.algorithm), r.n))
    return [*written, md, write_study_json(out, NAME, [r.json_row for r in ordered])]
