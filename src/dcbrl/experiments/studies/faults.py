"""``dcbrl study faults`` (SPEC 6.4): success when some teammates lie, with and without a defence.

On `paper_8` (the paper's 5 x 5 grid and phase-1 wall with 8 agents sharing its target, so a
teammate's case or Q-entry for a cell is as good as one's own), or on a preset of 8 agents where
sharing pays more (`MAPS`: ``mars-crater``, ``lander-32``, with safe actions), the four
algorithms train with the first k agents faulty, k / 8 in `fractions`, for every kind of
`dcbrl.comms.faults` and ``sleeper`` (inverted from episode `SLEEPER_START`), each
under each of the `defences` (``sender_trust`` "none", "beta", "beta-bound", DCBRL's
"beta-agree", "beta-median" and "beta-filter": on cases for DCBRL, on Q-entries for the
baselines, `dcbrl.cbr.reputation`; docs/faults.md); plus each algorithm
without sharing, to show what honest sharing is worth there. DCBRL learns from `outcome` (SPEC
6.6: "team", the default, or "own").

Each (defence, faulty fraction, kind) is an ordinary experiment (its ``[[faults]]`` table and
``sender_trust`` parameters) in ``out/<defence>/<k>of8-<kind>/`` (``honest`` without liars,
``out/no-sharing/`` for the sharing-off team), with its own store and report, run through
`runner.run_experiment`, so an interrupted study resumes where it stopped; ``study.json``,
``study.md`` and the figure are made from the stores.

Beside success (the mean over seeds of each run's success rate over all episodes, with its 95 %
bootstrap interval), the rows carry SPEC 6.4's metrics, read from each run's final reputation in
the store's ``senders`` table (`dcbrl.experiments.faults.sender_table`) over the honest
receivers: when each receiver first held a liar below ``sender_trust_min`` (by the row's rule;
under "none" by the mean, gating nothing), when every honest receiver did, the share of honest
(receiver, sender) pairs ever distrusted, and the share of the honest agents' case bases that
came from faulty senders.
"""

from __future__ import annotations

import json
import sqlite3
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
from numpy.typing import NDArray
from pydantic import Field, ValidationInfo, field_validator, model_validator

from dcbrl.comms.faults import KINDS
from dcbrl.envs.generate import scenario_toml
from dcbrl.envs.scenario import Scenario
from dcbrl.experiments.config import ConfigError, ExperimentConfig, parse_config
from dcbrl.experiments.faults import SENDER_COLUMNS
from dcbrl.experiments.report import ReportError, load_results
from dcbrl.experiments.runner import Execution, run_experiment
from dcbrl.experiments.store import FILENAME, sender_rows
from dcbrl.experiments.studies.common import (
    Folder,
    StudyOutcome,
    StudySettings,
    algorithm_order,
    check_params,
    colors,
    markdown_table,
    one_of,
    save_figure,
    study_row,
    write_if_changed,
)
from dcbrl.learners.params import LABELS
from dcbrl.limits import MAX_EPISODES, MAX_SEED, MAX_SEEDS

#: The four algorithms, in the paper's order.
ALGORITHMS = ("dcbrl", "ma-ql", "ma-lql", "ma-hql")
#: The defences (`sender_trust`): DCBRL's on cases, the baselines' on Q-entries (docs/faults.md).
DEFENCES = ("none", "beta", "beta-bound", "beta-agree", "beta-median", "beta-filter",
            "beta-finder", "beta-finder-both", "beta-finder-purge", "beta-finder-first",
            "beta-finder-signed")
#: The defences a study runs unless told (the finder defences are asked for by name).
DEFAULT_DEFENCES = DEFENCES[:6]
#: DCBRL's only: the baselines' Q-entry reputation already judges by agreement, and a Q-entry
#: is its sender's own (no finder to carry).
CASE_ONLY = ("beta-agree", "beta-finder", "beta-finder-both", "beta-finder-purge",
             "beta-finder-first", "beta-finder-signed")
