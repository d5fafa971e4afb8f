"""``dcbrl study transfer``: does a trained team carry to unseen maps (SPEC 6.5)?

Maps of one generator family: the team-size study's 32 x 32 lander map (`team_size.lander_map`,
N agents at the lander, 4 targets 8 cells away) with craters of other generator seeds. Each
(algorithm, observation) trains one team per seed on the training maps (one phase per map,
`train_episodes` each), then plays `episodes` episodes on each unseen map twice: ``"carried"``
(`train(..., init=trained)`: the case bases, Q-tables and, for MA-LQL, temperatures of the
trained team start every world) and ``"scratch"`` (empty tables). Training success is the mean
over those first episodes; greedy success is one greedy episode per world on the map (SPEC
6.1: the learner's own action choice on a greedy copy, `integration.driver.acting_copy`, ties
among maximal Q drawn from each seed's "evaluation" stream), before
(``greedy_success_start``) and after (``greedy_success``) those episodes. Means and 95 %
bootstrap intervals are over seeds, each seed's value averaged over the unseen maps.

The study calls `train` directly (no results store): it does not resume, and a rerun
recomputes every cell. Writes ``study.json`` (``{"study": "transfer", "rows": [...]}``, the
rows of `common.StudyRow` with axis keys ``observation`` and ``init``, plus
``greedy_success_start`` and ``cb_size``), ``study.md`` and ``transfer.png``/``.svg``.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any

import numpy as np
from matplotlib import pyplot as plt
from pydantic import Field, field_validator, model_validator

from dcbrl.envs.generate import with_team_size
from dcbrl.envs.grid import GridWorlds
from dcbrl.envs.scenario import Scenario, ScenarioError, parse_scenario
from dcbrl.experiments import stats
from dcbrl.experiments.config import ConfigError
from dcbrl.experiments.loop import train
from dcbrl.experiments.studies.common import (
    Folder,
    StudyOutcome,
    StudyRow,
    StudySettings,
    algorithm_order,
    colors,
    distinct,
    format_interval,
    markdown_table,
    one_of,
    save_figure,
)
from dcbrl.experiments.studies.team_size import LANDER, MAX_AGENTS, lander_map
from dcbrl.integration.driver import acting_copy
from dcbrl.learners import ALGORITHMS, Learner, make_learner, make_params
from dcbrl.learners.params import LABELS
from dcbrl.streams import world_generators

NAME = "transfer"
OBSERVATIONS = ("cell", "features")
INITS = ("carried", "scratch")
#: The crater generator of the family [ours]: the lander-32 map's density and crater radius.
DENSITY, CRATER_RADIUS = 0.08, 1


class TransferStudy(StudySettings):
    """The study's settings: generator seeds of the training and the unseen maps, episodes."""

    train_maps: tuple[Annotated[int, Field(ge=0)], ...] = (11, 12, 13, 14)
    test_maps: tuple[Annotated[int, Field(ge=0)], ...] = (101, 102, 103)
    train_episodes: Annotated[int, Field(ge=1)] = 500  # per training map
    episodes: Annotated[int, Field(ge=1)] = 200  # on each unseen map
    seeds: Annotated[int, Field(ge=1)] = 5
    agents: Annotated[int, Field(ge=1, le=MAX_AGENTS)] = 8
    algorithms: tuple[str, ...] = tuple(ALGORITHMS)
    observations: tuple[str, ...] = OBSERVATIONS
    out: Folder = Path("results/study-transfer")

    @field_validator("train_maps", "test_maps")
    @classmethod
    def _distinct(cls, maps: tuple[int, ...]) -> tuple[int, ...]:
        return distinct(maps, "generator seed")

    @field_validator("algorithms")
    @classmethod
    def _algorithms(cls, algorithms: tuple[str, ...]) -> tuple[str, ...]:
        return one_of(algorithms, tuple(ALGORITHMS), repeats=True)

    @field_validator("observations")
    @classmethod
    def _observations(cls, observations: tuple[str, ...]) -> tuple[str, ...]:
        return one_of(observations, OBSERVATIONS, repeats=True)

    @model_validator(mode="after")
    def _unseen(self) -> TransferStudy:
        """No test map is also a training map."""
        seen = set(self.train_maps) & set(self.test_maps)
        if seen:
            raise ValueError(f"test_maps: {sorted(seen)} are also training maps (not unseen)")
        return self


def family_map(maps: Sequence[int], episodes: int, agents: int, observation: str) -> Scenario:
    """The lander map with one phase of `episodes` episodes per crater generator seed."""
    data = with_team_size(lander_map(episodes), agents, LANDER)
    data["name"] = f"lander-32-craters-{'-'.join(str(s) for s in maps)}"
    data["phases"] = [{"episodes": episodes, "generator": {
        "seed": s, "density": DENSITY, "crater_radius": CRATER_RADIUS}} for s in maps]
    data["options"] = {"observation": observation}
    try:
        return parse_scenario(data, f"crater map(s) {list(maps)}")
    except ScenarioError as err:
        raise ConfigError(f"generator seed(s) {list(maps)}: {err}") from None


