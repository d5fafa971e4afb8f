"""The paper's experiment end to end: `dcbrl reproduce` against the same experiment as a plain loop.

What a user comparing tools runs first. Times the whole `dcbrl reproduce` process (4 algorithms x
--seeds x --episodes, default workers, training, store, report and figures; numba's cache warmed
by an untimed tiny reproduce first) against the same four learners as the plain Python loop of
`benchmarks/plain_loop.py` in one process, timed before and after each reproduce (--rounds of
them: the machine's speed drifts by up to a half between runs minutes apart, so each ratio is
against the mean of the two plain-loop rates around it), and prints each round's times,
agent-steps per second and ratio, then the median ratio. With --plain-seeds below --seeds the
plain loop's rate is measured on fewer seeds (its time for the reproduce's agent-steps is then
computed from its rate, stated so).

    python benchmarks/reproduce_vs_plain.py                # 30 seeds x 3000 episodes
    python benchmarks/reproduce_vs_plain.py --seeds 5 --plain-seeds 2
    python benchmarks/reproduce_vs_plain.py --plain-seeds 3 --rounds 5 --write-bytecode
"""

from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from dcbrl.envs.scenario import Scenario, load_scenario
from dcbrl.experiments.store import episodes_sql
from plain_loop import ALGORITHMS, run


def cpu_of_children() -> float:
    """User + system CPU seconds of the finished child processes so far."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def reproduce(out: Path, seeds: int, episodes: int | None, bytecode: bool) -> float:
    """Wall seconds of one `dcbrl reproduce` process into `out` (with `bytecode`, allowed to
    write and use Python's bytecode cache even if PYTHONDONTWRITEBYTECODE is set)."""
    argv = [sys.executable, "-m", "dcbrl.cli", "reproduce", "--out", str(out), "--seeds",
            str(seeds), "--no-progress"]
    if episodes is not None:
        argv += ["--episodes", str(episodes)]
    env = {k: v for k, v in os.environ.items()
           if not (bytecode and k == "PYTHONDONTWRITEBYTECODE")}
    t0 = time.perf_counter()
    subprocess.run(argv, check=True, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                   env=env)
    return time.perf_counter() - t0


def plain(sc: Scenario, seeds: int, episodes: int | None) -> tuple[float, int]:
    """(seconds, agent-steps) of the plain loop: the four learners, `seeds` seeds each."""
    t0 = time.perf_counter()
    steps = 0
    for algorithm in ALGORITHMS:
        for seed in range(seeds):
            steps += run(sc, seed, episodes, algorithm=algorithm).agent_steps
    return time.perf_counter() - t0, steps


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=None, help="default: the preset's 3000")
    ap.add_argument("--plain-seeds", type=int, default=None, help="default: --seeds")
    ap.add_argument("--rounds", type=int, default=1,
                    help="reproduces, each between two plain-loop measurements (the machine's "
                    "speed drifts: each ratio is against the mean rate of the two around it)")
    ap.add_argument("--write-bytecode", action="store_true",
                    help="let dcbrl's processes cache their bytecode (__pycache__) as an "
                    "installed package has, even when PYTHONDONTWRITEBYTECODE is set")
    args = ap.parse_args()
    if args.rounds < 1:
        ap.error("--rounds must be at least 1")
    plain_seeds = args.plain_seeds or args.seeds
    sc = load_scenario("paper")
    episodes = args.episodes or sc.total_episodes
    cache = ("bytecode cached" if args.write_bytecode or not os.environ.get(
        "PYTHONDONTWRITEBYTECODE") else "PYTHONDONTWRITEBYTECODE set: sources compiled per run")
    print(f"# 4 algorithms x {args.seeds} seeds x {episodes} episodes, paper preset, "
          f"{os.cpu_count()} CPUs, python {sys.version.split()[0]}, {cache}; the plain loop "
          f"on {plain_seeds} seeds per algorithm, before and after each reproduce")
    print("| round | reproduce s | reproduce CPU s | reproduce agent-steps/s | plain agent-steps/s "
          "(before, after) | plain loop's time for the same agent-steps, s | ratio | load |")
    print("| ---: | ---: | ---: | ---: | ---: | ---: | ---: | --- |")
    ratios = []
    with tempfile.TemporaryDirectory() as tmp:
        warm = reproduce(Path(tmp) / "warm", 1, 2, args.write_bytecode)
        print(f"warm-up (untimed): dcbrl reproduce --seeds 1 --episodes 2: {warm:.2f} s",
              file=sys.stderr)
        t_plain, plain_steps = plain(sc, plain_seeds, args.episodes)
        before = plain_steps / t_plain
        for k in range(args.rounds):
            out = Path(tmp) / f"paper-{k}"
            cpu0 = cpu_of_children()
            t_repro = reproduce(out, args.seeds, args.episodes, args.write_bytecode)
            cpu_repro = cpu_of_children() - cpu0
            with episodes_sql(out / "results.sqlite") as db:
                repro_steps = int(db.execute("SELECT SUM(steps) FROM episodes").fetchone()[0])
            t_plain, plain_steps = plain(sc, plain_seeds, args.episodes)
            after = plain_steps / t_plain
            r_plain = (before + after) / 2
            r_repro = repro_steps / t_repro
            ratios.append(r_repro / r_plain)
            load = " / ".join(f"{x:.2f}" for x in os.getloadavg())
            print(f"| {k + 1} | {t_repro:.2f} | {cpu_repro:.2f} | {r_repro:,.0f} | {r_plain:,.0f} "
                  f"({before:,.0f}, {after:,.0f}) | {repro_steps / r_plain:.1f} | "
                  f"{ratios[-1]:.2f}x | {load} |")
            before = after
    print(f"\nratio (agent-steps/s, reproduce / plain): {statistics.median(ratios):.2f}x median "
          f"of {len(ratios)} (range {min(ratios):.2f}-{max(ratios):.2f}x)")


if __name__ == "__main__":
    main()