#: The paper's 5 x 5 map, phase 1, with 8 agents on the top rows and one shared target [ours].
STARTS = ((0, 0), (0, 4), (0, 1), (0, 3), (0, 2), (1, 0), (1, 4), (1, 2))
#: The maps the study runs on: its own paper-8, or a preset of 8 agents (safe actions on);
#: ridge-8 is the preset made for it, where sharing pays (docs/faults.md).
MAPS = ("paper-8", "ridge-8", "mars-crater", "lander-32")
#: A sleeper: honest for its first SLEEPER_START episodes, then inverted [ours, the issue's 300].
SLEEPER, SLEEPER_START = "sleeper", 300
#: The kinds of the study: `dcbrl.comms.faults`' and the sleeper.
STUDY_KINDS = (*KINDS[1:], SLEEPER)


def paper_8_data(episodes: int) -> dict[str, Any]:
    """The study's map as a scenario mapping (written as the study's ``paper-8.toml``)."""
    return {
        "name": "paper-8",
        "description": "the paper's 5 x 5 grid and phase-1 wall, 8 agents, one shared target",
        "width": 5, "height": 5, "max_steps": 100,
        "agents": [{"start": list(s), "target": [4, 2]} for s in STARTS],
        "phases": [{"episodes": episodes, "obstacles": [[2, 1], [2, 2], [2, 3]]}],
    }


def paper_8(episodes: int) -> Scenario:
    """The study's map: the paper's grid and first wall, 8 agents, every target (4, 2)."""
    return Scenario.model_validate(paper_8_data(episodes))


#: The names each list setting of `FaultsStudy` may hold, and what one is called.
_KNOWN = {"kinds": (STUDY_KINDS, "fault kind"), "algorithms": (ALGORITHMS, "algorithm"),
          "defences": (DEFENCES, "defence")}


