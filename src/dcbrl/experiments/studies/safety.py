"""``dcbrl study safety``: the paper's rules against each extension of SPEC 6, and all combined.

On `lander-32`, `mars-crater` and the team-size maps (the 32 x 32 lander map of
`studies.team_size` with N = 2..64 agents), every variant of `VARIANTS` for the four algorithms:
the paper's rules (`share_scope = "all"`, `merge_shared = "always"`), the scoped, on-success
sharing that SPEC 2 and 4 now make the default, safe action selection (`safety = "sensed"` or
`"learned"`, SPEC 6.3), a decaying epsilon (SPEC 6.2), DCBRL's own outcome (SPEC 6.6), and all
of them together. Each (map, variant) is an ordinary experiment in ``out/<map>/<variant>/``
with its own store and report (greedy evaluation on, SPEC 6.1); ``study.md``, ``safety.png``
and ``study.json`` are made from those stores.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any

from matplotlib import pyplot as plt
from pydantic import Field, ValidationInfo, field_validator, model_validator

from dcbrl.envs.generate import scenario_toml, with_team_size
from dcbrl.envs.scenario import ScenarioError, load_scenario, parse_scenario
from dcbrl.experiments.config import (
    MAX_EVAL_EPISODES,
    ConfigError,
    ExperimentConfig,
    parse_config,
)
from dcbrl.experiments.report import load_results
from dcbrl.experiments.runner import Execution, run_experiment
from dcbrl.experiments.store import FILENAME
from dcbrl.experiments.studies.common import (
    Folder,
    StudyOutcome,
    StudyRow,
    StudySettings,
    algorithm_order,
    check_params,
    colors,
    markdown_table,
    one_of,
    save_figure,
    study_row,
    write_if_changed,
    write_study_json,
)
from dcbrl.experiments.studies.team_size import LANDER, LANDER_EPISODES, lander_map
from dcbrl.learners import ALGORITHMS
from dcbrl.learners.params import LABELS
from dcbrl.limits import MAX_EPISODES, MAX_SEEDS

NAME = "safety"
#: The maps: two presets and the team-size maps (one per N of `SafetyStudy.sizes`).
TEAM_SIZE = "team-size"
MAPS = ("lander-32", "mars-crater", TEAM_SIZE)
MAX_AGENTS = 64
#: Epsilon decay of the study [ours, not tuned to any target]: epsilon halves every 300
#: training episodes (0.5 ** (1 / 300) per episode, SPEC 6.2), down to EPSILON_MIN.
EPSILON_DECAY = 0.5 ** (1 / 300)
EPSILON_MIN = 0.01
#: The paper's sharing rules (the old SPEC 2 and 4 step 7), kept as options.
PAPER_RULES: dict[str, Any] = {"share_scope": "all", "merge_shared": "always"}
_SENSED: dict[str, Any] = {"safety": "sensed"}
_LEARNED: dict[str, Any] = {"safety": "learned"}
_DECAY: dict[str, Any] = {"epsilon_decay": EPSILON_DECAY, "epsilon_min": EPSILON_MIN}
_OWN: dict[str, Any] = {"outcome": "own"}
#: Each variant's learner parameters beyond the SPEC defaults: the paper's rules with one
#: extension each, the new defaults alone ("scoped"), and every extension together.
VARIANTS: dict[str, dict[str, Any]] = {
    "paper": PAPER_RULES,
    "scoped": {},
    "sensed": PAPER_RULES | _SENSED,
    "learned": PAPER_RULES | _LEARNED,
    "decay": PAPER_RULES | _DECAY,
    "own": PAPER_RULES | _OWN,
    "all-learned": _LEARNED | _DECAY | _OWN,
    "all-sensed": _SENSED | _DECAY | _OWN,
}
#: Parameters only DCBRL has (SPEC 4 step 7, 6.6); the baselines run a variant without them, and
#: a variant that is then the same as "paper" for them ("own") is run for DCBRL only.
DCBRL_ONLY = frozenset({"merge_shared", "outcome"})


def variant_params(variant: str, algorithm: str) -> dict[str, Any] | None:
    """The learner parameters of `variant` for `algorithm`, or None when the variant is the
    paper's rules for that algorithm (and so not run again)."""
    values = dict(VARIANTS[variant])
    if algorithm != "dcbrl":
        values = {k: v for k, v in values.items() if k not in DCBRL_ONLY}
        if variant != "paper" and values == {k: v for k, v in PAPER_RULES.items()
                                             if k not in DCBRL_ONLY}:
            return None
    return values