def greedy_play(scenario: Scenario, learner: Learner, seeds: Sequence[int], episode: int = 0
                ) -> np.ndarray:
    """[B] success of one greedy episode per world (SPEC 6.1), each world's seed given: the
    learner's own action choice on a greedy copy (`acting_copy`: cases, then maximal Q with
    ties drawn from the seed's "evaluation" stream; the safety mask as in training). The
    learner is not changed."""
    n_worlds = len(seeds)
    player = acting_copy(learner, True, world_generators(seeds, "evaluation"))
    worlds = GridWorlds(scenario, n_worlds)
    worlds.reset()
    worlds.episode[:] = episode
    obs = worlds.observe()
    live = np.ones(n_worlds, dtype=bool)
    success = np.zeros(n_worlds, dtype=bool)
    while live.any():
        acting = live[:, None] & ~worlds.at_target
        res = worlds.step(player.act(obs, acting, worlds.sensed_mask()), live)
        success |= res.success & live
        live &= ~res.ended
        obs = res.next_obs
    return success


@dataclass
class _Cell:
    """One (algorithm, observation, init): per-seed values averaged over the unseen maps."""

    success: list[np.ndarray] = field(default_factory=list)  # [seeds] per map
    greedy: list[np.ndarray] = field(default_factory=list)
    greedy_start: list[np.ndarray] = field(default_factory=list)
    cb_size: list[np.ndarray] = field(default_factory=list)
    messages: list[float] = field(default_factory=list)
    seconds_per_agent_step: list[float] = field(default_factory=list)


def run(study: TransferStudy, log: Callable[[str], None] | None = None) -> StudyOutcome:
    """Train, carry to each unseen map and compare with learning from scratch; write outputs.
    `log` receives a line per trained (algorithm, observation) (the CLI prints it to stderr)."""
    seeds = list(range(study.seeds))
    train_maps = {o: family_map(study.train_maps, study.train_episodes, study.agents, o)
                  for o in study.observations}
    test_maps = {(o, m): family_map((m,), study.episodes, study.agents, o)
                 for o in study.observations for m in study.test_maps}
    cells: dict[tuple[str, str, str], _Cell] = {}
    for algorithm in study.algorithms:
        params = make_params(algorithm, {})
        for obs in study.observations:
            if log is not None:
                log(f"transfer: {algorithm}, {obs}: training on {len(study.train_maps)} maps, "
                    f"then {len(study.test_maps)} unseen maps")
            trained = train(train_maps[obs], algorithm, params, seeds).learner
            for m in study.test_maps:
                sc = test_maps[(obs, m)]
                for init in INITS:
                    start = trained if init == "carried" else None
                    cell = cells.setdefault((algorithm, obs, init), _Cell())
                    if start is not None:
                        cell.greedy_start.append(greedy_play(sc, start, seeds).astype(float))
                    t0 = time.perf_counter()
                    res = train(sc, algorithm, params, seeds, init=start)
                    wall = time.perf_counter() - t0
                    rec = res.records
                    if start is None:  # the greedy policy of empty tables
                        fresh = make_learner(algorithm, params, sc.n_agents, sc.n_observations,
                                             sc.n_actions, world_generators(seeds, "learner"))
                        cell.greedy_start.append(greedy_play(sc, fresh, seeds).astype(float))
                    cell.success.append(rec.success.mean(axis=1))
                    cell.greedy.append(greedy_play(sc, res.learner, seeds).astype(float))
                    cell.cb_size.append(rec.cb_size[:, -1].astype(float))
                    cell.messages.append(float(rec.messages.mean()) / sc.n_agents)
                    cell.seconds_per_agent_step.append(wall / max(float(rec.steps.sum()), 1.0))
    rows = [_row(study, key, cell) for key, cell in cells.items()]
    outcome = StudyOutcome()
    outcome.written = write_outputs(study, rows)
    return outcome


@dataclass(frozen=True)
class TransferRow:
    """A `StudyRow` with the transfer study's own columns."""

    row: StudyRow
    greedy_success_start: float
    cb_size: float | None
    success_iv: stats.Interval
    greedy_iv: stats.Interval

    def to_json(self) -> dict[str, Any]:
        return self.row.to_json() | {"greedy_success_start": self.greedy_success_start,
                                     "cb_size": self.cb_size}


def _row(study: TransferStudy, key: tuple[str, str, str], cell: _Cell) -> TransferRow:
    algorithm, obs, init = key
    per_seed = np.mean(cell.success, axis=0)  # [seeds]: mean over the unseen maps
    success = stats.bootstrap_mean(per_seed)
    greedy = stats.bootstrap_mean(np.mean(cell.greedy, axis=0))
    cb = float(np.mean(cell.cb_size)) if algorithm == "dcbrl" else None
    row = StudyRow(
        variant={"agents": study.agents, "train_maps": len(study.train_maps),
                 "train_episodes": study.train_episodes, "test_maps": len(study.test_maps),
                 "episodes": study.episodes},
        algorithm=algorithm, axis={"observation": obs, "init": init},
        success=success.mean, success_ci=(success.low, success.high),
        greedy_success=greedy.mean, hits_per_episode=None,
        messages_per_agent_episode=float(np.mean(cell.messages)),
        seconds_per_agent_step=float(np.mean(cell.seconds_per_agent_step)),
        seeds=study.seeds,
    )
    return TransferRow(row, float(np.mean(cell.greedy_start)), cb, success, greedy)