class FaultsStudy(StudySettings):
    """The study's settings (the CLI's defaults)."""

    seeds: Annotated[int, Field(ge=1, le=MAX_SEEDS)] = 20
    #: the first seed: seeds first_seed .. first_seed + seeds - 1 (a second set of seeds, to
    #: see how much a result owes to the first 20)
    first_seed: Annotated[int, Field(ge=0, le=MAX_SEED - MAX_SEEDS)] = 0
    episodes: Annotated[int, Field(ge=1, le=MAX_EPISODES)] = 1000
    fractions: tuple[float, ...] = (0.0, 1 / 8, 1 / 4, 1 / 2)
    kinds: tuple[str, ...] = KINDS[1:]
    #: the study's map (`MAPS`); its learners' `safety` (default: "none" on paper-8, "sensed"
    #: on the presets, where crashing is the rule without it, docs/planetary.md)
    map: str = "paper-8"
    safety: Literal["none", "sensed", "learned"] | None = None
    algorithms: tuple[str, ...] = ALGORITHMS
    sender_trust_min: Annotated[float, Field(ge=0, le=1)] = 0.3
    #: the reputation's forgetting factor per episode (`sender_trust_forget`; 1: never)
    forget: Annotated[float, Field(gt=0, le=1)] = 1.0
    defences: tuple[str, ...] = DEFAULT_DEFENCES
    #: under the finder defences, the finder the liars' cases name: themselves, or a random
    #: honest teammate (`FaultSpec.finder`: framing) [ours]
    liar_finder: Literal["self", "honest"] = "self"
    #: DCBRL's `outcome` and `merge_shared` (default: the paper's "team" and "on-success" on
    #: paper-8; on the presets "own" and "always", under which its sharing pays there)
    outcome: Literal["team", "own"] | None = None
    merge_shared: Literal["on-success", "always"] | None = None
    out: Folder = Path("results/study-faults")

    @field_validator("fractions")
    @classmethod
    def _fractions(cls, fractions: tuple[float, ...]) -> tuple[float, ...]:
        if not fractions:
            raise ValueError("give at least one faulty fraction")
        for f in fractions:
            if not 0 <= f <= 1 or abs(f * len(STARTS) - round(f * len(STARTS))) > 1e-9:
                raise ValueError(f"faulty fraction {f}: must be k / {len(STARTS)}, k = 0..8")
        return fractions

    @field_validator("kinds", "algorithms", "defences")
    @classmethod
    def _known(cls, names: tuple[str, ...], info: ValidationInfo) -> tuple[str, ...]:
        known, noun = _KNOWN[str(info.field_name)]
        return one_of(names, known, noun, repeats=True)

    @field_validator("map")
    @classmethod
    def _map(cls, name: str) -> str:
        return one_of((name,), MAPS, "map")[0]

    @model_validator(mode="after")
    def _baselines(self) -> FaultsStudy:
        """The honest team without a defence is run: every loss is measured against it."""
        if "none" not in self.defences:
            raise ValueError("defences must include none: every loss is measured against the "
                             "honest team without a defence")
        if 0 not in self.fractions:
            raise ValueError("fractions must include 0: every loss is measured against the "
                             "honest team (no faulty agent)")
        return self

    @property
    def learner_safety(self) -> str:
        return self.safety or ("none" if self.map == "paper-8" else "sensed")

    @property
    def dcbrl_outcome(self) -> str:
        return self.outcome or ("team" if self.map == "paper-8" else "own")

    @property
    def dcbrl_merge(self) -> str:
        return self.merge_shared or ("on-success" if self.map == "paper-8" else "always")

    @classmethod
    def quick(cls, out: Path) -> FaultsStudy:
        """A small study for tests and a first look: 2 seeds x 60 episodes, no liar or a
        quarter inverted, DCBRL and MA-QL (every defence)."""
        return cls(seeds=2, episodes=60, fractions=(0.0, 0.25), kinds=("inverted",),
                   algorithms=("dcbrl", "ma-ql"), out=out)


@dataclass(frozen=True)
class _Experiment:
    """One (defence, faulty fraction, kind), or the no-sharing team: its folder and config."""

    folder: Path
    defence: str
    fraction: float
    kind: str
    sharing: bool
    liars: tuple[int, ...]
    config: ExperimentConfig


def _params(study: FaultsStudy, algorithm: str, defence: str, sharing: bool) -> dict[str, Any]:
    """The learner parameters of a cell: the defence, DCBRL's outcome, sharing off if not."""
    values: dict[str, Any] = {"sender_trust": defence, "sender_trust_min": study.sender_trust_min}
    if study.forget != 1.0:
        values["sender_trust_forget"] = study.forget
    if study.learner_safety != "none":
        values["safety"] = study.learner_safety
    if algorithm == "dcbrl":
        values["outcome"] = study.dcbrl_outcome
        values["merge_shared"] = study.dcbrl_merge
    if not sharing:
        values["share_cases" if algorithm == "dcbrl" else "share"] = False
    return values


def _scenario_path(study: FaultsStudy) -> Path:
    return (study.out / "paper-8.toml").resolve()


def _scenario(study: FaultsStudy) -> str:
    """The experiments' scenario: the study's paper-8 file, or the preset's name."""
    return str(_scenario_path(study)) if study.map == "paper-8" else study.map


def _fault(liars: Sequence[int], kind: str, finder: str) -> dict[str, Any]:
    """The ``[[faults]]`` table of k liars of a kind (a sleeper: inverted from SLEEPER_START),
    naming `finder` ("self" is left out: the table's identity as before)."""
    table: dict[str, Any] = {"agents": list(liars), "kind": kind, "start": 0}
    if kind == SLEEPER:
        table |= {"kind": "inverted", "start": SLEEPER_START}
    return table if finder == "self" else table | {"finder": finder}


