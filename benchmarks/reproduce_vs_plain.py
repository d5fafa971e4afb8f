"""The paper's experiment end to end: `dcbrl reproduce` against the same experiment as a plain loop.

What a user comparing tools runs first. Times the whole `dcbrl reproduce` process (4 algorithms x
--seeds x --episodes, default workers, training, store, report and figures; numba's cache warmed
by an untimed tiny reproduce first), then the same four learners as the plain Python loop of
`benchmarks/plain_loop.py`, one process, and prints both times, their agent-steps per second
and the ratio. With --plain-seeds below --seeds the plain loop's rate is measured on fewer
seeds (its time for all seeds is then its rate times the reproduce's agent-steps, stated so).

    python benchmarks/reproduce_vs_plain.py                # 30 seeds x 3000 episodes
    python benchmarks/reproduce_vs_plain.py --seeds 5 --plain-seeds 2
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).parent))

from dcbrl.envs.scenario import load_scenario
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=30)
    ap.add_argument("--episodes", type=int, default=None, help="default: the preset's 3000")
    ap.add_argument("--plain-seeds", type=int, default=None, help="default: --seeds")
    ap.add_argument("--write-bytecode", action="store_true",
                    help="let dcbrl's processes cache their bytecode (__pycache__) as an "
                    "installed package has, even when PYTHONDONTWRITEBYTECODE is set")
    args = ap.parse_args()
    plain_seeds = args.plain_seeds or args.seeds
    with tempfile.TemporaryDirectory() as tmp:
        warm = reproduce(Path(tmp) / "warm", 1, 2, args.write_bytecode)
        print(f"warm-up (untimed): dcbrl reproduce --seeds 1 --episodes 2: {warm:.2f} s",
              file=sys.stderr)
        out = Path(tmp) / "paper"
        load_before, cpu0 = os.getloadavg(), cpu_of_children()
        t_repro = reproduce(out, args.seeds, args.episodes, args.write_bytecode)
        cpu_repro = cpu_of_children() - cpu0
        with episodes_sql(out / "results.sqlite") as db:
            repro_steps = int(db.execute("SELECT SUM(steps) FROM episodes").fetchone()[0])
    sc = load_scenario("paper")
    t0 = time.perf_counter()
    plain_steps = 0
    for algorithm in ALGORITHMS:
        for seed in range(plain_seeds):
            plain_steps += run(sc, seed, args.episodes, algorithm=algorithm).agent_steps
    t_plain = time.perf_counter() - t0
    load_after = os.getloadavg()
    r_repro, r_plain = repro_steps / t_repro, plain_steps / t_plain
    scaled = "" if plain_seeds == args.seeds else (
        f" ({plain_seeds} seeds measured; {repro_steps / r_plain:.1f} s at its rate for the "
        "reproduce's agent-steps)")
    episodes = args.episodes or sc.total_episodes
    cache = ("bytecode cached" if args.write_bytecode or not os.environ.get(
        "PYTHONDONTWRITEBYTECODE") else "PYTHONDONTWRITEBYTECODE set: sources compiled per run")
    print(f"# 4 algorithms x {args.seeds} seeds x {episodes} episodes, paper preset, "
          f"{os.cpu_count()} CPUs, python {sys.version.split()[0]}, {cache}")
    print("| | seconds | agent-steps | agent-steps/s |")
    print("| --- | ---: | ---: | ---: |")
    print(f"| dcbrl reproduce (whole process, default workers; {cpu_repro:.2f} s of CPU) | "
          f"{t_repro:.2f} | {repro_steps:,} | {r_repro:,.0f} |")
    print(f"| plain Python loop (one process){scaled} | {t_plain:.2f} | {plain_steps:,} | "
          f"{r_plain:,.0f} |")
    print(f"\nratio (agent-steps/s, reproduce / plain): {r_repro / r_plain:.2f}x")
    print("1/5/15-min load before the reproduce: " + " / ".join(f"{x:.2f}" for x in load_before)
          + "; after the plain loop: " + " / ".join(f"{x:.2f}" for x in load_after))


if __name__ == "__main__":
    main()
