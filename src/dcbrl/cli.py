"""The `dcbrl` command line: it parses, validates and calls the library; nothing more.

Bad input (a missing or invalid file, an unknown algorithm or parameter, a negative count, an
unwritable folder, a store of another experiment) prints one clear message and exits with
status 2, without a traceback and without touching what is stored.
"""

from __future__ import annotations

import argparse
import contextlib
import gc
import os
import sys
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from dcbrl.errors import InputError

EXIT_BAD_INPUT = 2
EXIT_FAILED_JOBS = 1
EXIT_INTERRUPTED = 130


class UsageError(InputError):
    """A command-line value that is wrong; the message says which."""


def _positive(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value <= 0:
        raise argparse.ArgumentTypeError(f"{value} must be positive")
    return value


def _add_backend(p: argparse.ArgumentParser) -> None:
    g = p.add_argument_group("execution")
    g.add_argument("--backend", choices=["local", "processes", "ray"], default="local",
                   help="local: threads of this process (default; the compiled kernel runs "
                   "without the GIL); processes: a local process pool; ray: Ray (needs "
                   "dcbrl[ray])")
    g.add_argument("--workers", type=_positive, default=None,
                   help="parallel jobs: threads or processes (default: the number of cores; "
                   "1 runs the jobs one after another in this thread)")
    g.add_argument("--address", default=None,
                   help="Ray cluster address (default: $RAY_ADDRESS, else a local instance)")
    g.add_argument("--chunk", type=_positive, default=None,
                   help="seeds per job, run one after another in one process "
                   "(default: the config's, 5)")
    g.add_argument("--no-progress", action="store_true", help="hide the progress bar")


# ---- commands ------------------------------------------------------------------------------------
def cmd_scenario_show(args: argparse.Namespace) -> int:
    from dcbrl.envs.scenario import load_scenario

    sc = load_scenario(args.scenario)
    print(f"scenario {sc.name}: {sc.description}".rstrip(": "))
    print(f"{sc.height} x {sc.width} grid, {sc.n_agents} agents, {len(sc.phases)} phases, "
          f"max {sc.max_steps} steps, observation {sc.options.observation!r}, "
          f"{sc.n_actions} actions")
    paths = sc.shortest_paths()
    for p, phase in enumerate(sc.phases):
        lengths = ", ".join(f"agent {i}: {d}" for i, d in enumerate(paths[p]))
        print(f"\nphase {p + 1} (episodes {sc.phase_starts[p]}..."
              f"{sc.phase_starts[p] + phase.episodes - 1}), shortest paths: {lengths}")
        print(sc.ascii(p))
    return 0


def cmd_scenario_check(args: argparse.Namespace) -> int:
    from dcbrl.envs.scenario import load_scenario

    sc = load_scenario(Path(args.file))
    print(f"{args.file}: valid scenario {sc.name!r} ({sc.height} x {sc.width}, "
          f"{sc.n_agents} agents, {len(sc.phases)} phases, shortest paths {sc.shortest_paths()})")
    return 0


def cmd_scenario_list(args: argparse.Namespace) -> int:
    from dcbrl.envs.scenario import load_scenario, preset_names

    for name in preset_names():
        print(f"{name:14s} {load_scenario(name).description}")
    return 0


def cmd_warmup(args: argparse.Namespace) -> int:
    from dcbrl.envs.resolve import load_any_scenario
    from dcbrl.experiments.warmup import warm
    from dcbrl.learners import ALGORITHMS

    names = args.scenario or ["paper"]
    scenarios = [(name, load_any_scenario(name if not name.endswith(".toml") else Path(name)))
                 for name in names]
    algorithms = args.algorithms or list(ALGORITHMS)
    unknown = [a for a in algorithms if a not in ALGORITHMS]
    if unknown:
        print(f"dcbrl warmup: unknown algorithm {unknown[0]!r} (one of {', '.join(ALGORITHMS)})",
              file=sys.stderr)
        return 2
    warm(scenarios, algorithms, say=lambda line: print(line, flush=True), dtype=args.dtype)
    return 0


def cmd_params(args: argparse.Namespace) -> int:
    from dcbrl.learners.params import parameters_markdown

    print(parameters_markdown())
    return 0


def _execution(args: argparse.Namespace) -> Any:
    from dcbrl.experiments.runner import Execution

    return Execution(backend=args.backend, workers=args.workers, address=args.address,
                     chunk=args.chunk, show_progress=not args.no_progress)


def _print_outcome(outcome: Any) -> int:
    """Print what `run_experiment` did (stderr) and the files it wrote (stdout)."""
    for line in outcome.describe():
        print(line, file=sys.stderr)
    for path in outcome.written:
        print(path)
    return EXIT_FAILED_JOBS if outcome.summary.failures else 0


def cmd_reproduce(args: argparse.Namespace) -> int:
    from dcbrl.experiments.report_helper import started  # first: the helper forks before the rest

    with started() as report:
        from dcbrl.experiments.config import parse_config
        from dcbrl.experiments.runner import run_experiment

        config = parse_config(
            {"name": "paper", "scenario": "paper", "seeds": args.seeds, "episodes": args.episodes,
             "out": str(args.out), "eval_every": args.eval_every,
             "eval_episodes": args.eval_episodes}, "reproduce",
        )
        return _print_outcome(run_experiment(config, Path(args.out), _execution(args),
                                             report=report))


def cmd_run(args: argparse.Namespace) -> int:
    from dcbrl.experiments.report_helper import started  # first: the helper forks before the rest

    with started() as report:
        from dcbrl.experiments.config import load_config
        from dcbrl.experiments.runner import run_experiment

        config = load_config(args.experiment)
        out = Path(args.out) if args.out else Path(config.out)
        return _print_outcome(run_experiment(config, out, _execution(args),
                                             Path(args.experiment).parent, report=report))


def _given(args: argparse.Namespace, names: Sequence[str]) -> dict[str, Any]:
    """The study options given on the command line (the rest take the study's defaults)."""
    values = {name: getattr(args, name) for name in names}
    given = {k: (tuple(v) if isinstance(v, list) else v) for k, v in values.items()
             if v is not None}
    if args.out is not None:
        given["out"] = Path(args.out)
    return given


def _print_study(outcome: Any) -> int:
    for experiment in outcome.experiments:
        _print_outcome(experiment)
    for path in outcome.written:
        print(path)
    return EXIT_FAILED_JOBS if outcome.failed else 0


def cmd_study_channel(args: argparse.Namespace) -> int:
    from dcbrl.experiments.studies import channel

    study = channel.ChannelStudy.parse(
        _given(args, ["scenario", "seeds", "episodes", "delays", "drops"]))
    return _print_study(channel.run(study, _execution(args)))


def cmd_study_team_size(args: argparse.Namespace) -> int:
    from dcbrl.experiments.studies import team_size

    study = team_size.TeamSizeStudy.parse(
        _given(args, ["sizes", "scenario", "seeds", "episodes"]))
    return _print_study(team_size.run(study, _execution(args)))


def cmd_study_safety(args: argparse.Namespace) -> int:
    from dcbrl.experiments.studies import safety

    study = safety.SafetyStudy.parse(_given(args, [
        "maps", "sizes", "variants", "algorithms", "seeds", "episodes", "eval_every",
        "eval_episodes"]))
    return _print_study(safety.run(study, _execution(args)))


def cmd_study_faults(args: argparse.Namespace) -> int:
    from dcbrl.experiments.studies import faults

    given = _given(args, ["seeds", "first_seed", "episodes", "fractions", "kinds", "defences",
                           "outcome", "map", "safety", "merge_shared", "forget", "liar_finder",
                           "algorithms"])
    if args.quick:  # the quick preset, then what was given
        base = faults.FaultsStudy.quick(given.get("out", faults.FaultsStudy().out))
        given = {**dict(base), **given}
    study = faults.FaultsStudy.parse(given)
    return _print_study(faults.run(study, _execution(args)))


def cmd_report(args: argparse.Namespace) -> int:
    from dcbrl.experiments.report import build_report
    from dcbrl.limits import check_path_text

    for path in build_report(check_path_text(args.folder, "results folder")):
        print(path)
    return 0


def cmd_export(args: argparse.Namespace) -> int:
    from dcbrl.experiments.export import export
    from dcbrl.limits import check_path_text
    from dcbrl.results import load

    folder = check_path_text(args.folder, "results folder")
    out = check_path_text(args.out, "--out") if args.out else folder / "export"
    for path in export(load(folder), args.format, out):
        print(path)
    return 0


def cmd_compare(args: argparse.Namespace) -> int:
    from dcbrl.experiments.compare import compare
    from dcbrl.limits import check_path_text

    folders = [check_path_text(f, "results folder") for f in args.folders]
    for path in compare(folders, check_path_text(args.out, "--out"), metric=args.metric,
                        reference=args.reference):
        print(path)
    return 0


def cmd_migrate(args: argparse.Namespace) -> int:
    from dcbrl.experiments.lock import writer_lock
    from dcbrl.experiments.store import migrate
    from dcbrl.limits import check_path_text

    folder = check_path_text(args.folder, "results folder")
    # a writer of the folder: refused while another dcbrl writes into it (a missing folder is
    # migrate's own refusal, "no results store here")
    with writer_lock(folder) if folder.is_dir() else contextlib.nullcontext():
        runs = migrate(folder)
    print(f"{folder}: {runs} runs converted to store schema 3", file=sys.stderr)
    return 0


def cmd_replay(args: argparse.Namespace) -> int:
    from dcbrl.experiments.replay import replay

    replay(Path(args.team), phase=args.phase, gif=Path(args.gif) if args.gif else None,
           delay=args.delay, greedy=not args.explore, scenario=args.scenario)
    return 0


# ---- parser --------------------------------------------------------------------------------------
def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="dcbrl",
        description="Decentralized case-based reasoning and reinforcement learning (DCBRL) "
        "for teams of explorers on dynamic grid worlds.",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("reproduce", help="run the paper's experiment end to end",
                       description="The paper preset, the four algorithms, N seeds, 3000 episodes; "
                       "writes results.sqlite, figure2.png/svg and report.md. Resumes if stopped. "
                       "Greedy evaluation (SPEC 6.1) is on: it plays extra episodes without "
                       "exploration and leaves the training records unchanged.")
    p.add_argument("--seeds", type=_positive, default=30, help="number of seeds (default 30)")
    p.add_argument("--episodes", type=_positive, default=None,
                   help="episodes per run (default: the preset's 3000)")
    p.add_argument("--eval-every", dest="eval_every", type=_positive, default=100,
                   help="greedy evaluation after every k episodes (default 100)")
    p.add_argument("--eval-episodes", dest="eval_episodes", type=_nonnegative, default=5,
                   help="greedy evaluation episodes each time, 0 for none (default 5)")
    p.add_argument("--out", default="results/paper", help="output folder (default results/paper)")
    _add_backend(p)
    p.set_defaults(func=cmd_reproduce)

    p = sub.add_parser("run", help="run an experiment from a TOML file",
                       description="Run a user's experiment (see docs/experiments.md); same "
                       "outputs as reproduce. Resumes if stopped.")
    p.add_argument("experiment", help="experiment TOML file")
    p.add_argument("--out", default=None, help="output folder (default: the file's `out`)")
    _add_backend(p)
    p.set_defaults(func=cmd_run)

    p = sub.add_parser("report", help="rebuild figure and report from a results folder",
                       description="Rebuild figure2.png/svg and report.md from results.sqlite.")
    p.add_argument("folder", help="results folder holding results.sqlite")
    p.set_defaults(func=cmd_report)

    p = sub.add_parser("export", help="the runs, episodes and evaluations as CSV, Parquet or "
                       "marl-eval JSON", description="Write a results folder's runs, episodes "
                       "and greedy evaluations as tidy tables (csv, parquet: runs, episodes, "
                       "evaluations) or in marl-eval's JSON layout, into a folder of files with "
                       "a manifest; a file dcbrl did not write there is never replaced "
                       "(docs/results-store.md).")
    p.add_argument("folder", help="results folder holding results.sqlite")
    p.add_argument("--format", required=True, choices=("csv", "parquet", "marl-eval"),
                   help="csv (standard library), parquet (needs dcbrl[parquet]) or marl-eval")
    p.add_argument("--out", default=None, help="the export folder (default FOLDER/export)")
    p.set_defaults(func=cmd_export)

    p = sub.add_parser("compare", help="aggregate metrics (IQM, optimality gap, probability of "
                       "improvement, profiles) across result folders",
                       description="Each results store in the folders (a folder's own, or every "
                       "one below a study's folder) is a task; per algorithm, over its tasks: "
                       "IQM, mean, median, optimality gap with stratified bootstrap intervals, "
                       "performance profiles and the probability of improvement of the "
                       "reference over each other algorithm (Agarwal et al. 2021). Writes "
                       "compare.md, compare.html, compare.png/svg and compare.json.")
    p.add_argument("folders", nargs="+", help="results folders or study folders")
    p.add_argument("--metric", default="success",
                   choices=("success", "success_last", "greedy_success"),
                   help="each run's score: training success rate (default), over the last "
                   "quarter of the episodes, or greedy evaluation success")
    p.add_argument("--reference", default=None,
                   help="the algorithm compared with each other (default: DCBRL)")
    p.add_argument("--out", default="compare", help="output folder (default ./compare)")
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("migrate", help="convert a results folder's store to the current schema",
                       description="Convert results.sqlite of schema 2 (one row per episode) to "
                       "schema 3 (one array per run and field), in place and in one "
                       "transaction, so that runs can be added to it again; dcbrl report reads "
                       "both without converting (docs/results-store.md).")
    p.add_argument("folder", help="results folder holding results.sqlite")
    p.set_defaults(func=cmd_migrate)

    p = sub.add_parser("replay", help="watch a trained team play an episode",
                       description="Play one episode with a saved team (a .npz from a results "
                       "folder's teams/) in the terminal, optionally saving an animated GIF.")
    p.add_argument("team", help="team file (.npz)")
    p.add_argument("--phase", type=_positive, default=None,
                   help="obstacle phase to play, 1-based (default: the last)")
    p.add_argument("--scenario", default=None,
                   help="play on another scenario (same grid size and agents) instead")
    p.add_argument("--gif", default=None, help="also save the episode as an animated GIF")
    p.add_argument("--delay", type=float, default=0.3, help="seconds between frames (0: none)")
    p.add_argument("--explore", action="store_true",
                   help="act as in training (epsilon, p_cb) instead of greedily")
    p.set_defaults(func=cmd_replay)

    p = sub.add_parser("scenario", help="show, check or list scenarios")
    ssub = p.add_subparsers(dest="scenario_command", required=True, metavar="ACTION")
    q = ssub.add_parser("show", help="print each phase's grid and shortest path lengths")
    q.add_argument("scenario", help="preset name (e.g. paper) or scenario TOML file")
    q.set_defaults(func=cmd_scenario_show)
    q = ssub.add_parser("check", help="validate a scenario file (exit 0 valid, 2 invalid)")
    q.add_argument("file", help="scenario TOML file")
    q.set_defaults(func=cmd_scenario_check)
    q = ssub.add_parser("list", help="list the presets")
    q.set_defaults(func=cmd_scenario_list)

    p = sub.add_parser("params", help="print every learner parameter with default and source")
    p.add_argument("--markdown", action="store_true", help="Markdown (the default format)")
    p.set_defaults(func=cmd_params)

    p = sub.add_parser("warmup", help="compile the training kernels ahead (a cluster image)",
                       description="Compile, or find in the cache, the training kernel of each "
                       "scenario and algorithm, one line per kernel: for a container image or a "
                       "Ray worker's start-up, so that the first run trains at once. The cache "
                       "folder is $DCBRL_CACHE_DIR (else ~/.cache/dcbrl); a warm cache may then "
                       "be read-only.")
    p.add_argument("--scenario", action="append", default=None,
                   help="preset name or scenario TOML file, repeatable (default: paper)")
    p.add_argument("--algorithms", type=_names("algorithm"), default=None,
                   help="comma-separated algorithms (default: all four)")
    p.add_argument("--dtype", choices=("float64", "float32"), default="float64",
                   help="the Q-tables' precision, part of a kernel's types (default: float64)")
    p.set_defaults(func=cmd_warmup)

    _add_studies(sub)
    return parser


def _numbers(kind: Callable[[str], float], what: str) -> Callable[[str], list[float]]:
    """An argparse type: comma-separated numbers of `kind` (the study checks their range)."""

    def parse(text: str) -> list[float]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"{text!r}: give at least one {what}")
        try:
            return [kind(t) for t in items]
        except ValueError:
            raise argparse.ArgumentTypeError(f"{text!r}: not a list of {what}s") from None

    return parse