def experiments(study: FaultsStudy) -> list[_Experiment]:
    """Every experiment of the study, validated, in the order they are run: the no-sharing
    team, then per defence the honest team and each (faulty fraction, kind)."""
    cells: list[tuple[str, str, float, str, bool]] = [("no-sharing", "none", 0.0, "none", False)]
    for defence in study.defences:
        for fraction in study.fractions:
            for kind in (study.kinds if fraction > 0 else ("none",)):
                k = round(fraction * len(STARTS))
                name = "honest" if k == 0 else f"{k}of{len(STARTS)}-{kind}"
                cells.append((f"{defence}/{name}", defence, fraction, kind, True))
    plans = []
    for name, defence, fraction, kind, sharing in cells:
        liars = tuple(range(round(fraction * len(STARTS))))
        algorithms = {a: _params(study, a, defence, sharing) for a in study.algorithms
                      if a == "dcbrl" or defence not in CASE_ONLY}
        folder = study.out / name
        config = parse_config({
            "name": f"study-faults {name}", "scenario": _scenario(study),
            "seeds": (study.seeds if study.first_seed == 0  # a count: the identity as before
                      else list(range(study.first_seed, study.first_seed + study.seeds))),
            "episodes": study.episodes, "out": str(folder),
            "save_teams": 0, "eval_episodes": 0, "chunk": study.seeds,
            "algorithms": algorithms,
            "faults": [_fault(liars, kind, study.liar_finder)] if liars else [],
        }, f"study faults ({name})")
        plans.append(_Experiment(folder, defence, fraction, kind if liars else "none", sharing,
                                 liars, config))
    return plans


def run(study: FaultsStudy, execution: Execution | None = None) -> StudyOutcome:
    """Run (or resume) every experiment of the study, then write study.json, study.md and the
    figure from their stores."""
    _check_out(study.out)
    todo = experiments(study)
    check_params((e.folder.name, e.config) for e in todo)
    if study.map == "paper-8":
        write_if_changed(_scenario_path(study), scenario_toml(paper_8_data(study.episodes)))
    outcome = StudyOutcome()
    for e in todo:
        outcome.experiments.append(run_experiment(e.config, e.folder,
                                                  execution or Execution(show_progress=False)))
    outcome.written = outputs(study)
    return outcome


def read_senders(store: Path, run_ids: Sequence[str]) -> dict[str, dict[str, NDArray[np.int64]]]:
    """Each run's final reputation from the store's ``senders`` table, as [N, N] arrays
    (``distrusted_at``, ``cases``; receiver by sender). ReportError if a run has none."""
    try:
        rows = sender_rows(store, SENDER_COLUMNS)
    except sqlite3.Error as err:
        raise ReportError(f"{store}: no sender reputation stored ({err}); run the study into "
                          "a new folder") from None
    by_run: dict[str, list[tuple[Any, ...]]] = {}
    for row in rows:
        by_run.setdefault(str(row[0]), []).append(row[1:])
    out = {}
    for run_id in run_ids:
        mine = by_run.get(run_id, [])
        n = int(round(len(mine) ** 0.5))
        if not mine or n * n != len(mine):
            raise ReportError(f"{store}: run {run_id}: its sender reputation is missing or "
                              "incomplete in the senders table")
        table = np.asarray(mine, np.float64)
        out[run_id] = {"distrusted_at": table[:, 4].astype(np.int64).reshape(n, n),
                       "cases": table[:, 5].astype(np.int64).reshape(n, n)}
    return out


