"""Ready-made studies beyond the paper: ``dcbrl study channel`` and ``dcbrl study team-size``.

Each study is one or more ordinary experiments run through `execute` (the CLI's plan -> backend ->
store -> report path), so it uses every backend, resumes after an interruption (finished runs are
skipped) and leaves a normal results folder per experiment. The study's own figure and table
(``study.md``) are then made from the stores, never from memory.

- ``channel``: the four algorithms under channel faults, as one experiment whose ``[channel]``
  sweeps ``delay`` x ``drop`` as a full grid (default {0, 1, 2, 5, 10} x {0, 0.1, 0.3, 0.5},
  20 variants per algorithm). A full grid rather than two one-dimensional sweeps: the two slices
  the figure shows (success against delay without loss, against loss without delay) are part of
  it, the table adds every combination (does loss hurt more when messages are also late?), and
  on the small paper preset the 2.5 x cost is affordable. ``study.md`` gives success, messages
  and bytes per successful episode for every (algorithm, delay, drop).
- ``team-size``: N agents for N in ``--sizes`` (default 2, 4, 8, 16, 32, 64), each N its own
  scenario (agents at a lander, targets round-robin) and its own experiment in ``out/nN/``;
  the study table and figure aggregate success, steps to success, messages per agent per episode
  and wall time per agent-step over the N. See ``docs/studies.md``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")

import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from dcbrl.cli import _positive
from dcbrl.envs.generate import scenario_toml, with_team_size  # noqa: E402
from dcbrl.envs.scenario import ScenarioError, load_scenario, parse_scenario  # noqa: E402
from dcbrl.experiments import stats  # noqa: E402
from dcbrl.experiments.config import ConfigError, ExperimentConfig  # noqa: E402
from dcbrl.experiments.plots import DPI, GroupData  # noqa: E402
from dcbrl.experiments.report import STORE, Results, load_results, summary_rows  # noqa: E402
from dcbrl.learners import ALGORITHMS  # noqa: E402
from dcbrl.learners.params import LABELS  # noqa: E402

Execute = Callable[[ExperimentConfig, Path | None, Path, argparse.Namespace], int]
AddBackend = Callable[[argparse.ArgumentParser], None]

DELAYS = (0, 1, 2, 5, 10)
DROPS = (0.0, 0.1, 0.3, 0.5)
SIZES = (2, 4, 8, 16, 32, 64)
#: Largest team size accepted (the issue's "up to 64 agents"; memory grows with N x cells).
MAX_AGENTS = 64
#: The team-size map [ours]: 32 x 32, a crater field (seed 3, discs of radius 1 until 8 % of the
#: grid is covered), the lander at the centre, 4 targets 8 cells north, east, south and west.
LANDER = (16, 16)
TARGET_DISTANCE = 8


# ---- option parsing ------------------------------------------------------------------------------


def _list(kind: Callable[[str], float], what: str, low: float, high: float | None) -> Any:
    """An argparse type: comma-separated distinct values of `kind` in [low, high]."""

    def parse(text: str) -> list[Any]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"{text!r}: give at least one {what}")
        values: list[Any] = []
        for t in items:
            try:
                v = kind(t)
            except ValueError:
                raise argparse.ArgumentTypeError(f"{t!r} is not a valid {what}") from None
            if (isinstance(v, float) and not math.isfinite(v)) or v < low or (
                high is not None and v > high
            ):
                bound = f"in [{low:g}, {high:g}]" if high is not None else f">= {low:g}"
                raise argparse.ArgumentTypeError(f"{what} {t} must be {bound}")
            values.append(v)
        if len(set(values)) != len(values):
            raise argparse.ArgumentTypeError(f"{text!r}: a {what} is repeated")
        return values

    return parse


def add_study_commands(sub: Any, add_backend: AddBackend, execute: Execute) -> None:
    """Add ``study channel`` and ``study team-size`` to the CLI's subparsers `sub`."""
    p = sub.add_parser("study", help="run a ready-made study (channel faults, team size)",
                       description="Studies beyond the paper; see docs/studies.md. Each resumes "
                       "if stopped and writes study.md and its figure into --out.")
    ssub = p.add_subparsers(dest="study_command", required=True, metavar="STUDY")

    q = ssub.add_parser("channel", help="success under channel delay x drop, four algorithms",
                        description="The four algorithms under every (delay, drop) of a full "
                        "grid; one experiment, one store in --out.")
    q.add_argument("--scenario", default="paper", help="preset or scenario TOML (default paper)")
    q.add_argument("--seeds", type=_positive, default=10, help="seeds per variant (default 10)")
    q.add_argument("--episodes", type=_positive, default=None,
                   help="episodes per run (default: the scenario's phases summed)")
    q.add_argument("--delays", type=_list(int, "delay", 0, None), default=list(DELAYS),
                   help="comma-separated delays in steps (default 0,1,2,5,10)")
    q.add_argument("--drops", type=_list(float, "drop", 0.0, 1.0), default=list(DROPS),
                   help="comma-separated drop probabilities (default 0,0.1,0.3,0.5)")
    q.add_argument("--out", default="results/study-channel",
                   help="output folder (default results/study-channel)")
    add_backend(q)
    q.set_defaults(func=lambda args: study_channel(args, execute))

    q = ssub.add_parser("team-size", help="success and cost against the number of agents",
                        description="N agents at a lander on a 32 x 32 crater map (or on "
                        "--scenario), one experiment per N in --out/nN, then aggregated.")
    q.add_argument("--sizes", type=_list(int, "team size", 1, MAX_AGENTS), default=list(SIZES),
                   help=f"comma-separated team sizes, 1..{MAX_AGENTS} (default 2,4,8,16,32,64)")
    q.add_argument("--scenario", default=None,
                   help="base scenario (preset or TOML): its grid, phases and targets, with N "
                   "agents around agent 0's start (default: the built-in 32 x 32 lander map)")
    q.add_argument("--seeds", type=_positive, default=5, help="seeds per (N, algorithm), default 5")
    q.add_argument("--episodes", type=_positive, default=None,
                   help="episodes per run (default 2000 on the built-in map, else the "
                   "scenario's phases summed)")
    q.add_argument("--out", default="results/study-team-size",
                   help="output folder (default results/study-team-size)")
    add_backend(q)
    q.set_defaults(func=lambda args: study_team_size(args, execute))