def write_outputs(study: TransferStudy, rows: Sequence[TransferRow]) -> list[Path]:
    """``study.json``, ``study.md`` and the figure into `study.out`."""
    out = study.out
    out.mkdir(parents=True, exist_ok=True)
    path = out / "study.json"
    text = json.dumps({"study": NAME, "rows": [r.to_json() for r in rows]}, indent=1,
                      allow_nan=False)
    path.write_text(text + "\n", encoding="utf-8")
    return [path, _markdown(study, rows), *_figure(study, rows)]


def _by_key(rows: Sequence[TransferRow]) -> dict[tuple[str, str, str], TransferRow]:
    return {(r.row.algorithm, str(r.row.axis["observation"]), str(r.row.axis["init"])): r
            for r in rows}


def _markdown(study: TransferStudy, rows: Sequence[TransferRow]) -> Path:
    by = _by_key(rows)
    body = []
    for algorithm in algorithm_order([r.row.algorithm for r in rows]):
        for obs in study.observations:
            carried, scratch = by[(algorithm, obs, "carried")], by[(algorithm, obs, "scratch")]
            c, z = carried.row.success, scratch.row.success
            ratio_text = f"{c / z:.2f}" if z > 0 else ("inf (scratch 0)" if c > 0 else "n/a")
            for r in (carried, scratch):
                body.append([
                    LABELS.get(algorithm, algorithm), obs, str(r.row.axis["init"]),
                    format_interval(r.success_iv, scale=100, unit=" %"),
                    f"{100 * r.greedy_success_start:.0f} %",
                    format_interval(r.greedy_iv, scale=100, unit=" %"),
                    "" if r.cb_size is None else f"{r.cb_size:.0f}",
                    ratio_text if r is carried else "",
                ])
    header = ["algorithm", "observation", "init", f"success, first {study.episodes} episodes",
              "greedy before", f"greedy after {study.episodes}", "cases (DCBRL)",
              "carried / scratch"]
    lines = [
        "# Study: transfer to unseen maps",
        "",
        f"{study.agents} agents on the 32 x 32 lander map; trained on crater generator seeds "
        f"{list(study.train_maps)} ({study.train_episodes} episodes each), then "
        f"{study.episodes} episodes on each unseen map (seeds {list(study.test_maps)}), carried "
        f"team against empty tables; {study.seeds} seeds (95 % bootstrap intervals over seeds, "
        "each seed averaged over the unseen maps). Greedy: one greedy episode per world on the "
        "map before and after those episodes. Default learner parameters.",
        "",
        *markdown_table(header, body),
        "",
    ]
    path = study.out / "study.md"
    path.write_text("\n".join(lines), encoding="utf-8")
    return path


def _figure(study: TransferStudy, rows: Sequence[TransferRow]) -> list[Path]:
    by = _by_key(rows)
    algorithms = algorithm_order([r.row.algorithm for r in rows])
    fig, axes = plt.subplots(1, 2, figsize=(11, 4), sharey=True)
    palette = colors(len(study.observations) * len(INITS))
    n_bars = len(study.observations) * len(INITS)
    width = 0.8 / n_bars
    x = np.arange(len(algorithms))
    for ax, what in zip(axes, ("success", "greedy"), strict=True):
        k = 0
        for obs in study.observations:
            for init in INITS:
                ivs = [by[(a, obs, init)].success_iv if what == "success"
                       else by[(a, obs, init)].greedy_iv for a in algorithms]
                m = np.array([100 * iv.mean for iv in ivs])
                err = np.nan_to_num(np.array([[100 * (iv.mean - iv.low) for iv in ivs],
                                              [100 * (iv.high - iv.mean) for iv in ivs]]))
                ax.bar(x + (k - (n_bars - 1) / 2) * width, m, width, yerr=err, capsize=2,
                       color=palette[k], label=f"{obs}, {init}",
                       hatch="" if init == "carried" else "//")
                k += 1
        ax.set_xticks(x, [LABELS.get(a, a) for a in algorithms])
        ax.set_title(f"training success, first {study.episodes} episodes" if what == "success"
                     else f"greedy success after {study.episodes} episodes")
        ax.set_ylim(0, 100)
    axes[0].set_ylabel("success (%)")
    handles, labels = axes[0].get_legend_handles_labels()
    fig.legend(handles, labels, loc="lower center", ncol=len(labels), fontsize=8,
               bbox_to_anchor=(0.5, -0.06))
    fig.suptitle("Transfer to unseen crater maps")
    return save_figure(fig, study.out, "transfer")