def trust_metrics(at: NDArray[np.int64], cases: NDArray[np.int64] | None,
                  liars: Sequence[int], threshold: int = 100, start: int = 0) -> dict[str, Any]:
    """SPEC 6.4's metrics from the runs' final reputations, over the honest receivers.

    `at` [B, receiver, sender]: the first episode each receiver held each sender distrusted (-1
    never); `cases` [B, receiver, sender]: the receiver's final CB cases from each sender (its
    own on the diagonal), None for the baselines (no case base). Per (honest receiver, liar)
    pair: ever distrusted, within `threshold` episodes, the median and last episode it happened.
    Per (liar, seed): the episode by which every honest receiver distrusted it
    (`liars_distrusted_by_all*`). `start`: the first lying episode (a sleeper's turn): "within"
    counts a distrust from then to `threshold` episodes after, episodes count from it, and a
    distrust before it (of a sender still honest) is not a catch. Honest senders: the share of
    (receiver, sender) pairs ever distrusted, and of senders distrusted by anyone. The share of
    the honest agents' case bases that came from liars, and from any teammate.
    """
    n = at.shape[1]
    honest = [a for a in range(n) if a not in liars]
    out: dict[str, Any] = {}
    if liars:
        block = at[:, honest][:, :, list(liars)]  # [B, honest receivers, liars]
        block = np.where(block >= start, block - start, -1)  # from the first lie on
        pairs = block.ravel()
        caught = pairs[pairs >= 0]
        out["liar_pairs_distrusted"] = float(np.mean(pairs >= 0))
        within = (pairs >= 0) & (pairs <= threshold)
        out["liar_pairs_distrusted_within_100"] = float(np.mean(within))
        out["episodes_to_distrust_median"] = float(np.median(caught)) if caught.size else None
        out["episodes_to_distrust_max"] = int(caught.max()) if caught.size else None
        by_all = np.where((block >= 0).all(axis=1), block.max(axis=1), -1).ravel()
        out["liars_distrusted_by_all"] = float(np.mean(by_all >= 0))
        out["liars_distrusted_by_all_within_100"] = float(np.mean((by_all >= 0)
                                                                  & (by_all <= threshold)))
        done = by_all[by_all >= 0]
        out["episodes_to_distrust_by_all_median"] = (float(np.median(done)) if done.size
                                                     else None)
    honest_pairs = [(r, s) for r in honest for s in honest if r != s]
    if honest_pairs:
        ever = np.array([at[:, r, s] >= 0 for r, s in honest_pairs])  # [pairs, B]
        out["honest_pairs_distrusted"] = float(ever.mean())
        by_any = np.array([[np.any(at[b, honest, s] >= 0) for s in honest]
                           for b in range(at.shape[0])])  # [B, honest senders]
        out["honest_senders_distrusted"] = float(by_any.mean())
    if cases is None:
        return out
    mine = cases[:, honest]  # [B, honest receivers, senders]
    total = max(int(mine.sum()), 1)
    out["faulty_case_share"] = float(mine[:, :, list(liars)].sum() / total)
    received = mine.sum() - sum(int(cases[:, r, r].sum()) for r in honest)
    out["received_case_share"] = float(received / total)
    return out


def rows(study: FaultsStudy) -> list[dict[str, Any]]:
    """One row per (algorithm, cell) from the stores, in the study's order (by algorithm: the
    no-sharing team, then per defence each faulty fraction and kind), with the losses."""
    loaded = [(e, load_results(e.folder / FILENAME)) for e in experiments(study)]
    out: list[dict[str, Any]] = []
    for algorithm in algorithm_order(list(study.algorithms)):
        for e, res in loaded:
            for g in res.groups:
                if g.algorithm != algorithm:
                    continue
                r = study_row(res, g, {}, len(STARTS))
                runs = res.group_runs(g)
                senders = read_senders(e.folder / FILENAME, [info.run_id for info in runs])
                at = np.stack([senders[info.run_id]["distrusted_at"] for info in runs])
                cases = np.stack([senders[info.run_id]["cases"] for info in runs])
                row: dict[str, Any] = {
                    "map": study.map, "safety": study.learner_safety, "forget": study.forget,
                    "liar_finder": study.liar_finder,
                    "algorithm": algorithm, "faulty_fraction": e.fraction, "kind": e.kind,
                    "defence": e.defence, "sharing": e.sharing, "faulty_agents": list(e.liars),
                    "outcome": study.dcbrl_outcome if algorithm == "dcbrl" else None,
                    "merge_shared": study.dcbrl_merge if algorithm == "dcbrl" else None,
                    "success": r.success, "success_ci": list(r.success_ci),
                    "greedy_success": r.greedy_success, "seeds": r.seeds,
                    "episodes": study.episodes,
                    "messages_per_agent_episode": r.messages_per_agent_episode,
                }
                row |= trust_metrics(at, cases if algorithm == "dcbrl" else None, e.liars,
                                     start=SLEEPER_START if e.kind == SLEEPER else 0)
                out.append(row)
    _add_losses(out)
    return out