# ---- shared ------------------------------------------------------------------------------------


def _iv(x: stats.Interval, scale: float = 1.0, digits: int = 1, pct: bool = False) -> str:
    if not math.isfinite(x.mean):
        return "n/a"
    unit = " %" if pct else ""
    return (f"{scale * x.mean:.{digits}f}{unit} [{scale * x.low:.{digits}f}, "
            f"{scale * x.high:.{digits}f}]")


def _row_iv(row: dict[str, Any], key: str) -> stats.Interval:
    return stats.Interval(row[key], row[f"{key}_low"], row[f"{key}_high"], row[f"{key}_n"])


def _table(header: Sequence[str], body: Sequence[Sequence[str]]) -> list[str]:
    return [
        "| " + " | ".join(header) + " |",
        "| " + " | ".join("---" for _ in header) + " |",
        *("| " + " | ".join(r) + " |" for r in body),
    ]


def _colors(n: int) -> list[Any]:
    cmap = plt.get_cmap("tab10")
    return [cmap(i % cmap.N) for i in range(n)]


def _errorbar(ax: Any, x: Sequence[float], ivs: Sequence[stats.Interval], scale: float,
              **kw: Any) -> None:
    m = np.array([scale * iv.mean for iv in ivs])
    lo = np.array([scale * (iv.mean - iv.low) for iv in ivs])
    hi = np.array([scale * (iv.high - iv.mean) for iv in ivs])
    ax.errorbar(np.asarray(x, dtype=float), m, yerr=np.nan_to_num(np.vstack([lo, hi])),
                marker="o", capsize=3, **kw)