class SafetyStudy(StudySettings):
    """The study's settings; `episodes` None means each map's own (lander maps 2000,
    mars-crater its 4 phases of 1000)."""

    maps: tuple[str, ...] = MAPS
    sizes: tuple[int, ...] = (2, 4, 8, 16, 32, 64)
    variants: tuple[str, ...] = tuple(VARIANTS)
    algorithms: tuple[str, ...] = tuple(ALGORITHMS)
    seeds: Annotated[int, Field(ge=1, le=MAX_SEEDS)] = 5
    episodes: Annotated[int, Field(ge=1, le=MAX_EPISODES)] | None = None
    eval_every: Annotated[int, Field(ge=1, le=MAX_EPISODES)] = 100
    eval_episodes: Annotated[int, Field(ge=0, le=MAX_EVAL_EPISODES)] = 5
    out: Folder = Path("results/study-safety")

    @field_validator("maps", "variants", "algorithms")
    @classmethod
    def _known(cls, given: tuple[str, ...], info: ValidationInfo) -> tuple[str, ...]:
        known = {"maps": MAPS, "variants": tuple(VARIANTS), "algorithms": tuple(ALGORITHMS)}
        return one_of(given, known[str(info.field_name)])

    @model_validator(mode="after")
    def _team_sizes(self) -> SafetyStudy:
        """The team sizes, checked only when the team-size maps are run."""
        if TEAM_SIZE in self.maps:
            if not self.sizes or len(set(self.sizes)) != len(self.sizes):
                raise ValueError(f"sizes: give distinct team sizes ({self.sizes})")
            for n in self.sizes:
                if not 1 <= n <= MAX_AGENTS:
                    raise ValueError(f"sizes: team size {n} must be in 1..{MAX_AGENTS}")
        return self


@dataclass(frozen=True)
class _Experiment:
    """One (map, variant): its folder, its scenario (preset name or a written TOML) and config."""

    folder: Path
    scenario: str
    agents: int
    variant: str
    config: ExperimentConfig
    toml: tuple[Path, str] | None  # (path, text) of a generated scenario to write first


def _scenarios(study: SafetyStudy) -> list[tuple[str, str, int, tuple[Path, str] | None]]:
    """(map name, scenario reference, agents, generated TOML) of every map of the study."""
    out: list[tuple[str, str, int, tuple[Path, str] | None]] = []
    for name in study.maps:
        if name == TEAM_SIZE:
            for n in study.sizes:
                data = with_team_size(lander_map(study.episodes or LANDER_EPISODES), n, LANDER)
                data["name"] = f"{TEAM_SIZE}-n{n}"
                try:
                    parse_scenario(data, f"team size {n}")
                except (ScenarioError, ValueError) as err:
                    raise ConfigError(f"team size {n}: {err}") from None
                path = (study.out / data["name"] / "scenario.toml").resolve()
                out.append((data["name"], str(path), n, (path, scenario_toml(data))))
        else:
            try:
                n = len(load_scenario(name).agents)
            except ScenarioError as err:
                raise ConfigError(f"maps: {err}") from None
            out.append((name, name, n, None))
    return out


def experiments(study: SafetyStudy) -> list[_Experiment]:
    """Every (map, variant) experiment of the study, validated, in the order they are run."""
    plans = []
    for name, ref, n, toml in _scenarios(study):
        for variant in study.variants:
            algorithms = {a: p for a in study.algorithms
                          if (p := variant_params(variant, a)) is not None}
            if not algorithms:
                continue
            folder = study.out / name / variant
            config = parse_config({
                "name": f"study-safety {name} {variant}", "scenario": ref,
                "seeds": study.seeds, "out": str(folder), "save_teams": 0,
                "eval_every": study.eval_every, "eval_episodes": study.eval_episodes,
                "algorithms": algorithms,
                **({} if study.episodes is None else {"episodes": study.episodes}),
            }, f"study safety ({name}, {variant})")
            plans.append(_Experiment(folder, name, n, variant, config, toml))
    return plans