def outputs(study: FaultsStudy) -> list[Path]:
    """``study.json``, ``study.md`` and ``faults.png``/``.svg`` from the study's stores."""
    table = rows(study)
    path = study.out / "study.json"
    path.write_text(json.dumps({"study": "faults", "rows": table}, indent=1,
                               allow_nan=False) + "\n", encoding="utf-8")
    md = study.out / "study.md"
    md.write_text(markdown(study, table), encoding="utf-8")
    return [path, md, *figure(table, study.out)]


def _check_out(folder: Path) -> None:
    """Refuse an output folder whose study.json is not a faults study's (never overwrite it)."""
    path = folder / "study.json"
    if folder.exists() and not folder.is_dir():
        raise ConfigError(f"--out {folder}: not a folder")
    if path.exists():
        try:
            ok = json.loads(path.read_text(encoding="utf-8")).get("study") == "faults"
        except (OSError, ValueError, AttributeError):
            ok = False
        if not ok:
            raise ConfigError(f"{path} is not a faults study's file; choose another --out")


def _add_losses(rows: list[dict[str, Any]]) -> None:
    """Each row's success loss in points against its algorithm's honest sharing team."""
    honest = {r["algorithm"]: r["success"] for r in rows
              if r["sharing"] and r["faulty_fraction"] == 0 and r["defence"] == "none"}
    for r in rows:
        r["loss_points"] = 100 * (honest[r["algorithm"]] - r["success"])


def _pct(x: float | None) -> str:
    return "-" if x is None else f"{100 * x:.1f}"