def _save(fig: Any, out: Path, stem: str) -> list[Path]:
    paths = [out / f"{stem}.png", out / f"{stem}.svg"]
    fig.savefig(paths[0], dpi=DPI, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    plt.close(fig)
    return paths


def _algorithm_order(names: Sequence[str]) -> list[str]:
    order = list(LABELS)
    return sorted(dict.fromkeys(names), key=lambda a: (order.index(a) if a in order else 99, a))


# ---- study channel -----------------------------------------------------------------------------


def study_channel(args: argparse.Namespace, execute: Execute) -> int:
    """Run (or resume) the channel study into ``--out``, then write its figure and study.md."""
    out = Path(args.out)
    config = ExperimentConfig(
        name="study-channel", scenario=args.scenario, seeds=args.seeds, episodes=args.episodes,
        out=str(out), channel={"delay": list(args.delays), "drop": list(args.drops)},
        algorithms={name: {} for name in ALGORITHMS},
    )
    rc = execute(config, None, out, args)
    for path in channel_outputs(out):
        print(path)
    return rc


@dataclass(frozen=True)
class _Cell:
    """One (algorithm, delay, drop) of the channel grid, summarised over seeds."""

    algorithm: str
    delay: float
    drop: float
    row: dict[str, Any]
    group: GroupData


def _channel_cells(res: Results) -> list[_Cell]:
    rows = summary_rows(res)
    cells = []
    for g, row in zip(res.groups, rows, strict=True):
        v = g.variant
        if "channel.delay" not in v or "channel.drop" not in v:
            raise ConfigError(f"{res.path}: not a channel study store (runs lack a "
                              "channel.delay x channel.drop variant)")
        delay, drop = v["channel.delay"], v["channel.drop"]
        assert isinstance(delay, int | float) and isinstance(drop, int | float)
        cells.append(_Cell(g.algorithm, float(delay), float(drop), row, g))
    return cells


def channel_outputs(out: Path) -> list[Path]:
    """``channel.png``/``.svg`` and ``study.md`` of a channel study folder, from its store."""
    res = load_results(out / STORE)
    cells = _channel_cells(res)
    algos = _algorithm_order([c.algorithm for c in cells])
    delays = sorted({c.delay for c in cells})
    drops = sorted({c.drop for c in cells})
    by_key = {(c.algorithm, c.delay, c.drop): c for c in cells}
    base_drop, base_delay = drops[0], delays[0]

    fig, axes = plt.subplots(1, 2, figsize=(11, 4.4), layout="constrained")
    for algo, color in zip(algos, _colors(len(algos)), strict=True):
        label = LABELS.get(algo, algo)
        xs = [d for d in delays if (algo, d, base_drop) in by_key]
        _errorbar(axes[0], xs, [by_key[(algo, d, base_drop)].group.success_interval()
                                for d in xs], 100, color=color, label=label)
        xs = [p for p in drops if (algo, base_delay, p) in by_key]
        _errorbar(axes[1], xs, [by_key[(algo, base_delay, p)].group.success_interval()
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
    n_seeds = sorted({c.row["seeds"] for c in cells})
    fig.suptitle(f"Channel study, scenario {res.scenario_name}: success rate over all episodes, "
                 f"mean over {'/'.join(map(str, n_seeds))} seeds, 95 % percentile bootstrap "
                 f"interval ({stats.RESAMPLES} resamples)", fontsize=9)
    written = _save(fig, out, "channel")

    episodes = sorted({r.episodes for r in res.runs})
    lines = [
        f"# Channel study: scenario `{res.scenario_name}`",
        "",
        f"Made from `{STORE}`: {len(res.runs)} finished runs, {len(algos)} algorithms x "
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
            cells_d = [by_key.get((algo, d, p)) for p in drops]
            body.append([f"{d:g}"] + [_iv(_row_iv(c.row, "success"), 100, 1, True)
                                      if c else "n/a" for c in cells_d])
        lines += _table(["delay \\ drop", *(f"{p:g}" for p in drops)], body)
        lines.append("")
    lines += ["## Every variant", ""]
    body = []
    for algo in algos:
        for d in delays:
            for p in drops:
                c = by_key.get((algo, d, p))
                if c is None:
                    continue
                body.append([
                    LABELS.get(algo, algo), f"{d:g}", f"{p:g}", str(c.row["seeds"]),
                    _iv(_row_iv(c.row, "success"), 100, 2, True),
                    _iv(_row_iv(c.row, "messages_per_episode"), 1, 1),
                    _iv(_row_iv(c.row, "messages_per_success"), 1, 1),
                    _iv(_row_iv(c.row, "bytes_per_success"), 1, 0),
                ])
    lines += _table(["algorithm", "delay", "drop", "seeds", "success [95 % CI]",
                     "messages / episode", "messages / successful ep.",
                     "bytes / successful ep."], body)
    channels = sorted({json.dumps(r.channel, sort_keys=True) for r in res.runs})
    lines += ["", f"Channel configs stored: {len(channels)}.", "",
              f"![channel]({written[0].name})", ""]
    md = out / "study.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    return [*written, md]


# ---- study team-size ---------------------------------------------------------------------------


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


def _team_base(args: argparse.Namespace) -> tuple[dict[str, Any], tuple[int, int], int | None]:
    """(base scenario mapping, lander cell, episodes per run or None for the scenario's)."""
    if args.scenario is None:
        episodes = args.episodes or 2000
        return lander_map(episodes), LANDER, None
    try:
        sc = load_scenario(args.scenario)
    except ScenarioError as err:
        raise ConfigError(f"--scenario: {err}") from None
    start = sc.agents[0].start
    return sc.model_dump(mode="json"), (start[0], start[1]), args.episodes


def study_team_size(args: argparse.Namespace, execute: Execute) -> int:
    """Run (or resume) one experiment per team size into ``--out/nN``, then aggregate."""
    out = Path(args.out)
    base, lander, episodes = _team_base(args)
    plans: list[tuple[int, Path, ExperimentConfig]] = []
    for n in args.sizes:  # validate every scenario before running any
        try:
            data = with_team_size(base, n, lander)
            data["name"] = f"{base.get('name', 'custom')}-n{n}"
            parse_scenario(data, f"team size {n}")
        except (ScenarioError, ValueError) as err:
            raise ConfigError(f"team size {n}: {err}") from None
        folder = out / f"n{n}"
        plans.append((n, folder, ExperimentConfig(
            name=f"study-team-size n={n}", scenario=str((folder / "scenario.toml").resolve()),
            seeds=args.seeds, episodes=episodes, out=str(folder),
            algorithms={name: {} for name in ALGORITHMS},
        )))
        folder.mkdir(parents=True, exist_ok=True)
        text = scenario_toml(data)
        path = folder / "scenario.toml"
        if not path.is_file() or path.read_text(encoding="utf-8") != text:
            path.write_text(text, encoding="utf-8")
    rc = 0
    for n, folder, config in plans:
        print(f"team size {n}: {folder}", file=sys.stderr)
        rc = max(rc, execute(config, None, folder, args))
    for path in team_size_outputs(out, [n for n, _, _ in plans]):
        print(path)
    return rc


def _team_rows(out: Path, sizes: Sequence[int]) -> list[dict[str, Any]]:
    """One row per (N, algorithm): intervals over seeds of the study's metrics."""
    rows = []
    for n in sizes:
        res = load_results(out / f"n{n}" / STORE)
        for g, row in zip(res.groups, summary_rows(res), strict=True):
            wall = {r.seed: r.wall_seconds for r in res.group_runs(g)}
            per_step = [wall[r.seed] / max(float(np.sum(r.arrays["steps"])), 1.0)
                        for r in g.runs]
            per_agent = [float(np.mean(r.arrays["messages"])) / n for r in g.runs]
            steps = [stats.steps_to_success(r.arrays["steps"], r.arrays["success"]) / n
                     for r in g.runs]
            rows.append({
                "n": n, "algorithm": g.algorithm, "seeds": len(g.runs),
                "success": g.success_interval(),
                "steps_total": _row_iv(row, "steps_to_success"),
                "steps_agent": stats.bootstrap_mean(steps),
                "messages_agent": stats.bootstrap_mean(per_agent),
                "wall_us": stats.bootstrap_mean([1e6 * w for w in per_step]),
                "wall_run": stats.bootstrap_mean(list(wall.values())),
                "episodes": sorted({r.episodes for r in res.runs}),
                "scenario": res.scenario_name,
            })
    return rows


def team_size_outputs(out: Path, sizes: Sequence[int]) -> list[Path]:
    """``team-size.png``/``.svg`` and ``study.md`` aggregating the stores in ``out/nN``."""
    rows = _team_rows(out, sizes)
    algos = _algorithm_order([r["algorithm"] for r in rows])
    panels = [("success", 100.0, "success rate (%)", "(a) success rate"),
              ("steps_agent", 1.0, "steps per agent", "(b) steps to success per agent"),
              ("messages_agent", 1.0, "messages per agent per episode", "(c) messages"),
              ("wall_us", 1.0, "µs per agent-step", "(d) wall time per agent-step")]
    fig, axes = plt.subplots(1, 4, figsize=(18, 4.4), layout="constrained")
    for algo, color in zip(algos, _colors(len(algos)), strict=True):
        mine = sorted((r for r in rows if r["algorithm"] == algo), key=lambda r: r["n"])
        for ax, (key, scale, _, _) in zip(axes, panels, strict=True):
            _errorbar(ax, [r["n"] for r in mine], [r[key] for r in mine], scale, color=color,
                      label=LABELS.get(algo, algo))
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
    n_seeds = sorted({r["seeds"] for r in rows})
    fig.suptitle(f"Team-size study ({rows[0]['scenario'].rsplit('-n', 1)[0]}): mean over "
                 f"{'/'.join(map(str, n_seeds))} seeds, 95 % percentile bootstrap intervals",
                 fontsize=9)
    written = _save(fig, out, "team-size")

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
        f"Episodes per run: {', '.join(str(e) for e in rows[0]['episodes'])}.",
        "",
    ]
    body = []
    for algo in algos:
        for r in sorted((r for r in rows if r["algorithm"] == algo), key=lambda r: r["n"]):
            body.append([
                LABELS.get(algo, algo), str(r["n"]), str(r["seeds"]),
                _iv(r["success"], 100, 2, True), _iv(r["steps_total"], 1, 1),
                _iv(r["steps_agent"], 1, 1), _iv(r["messages_agent"], 1, 2),
                _iv(r["wall_us"], 1, 2), _iv(r["wall_run"], 1, 1),
            ])
    lines += _table(["algorithm", "N", "seeds", "success [95 % CI]", "steps to success (total)",
                     "steps to success / agent", "messages / agent / episode",
                     "µs / agent-step", "wall s / run"], body)
    lines += ["", f"![team size]({written[0].name})", ""]
    md = out / "study.md"
    md.write_text("\n".join(lines), encoding="utf-8")
    return [*written, md]