def run(study: SafetyStudy, execution: Execution) -> StudyOutcome:
    """Run (or resume) every (map, variant) experiment, then write the study's outputs."""
    todo = experiments(study)
    check_params((f"variant {e.variant}", e.config) for e in todo)
    outcome = StudyOutcome()
    for e in todo:
        if e.toml is not None:
            write_if_changed(*e.toml)
        outcome.experiments.append(run_experiment(e.config, e.folder, execution))
    outcome.written = outputs(study)
    return outcome


def rows(study: SafetyStudy) -> list[StudyRow]:
    """One `StudyRow` per (map, variant, algorithm) from the stores, in the study's order."""
    out: list[StudyRow] = []
    for e in experiments(study):
        res = load_results(e.folder / FILENAME)
        for g in res.groups:
            params = variant_params(e.variant, g.algorithm) or {}
            out.append(study_row(res, g, {"scenario": e.scenario, "agents": e.agents},
                                 e.agents, variant=params, extra={"name": e.variant}))
    return out


def _pct(x: float | None) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{100 * x:.1f} %"


def _num(x: float | None, digits: int = 3) -> str:
    return "n/a" if x is None or not math.isfinite(x) else f"{x:.{digits}f}"


def outputs(study: SafetyStudy) -> list[Path]:
    """``safety.png``/``.svg``, ``study.md`` and ``study.json`` from the study's stores."""
    table = rows(study)
    algos = algorithm_order([r.algorithm for r in table])
    maps = list(dict.fromkeys(str(r.axis["scenario"]) for r in table))
    presets = [m for m in maps if not m.startswith(f"{TEAM_SIZE}-n")]
    sized = [r for r in table if str(r.axis["scenario"]).startswith(f"{TEAM_SIZE}-n")]
    names = list(study.variants)
    panels = len(presets) + (1 if sized else 0)
    fig, axes = plt.subplots(1, panels, figsize=(6.5 * panels, 4.8), squeeze=False,
                             layout="constrained")
    palette = dict(zip(algos, colors(len(algos)), strict=True))
    width = 0.8 / max(1, len(algos))
    for ax, m in zip(axes[0], presets, strict=False):
        for k, algo in enumerate(algos):
            for i, v in enumerate(names):
                r = next((r for r in table if r.axis["scenario"] == m and r.algorithm == algo
                          and r.extra.get("name") == v), None)
                if r is None:
                    continue
                x = i + (k - (len(algos) - 1) / 2) * width
                ax.bar(x, 100 * r.success_last, width, color=palette[algo], alpha=0.45,
                       label=LABELS.get(algo, algo) + " training (last 25 %)" if i == 0 else None)
                if r.greedy_success is not None:
                    ax.plot(x, 100 * r.greedy_success, marker="D", color=palette[algo],
                            markeredgecolor="black", linestyle="none",
                            label=LABELS.get(algo, algo) + " greedy" if i == 0 else None)
        ax.set_xticks(range(len(names)), names, rotation=30, ha="right", fontsize=8)
        ax.set_ylim(0, 105)
        ax.set_ylabel("success rate (%)")
        ax.set_title(f"{m}: training success, last 25 % (bars), greedy (diamonds)", fontsize=9)
        ax.grid(True, axis="y", alpha=0.3)
    if sized:
        ax = axes[0][-1]
        styles = ["-", "--", "-.", ":"]
        # DCBRL's variants in colours no algorithm uses in the other panels
        variant_colors = colors(len(algos) + len(names))[len(algos):]
        for k, v in enumerate(names):
            for algo in algos:
                pts = sorted(((int(r.axis["agents"]), r.success_last)  # type: ignore[arg-type]
                              for r in sized if r.algorithm == algo
                              and r.extra.get("name") == v), key=lambda p: p[0])
                if not pts or (algo != "dcbrl" and len(algos) > 1 and v not in ("paper",
                                                                             "all-learned")):
                    continue
                ax.plot([p[0] for p in pts], [100 * p[1] for p in pts],
                        color=palette[algo] if algo != "dcbrl" else variant_colors[k],
                        linestyle=styles[k % 4] if algo == "dcbrl" else ":",
                        marker="o" if algo == "dcbrl" else "x",
                        label=f"{LABELS.get(algo, algo)} {v}")
        ax.set_xscale("log", base=2)
        ax.set_xticks(list(study.sizes), [str(n) for n in study.sizes])
        ax.set_xlabel("agents N")
        ax.set_ylabel("training success, last 25 % (%)")
        ax.set_ylim(0, 105)
        ax.set_title("team-size maps: DCBRL per variant; baselines: paper and all-learned",
                     fontsize=9)
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=6, ncol=2)
    if presets:
        axes[0][0].legend(fontsize=6, ncol=2)
    fig.suptitle(f"Safety study: mean over {study.seeds} seeds", fontsize=9)
    written = save_figure(fig, study.out, "safety")

    lines = [
        "# Safety study",
        "",
        "The paper's rules against each extension of SPEC 6 and their combination, for the four "
        "algorithms; one experiment per (map, variant) in `<map>/<variant>/`, each with its own "
        "store and report. Every number is computed from the stores. Success = successful "
        "training episodes / all (with exploration); last 25 % = the same over the last quarter "
        "of the episodes; greedy = the greedy evaluation episodes (SPEC 6.1: epsilon 0, p_cb 1, "
        f"nothing learned; {study.eval_episodes} after every {study.eval_every} episodes). "
        "Hits = obstacle hits per episode. All: means over seeds; the 95 % percentile bootstrap "
        "interval over seeds is given for training success.",
        "",
        "Variants (learner parameters beyond the SPEC defaults; a parameter only DCBRL has is "
        "left out for the baselines, and a variant that is then the paper's rules is not run "
        f"again for them). Epsilon decay [ours, not tuned]: {EPSILON_DECAY:.6f} per episode "
        f"(epsilon halves every 300 episodes), epsilon_min {EPSILON_MIN}.",
        "",
    ]
    lines += [f"- `{v}`: `{VARIANTS[v]}`" for v in names]
    for m in maps:
        mine = [r for r in table if r.axis["scenario"] == m]
        lines += ["", f"## {m} ({mine[0].axis['agents']} agents)", ""]
        body = []
        for v in names:
            for algo in algos:
                r = next((r for r in mine if r.algorithm == algo and r.extra.get("name") == v),
                         None)
                if r is None:
                    continue
                lo, hi = r.success_ci
                body.append([v, LABELS.get(algo, algo), str(r.seeds),
                             f"{_pct(r.success)} [{_pct(lo)}, {_pct(hi)}]",
                             _pct(r.success_last), _pct(r.greedy_success),
                             _num(r.hits_per_episode), _num(r.messages_per_agent_episode, 2),
                             _num(1e6 * r.seconds_per_agent_step, 2)])
        lines += markdown_table(["variant", "algorithm", "seeds", "training success [95 % CI]",
                                 "last 25 %", "greedy", "hits / episode",
                                 "messages / agent / episode", "µs / agent-step"], body)
    lines += ["", f"![safety]({written[0].name})", ""]
    md = study.out / "study.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    return [*written, md, write_study_json(study.out, NAME, table)]


def describe_variants() -> Sequence[str]:
    """One line per variant, for the command's help."""
    return [f"{v}: {', '.join(f'{k}={p}' for k, p in VARIANTS[v].items()) or 'SPEC defaults'}"
            for v in VARIANTS]


__all__ = ["EPSILON_DECAY", "EPSILON_MIN", "MAPS", "NAME", "PAPER_RULES", "VARIANTS",
           "SafetyStudy", "experiments", "outputs", "rows", "run", "variant_params"]
