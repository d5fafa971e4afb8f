"""Reference counts the compiled loop makes: numba's NRT_incref / NRT_decref calls per step and
per episode of the paper preset, counted with gdb breakpoints (needs ``gdb`` on the PATH).

numba counts a reference (a call and an atomic operation) for every array a variable binds; in
the per-step code each one costs more than the step's own arithmetic. perf cannot name numba's
code, so this counts the calls themselves: a child process warms `train` (numba's cache),
writes the addresses of NRT_incref / NRT_decref and of `run_world`, and waits; gdb attaches,
breaks on both functions, records each call's return address (the call site, as an offset into
`run_world`'s code) and lets one world of E episodes run. A call site hit about once per step
is a per-step count, about once per episode (or per agent and episode) a per-episode one.

    python benchmarks/refcounts.py                      # MA-QL and DCBRL, 1 world x 100 episodes
    python benchmarks/refcounts.py --algorithms dcbrl --episodes 50

Slow (every call stops in gdb): seconds per 10 000 counts.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

CHILD = r"""
import json, os, sys, time
from dcbrl.envs.scenario import load_scenario
from dcbrl.experiments import loop
from dcbrl.learners import make_params
from numba.core.runtime import nrt
alg, episodes, out = sys.argv[1], int(sys.argv[2]), sys.argv[3]
sc = load_scenario("paper")
loop.train(sc, alg, make_params(alg), [0, 1], 2)  # compile or load
cres = next(iter(loop.run_world.overloads.values()))
lib = nrt.rtsys._library
info = {"kernel": cres.library.get_pointer_to_function(cres.fndesc.llvm_func_name),
        "incref": lib.get_pointer_to_function("NRT_incref"),
        "decref": lib.get_pointer_to_function("NRT_decref"), "pid": os.getpid()}
with open(out + ".tmp", "w") as f:
    json.dump(info, f)
os.replace(out + ".tmp", out)
while not os.path.exists(out + ".go"):
    time.sleep(0.1)
time.sleep(2)  # gdb's breakpoints are in
r = loop.train(sc, alg, make_params(alg), [0], episodes)
print(json.dumps({"agent_steps": int(r.records.steps.sum()), "episodes": episodes}))
"""

GDB = r"""
import collections, json, os
import gdb
info = json.load(open(os.environ["REFCOUNT_INFO"]))
counts = collections.Counter()
class Count(gdb.Breakpoint):
    def __init__(self, where, kind):
        super().__init__(f"*{where}", internal=True)
        self.kind = kind
    def stop(self):
        sp = int(gdb.parse_and_eval("$sp"))
        ret = int(gdb.parse_and_eval(f"*(unsigned long*){sp}"))
        counts[f"{self.kind} {ret - info['kernel']:#x}"] += 1
        return False
Count(info["incref"], "inc")
Count(info["decref"], "dec")
open(os.environ["REFCOUNT_INFO"] + ".go", "w").close()
gdb.execute("continue")
json.dump(counts, open(os.environ["REFCOUNT_OUT"], "w"))
"""


def count(algorithm: str, episodes: int, folder: Path) -> tuple[Counter[str], dict[str, int]]:
    """Calls per call site of one world of `episodes` episodes, and its agent-steps."""
    info = folder / f"{algorithm}.json"
    child = subprocess.Popen([sys.executable, "-c", CHILD, algorithm, str(episodes), str(info)],
                             stdout=subprocess.PIPE, text=True)
    while not info.exists():
        if child.poll() is not None:
            raise SystemExit(f"the {algorithm} child exited ({child.returncode})")
        time.sleep(0.2)
    pid = json.loads(info.read_text())["pid"]
    script = folder / "count.py"
    script.write_text(GDB)
    out = folder / f"{algorithm}.counts.json"
    env = {**os.environ, "REFCOUNT_INFO": str(info), "REFCOUNT_OUT": str(out)}
    subprocess.run(["gdb", "-p", str(pid), "-batch", "-x", str(script)], env=env,
                   stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, check=False)
    stdout, _ = child.communicate()
    return Counter(json.loads(out.read_text())), json.loads(stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--algorithms", default="ma-ql,dcbrl")
    ap.add_argument("--episodes", type=int, default=100)
    args = ap.parse_args()
    if shutil.which("gdb") is None:
        raise SystemExit("gdb is not on the PATH")
    print("| algorithm | episodes | agent-steps | calls | per episode | call sites "
          "(hit >= once per episode) |")
    print("| --- | ---: | ---: | ---: | ---: | ---: |")
    with tempfile.TemporaryDirectory() as tmp:
        for algorithm in args.algorithms.split(","):
            counts, run = count(algorithm, args.episodes, Path(tmp))
            total = sum(counts.values())
            repeated = sum(1 for n in counts.values() if n >= args.episodes)
            print(f"| {algorithm} | {run['episodes']} | {run['agent_steps']} | {total} | "
                  f"{total / run['episodes']:.1f} | {repeated} |")
            for site, n in counts.most_common(12):
                if n >= args.episodes:
                    print(f"|   {site} | | | {n} | {n / run['episodes']:.1f} | |",
                          file=sys.stderr)


if __name__ == "__main__":
    main()