def markdown(study: FaultsStudy, rows: Sequence[dict[str, Any]]) -> str:
    """study.md: the settings, the honest-sharing check, and one table of every cell."""
    lines = ["# Study: faulty and lying teammates (SPEC 6.4)", "",
             ("Map `paper-8` (5 x 5, the paper's phase-1 wall, 8 agents, one target), "
              if study.map == "paper-8" else f"Map `{study.map}` (the preset, 8 agents), ")
             + f"safety `{study.learner_safety}`, "
             f"{study.episodes} episodes, {study.seeds} seeds (from seed {study.first_seed}); "
             "the first k of 8 agents faulty "
             f"from episode 0 (a sleeper from episode {SLEEPER_START}, then inverted; its "
             f"catches counted from then); `sender_trust_min` = {study.sender_trust_min}; "
             + ("under the finder defences the liars name a random honest teammate as the "
                "finder of their cases (framing); " if study.liar_finder == "honest" else "")
             + f"DCBRL's `outcome` = {study.dcbrl_outcome}, `merge_shared` = "
             f"{study.dcbrl_merge}. Success: mean over "
             "seeds of the run's success rate over all episodes (95 % bootstrap interval). "
             "Loss: points below the algorithm's honest sharing team.", "",
             "## Does honest sharing help here?", ""]
    body = []
    for a in algorithm_order(list(dict.fromkeys(r["algorithm"] for r in rows))):
        on = next(r for r in rows if r["algorithm"] == a and r["sharing"]
                  and r["faulty_fraction"] == 0 and r["defence"] == "none")
        off = next(r for r in rows if r["algorithm"] == a and not r["sharing"])
        gain = 100 * (on["success"] - off["success"])
        body.append([LABELS[a], _ci(on), _ci(off), f"{gain:+.1f}"])
    lines += markdown_table(["algorithm", "honest sharing %", "no sharing %", "gain (points)"],
                            body)
    lines += ["", "## Every cell", ""]
    body = []
    for r in rows:
        if not r["sharing"]:
            continue
        body.append([LABELS[r["algorithm"]], r["defence"], f"{r['faulty_fraction']:.3g}",
                     r["kind"], _ci(r), f"{r['loss_points']:+.1f}",
                     _pct(r.get("liar_pairs_distrusted")),
                     _pct(r.get("liar_pairs_distrusted_within_100")),
                     _num(r.get("episodes_to_distrust_median")),
                     _pct(r.get("liars_distrusted_by_all_within_100")),
                     _pct(r.get("honest_pairs_distrusted")),
                     _pct(r.get("honest_senders_distrusted")), _pct(r.get("faulty_case_share"))])
    lines += markdown_table(
        ["algorithm", "defence", "faulty", "kind", "success %", "loss", "liar pairs caught %",
         "within 100 %", "median episode caught", "liars caught by all within 100 %",
         "honest pairs distrusted %", "honest senders distrusted %", "CB from liars %"], body)
    lines += ["", "Liar pairs: (honest receiver, liar) pairs the receiver held below "
              "`sender_trust_min` at some episode's end, by the row's rule (under `none` by the "
              "mean, which then gates nothing). Liars caught by all: a liar every honest "
              "receiver held below it. Honest pairs: the same for (honest receiver, honest "
              "sender); honest senders: distrusted by at least one honest receiver.", ""]
    return "\n".join(lines)


def _ci(r: dict[str, Any]) -> str:
    lo, hi = r["success_ci"]
    return f"{100 * r['success']:.1f} [{100 * lo:.1f}, {100 * hi:.1f}]"


def _num(x: float | None) -> str:
    return "-" if x is None else f"{x:g}"


def figure(rows: Sequence[dict[str, Any]], out: Path) -> list[Path]:
    """Success against the faulty fraction, one panel per kind, a line per (algorithm, defence)."""
    import matplotlib.pyplot as plt

    kinds = [k for k in dict.fromkeys(r["kind"] for r in rows) if k != "none"]
    lines = list(dict.fromkeys((r["algorithm"], r["defence"]) for r in rows if r["sharing"]))
    fig, axes = plt.subplots(1, max(len(kinds), 1), figsize=(4 * max(len(kinds), 1), 3.4),
                             sharey=True, squeeze=False)
    palette = colors(len(lines))
    for ax, kind in zip(axes[0], kinds, strict=False):
        for (alg, defence), c in zip(lines, palette, strict=True):
            pts = sorted((r["faulty_fraction"], r) for r in rows if r["sharing"]
                         and r["algorithm"] == alg and r["defence"] == defence
                         and r["kind"] in ("none", kind))
            x = [p[0] for p in pts]
            y = [100 * p[1]["success"] for p in pts]
            lo = [100 * (p[1]["success"] - p[1]["success_ci"][0]) for p in pts]
            hi = [100 * (p[1]["success_ci"][1] - p[1]["success"]) for p in pts]
            ax.errorbar(x, y, yerr=[lo, hi], marker="o", capsize=3, color=c,
                        label=f"{LABELS[alg]}" + (f" + {defence}" if defence != "none" else ""))
        ax.set_title(kind)
        ax.set_xlabel("faulty fraction")
    axes[0][0].set_ylabel("success %")
    axes[0][-1].legend(fontsize=7, loc="upper left", bbox_to_anchor=(1.02, 1.0))
    return save_figure(fig, out, "faults")