def _names(what: str) -> Callable[[str], list[str]]:
    """An argparse type: comma-separated names (the study checks that it knows them)."""

    def parse(text: str) -> list[str]:
        items = [t.strip() for t in text.split(",") if t.strip()]
        if not items:
            raise argparse.ArgumentTypeError(f"{text!r}: give at least one {what}")
        return items

    return parse


def _nonnegative(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a whole number") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"{value} must be >= 0")
    return value


def _add_studies(sub: Any) -> None:
    """The `study` commands; their defaults (stated in the help) are the studies' dataclasses'."""
    p = sub.add_parser("study", help="run a ready-made study (channel, team-size, safety, "
                       "transfer, faults)",
                       description="Studies beyond the paper (docs/studies.md): channel (delay "
                       "and drop of the messages), team-size (the number of agents), safety (the "
                       "extensions of SPEC 6), transfer (a trained team on unseen maps) and "
                       "faults (faulty and lying teammates, docs/faults.md). Each writes "
                       "study.md, study.json and its figure into --out; all but transfer resume "
                       "if stopped.")
    ssub = p.add_subparsers(dest="study_command", required=True, metavar="STUDY")

    q = ssub.add_parser("channel", help="success under channel delay x drop, four algorithms",
                        description="The four algorithms under every (delay, drop) of a full "
                        "grid; one experiment, one store in --out.")
    q.add_argument("--scenario", help="preset or scenario TOML (default paper)")
    q.add_argument("--seeds", type=_positive, help="seeds per variant (default 10)")
    q.add_argument("--episodes", type=_positive,
                   help="episodes per run (default: the scenario's phases summed)")
    q.add_argument("--delays", type=_numbers(int, "delay"),
                   help="comma-separated delays in steps (default 0,1,2,5,10)")
    q.add_argument("--drops", type=_numbers(float, "drop"),
                   help="comma-separated drop probabilities (default 0,0.1,0.3,0.5)")
    q.add_argument("--out", help="output folder (default results/study-channel)")
    _add_backend(q)
    q.set_defaults(func=cmd_study_channel)

    q = ssub.add_parser("team-size", help="success and cost against the number of agents",
                        description="N agents at a lander on a 32 x 32 crater map (or on "
                        "--scenario), one experiment per N in --out/nN, then aggregated.")
    q.add_argument("--sizes", type=_numbers(int, "team size"),
                   help="comma-separated team sizes, 1..64 (default 2,4,8,16,32,64)")
    q.add_argument("--scenario",
                   help="base scenario (preset or TOML): its grid, phases and targets, with N "
                   "agents around agent 0's start (default: the built-in 32 x 32 lander map)")
    q.add_argument("--seeds", type=_positive, help="seeds per (N, algorithm), default 5")
    q.add_argument("--episodes", type=_positive,
                   help="episodes per run (default 2000 on the built-in map, else the "
                   "scenario's phases summed)")
    q.add_argument("--out", help="output folder (default results/study-team-size)")
    _add_backend(q)
    q.set_defaults(func=cmd_study_team_size)

    q = ssub.add_parser(
        "safety", help="the paper's rules against each extension of SPEC 6, and all combined",
        description="On lander-32, mars-crater and the team-size maps: the paper's sharing "
        "rules, scoped on-success sharing, safety sensed / learned, epsilon decay, DCBRL's own "
        "outcome and all combined, four algorithms, greedy evaluation on; one experiment per "
        "(map, variant) in --out/<map>/<variant>. Variants: paper, scoped, sensed, learned, "
        "decay, own, all-learned, all-sensed (docs/studies.md).")
    q.add_argument("--maps", type=_names("map"),
                   help="comma-separated maps (default lander-32,mars-crater,team-size)")
    q.add_argument("--sizes", type=_numbers(int, "team size"),
                   help="team sizes of the team-size maps, 1..64 (default 2,4,8,16,32,64)")
    q.add_argument("--variants", type=_names("variant"),
                   help="comma-separated variants (default: all eight)")
    q.add_argument("--algorithms", type=_names("algorithm"),
                   help="comma-separated algorithms (default dcbrl,ma-ql,ma-lql,ma-hql)")
    q.add_argument("--seeds", type=_positive, help="seeds per experiment (default 5)")
    q.add_argument("--episodes", type=_positive,
                   help="episodes per run (default: 2000 on the lander maps, 4000 on "
                   "mars-crater)")
    q.add_argument("--eval-every", dest="eval_every", type=_positive,
                   help="greedy evaluation after every k episodes (default 100)")
    q.add_argument("--eval-episodes", dest="eval_episodes", type=_nonnegative,
                   help="greedy evaluation episodes each time, 0 for none (default 5)")
    q.add_argument("--out", help="output folder (default results/study-safety)")
    _add_backend(q)
    q.set_defaults(func=cmd_study_safety)

    # ---- study transfer (the features engineer's block; studies/transfer.py) ----
    q = ssub.add_parser("transfer", help="carry a trained team to unseen crater maps",
                        description="Train on crater maps of the lander family, then compare the "
                        "carried team with learning from scratch on unseen maps, cells and "
                        "features, four algorithms (trains in-process, does not resume).")
    q.add_argument("--train-maps", type=_numbers(int, "generator seed"),
                   help="crater generator seeds of the training maps (default 11,12,13,14)")
    q.add_argument("--test-maps", type=_numbers(int, "generator seed"),
                   help="generator seeds of the unseen maps (default 101,102,103)")
    q.add_argument("--train-episodes", type=_positive, help="episodes per training map (500)")
    q.add_argument("--episodes", type=_positive, help="episodes on each unseen map (200)")
    q.add_argument("--seeds", type=_positive, help="seeds (default 5)")
    q.add_argument("--agents", type=_positive, help="agents at the lander, 1..64 (default 8)")
    q.add_argument("--out", help="output folder (default results/study-transfer)")

    def cmd_study_transfer(args: argparse.Namespace) -> int:
        from dcbrl.experiments.studies import transfer

        names = ["train_maps", "test_maps", "train_episodes", "episodes", "seeds", "agents"]
        study = transfer.TransferStudy.parse(_given(args, names))
        return _print_study(transfer.run(study, lambda line: print(line, file=sys.stderr)))

    q.set_defaults(func=cmd_study_transfer)

    # ---- study faults (the faults engineer's block; studies/faults.py) ----
    q = ssub.add_parser("faults", help="success with faulty and lying teammates (SPEC 6.4)",
                        description="The four algorithms on an 8-agent map with the first k "
                        "agents faulty, every fault kind, DCBRL under each sender_trust defence; "
                        "see docs/faults.md.")
    q.add_argument("--seeds", type=_positive, help="seeds per cell (default 20)")
    q.add_argument("--first-seed", dest="first_seed", type=int,
                   help="the first seed (default 0): a second set of seeds for the same cells")
    q.add_argument("--episodes", type=_positive, help="episodes per run (default 1000)")
    q.add_argument("--fractions", type=_numbers(float, "fraction"),
                   help="comma-separated faulty fractions k/8 (default 0,0.125,0.25,0.5)")
    q.add_argument("--kinds", type=lambda t: [k.strip() for k in t.split(",")],
                   help="comma-separated fault kinds (default silent,random-cases,inverted,"
                   "inflated; also sleeper: inverted from episode 300)")
    q.add_argument("--map", choices=("paper-8", "ridge-8", "mars-crater", "lander-32"),
                   help="the 8-agent map (default paper-8; ridge-8 is made for the study; the "
                   "presets run with safe actions, DCBRL with outcome own and merge_shared "
                   "always)")
    q.add_argument("--forget", type=float, help="the reputation's forgetting factor per "
                   "episode, sender_trust_forget (default 1: never forget)")
    q.add_argument("--merge-shared", dest="merge_shared", choices=("on-success", "always"),
                   help="DCBRL's merge of shared cases (default on-success on paper-8, always "
                   "on the presets)")
    q.add_argument("--safety", choices=("none", "sensed", "learned"),
                   help="every learner's safety, SPEC 6.3 (default none on paper-8, sensed on "
                   "the presets)")
    q.add_argument("--defences", type=lambda t: [k.strip() for k in t.split(",")],
                   help="comma-separated sender_trust defences (default none,beta,beta-bound,"
                   "beta-agree,beta-median,beta-filter; also beta-finder, beta-finder-both, "
                   "beta-finder-purge, beta-finder-first, beta-finder-signed; "
                   "beta-agree and the finder defences are DCBRL's only)")
    q.add_argument("--outcome", choices=("team", "own"),
                   help="whose outcome DCBRL learns from, SPEC 6.6 (default team on paper-8, "
                   "own on the presets)")
    q.add_argument("--algorithms", type=_names("algorithm"),
                   help="comma-separated algorithms (default dcbrl,ma-ql,ma-lql,ma-hql)")
    q.add_argument("--liar-finder", dest="liar_finder", choices=("self", "honest"),
                   help="under the finder defences, the finder the liars' cases name (default "
                   "self; honest: a random honest teammate, framing)")
    q.add_argument("--quick", action="store_true",
                   help="a small study: 2 seeds x 60 episodes, faulty fractions 0 and 0.25, "
                   "inverted, DCBRL and MA-QL (the options given still apply)")
    q.add_argument("--out", help="output folder (default results/study-faults)")
    _add_backend(q)
    q.set_defaults(func=cmd_study_faults)


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    func: Callable[[argparse.Namespace], int] = args.func
    from dcbrl.experiments.interrupts import catch_interrupts

    with catch_interrupts() as interrupts:
        try:
            code = func(args)
        except (InputError, UsageError) as err:  # every bad-input error derives from InputError
            print(f"dcbrl: error: {err}", file=sys.stderr)
            return EXIT_BAD_INPUT  # (bad input is said as such, interrupted or not)
        except KeyboardInterrupt:
            interrupts.seen = True
            code = EXIT_INTERRUPTED
        except BrokenPipeError:
            os._exit(0)
    if interrupts.seen:  # (also one a finalizer swallowed)
        print("\ndcbrl: interrupted; finished runs are stored, run the same command to resume",
              file=sys.stderr)
        return EXIT_INTERRUPTED
    return code


def entry() -> int:
    """The ``dcbrl`` console script: `main` on the process's arguments, then a quick exit.

    The interpreter's last garbage collection at exit walks every object numba's compiler and
    the kernels' cache made (about half a second after a run); `gc.freeze` moves them out of
    its reach. Everything dcbrl writes is closed before `main` returns, and objects freed by
    their reference counts still are; only the walk for cycles is skipped."""
    code = main()
    gc.freeze()
    return code


if __name__ == "__main__":
    sys.exit(entry())
