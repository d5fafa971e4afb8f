"""Queries per second of similarity RETRIEVE (`dcbrl.cbr.similarity`), one query per call from a
nopython loop, single thread: how the training kernel would call it.

Rows, for case bases of 100, 1 000 and 10 000 cases:

- ``continuous``: keys and queries uniform in [0, 1]^10, weights 1; brute force
  (`nearest_brute`), and numba-kdtree's KDTree (if importable: ``pip install numba-kdtree``) on
  the same weighted L1 (keys and queries scaled by the weights, p = 1), whose build time per
  case base is printed as well;
- ``features``: distinct grid feature vectors (`dcbrl.envs.features`, D = 11, max distance 8,
  decoded from random distinct codes) with the default range weights; queries either drawn from
  the stored keys (``hits``) or uniform over the whole feature space (``random``, mostly misses);
  brute force, the exact-code index with the lattice walk on every miss, and `nearest` as it
  chooses (the walk only where ball * BALL_COST <= C).

Target (issue 14): >= 1 M queries per second on a 1 000-case base in 10 dimensions.
Run on demand: ``PYTHONPATH=src .venv/bin/python benchmarks/retrieval.py`` (``--quick``: fewer
queries). The machine is usually shared: compare rows of one run.
"""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Callable
from typing import Any

import numba
import numpy as np

from dcbrl.cbr.similarity import (
    BALL_COST,
    ball_size,
    lattice_of,
    nearest,
    nearest_brute,
    range_weights,
    theta_bound,
)
from dcbrl.envs.features import FeatureLayout

try:
    from numba_kdtree import KDTree
except ImportError:  # optional: only for the comparison rows
    KDTree = None


@numba.njit
def brute_loop(keys: Any, present: Any, weights: Any, queries: Any, theta: float) -> int:
    s = 0
    for i in range(queries.shape[0]):
        s += nearest_brute(keys, present, weights, queries[i], theta)[0]
    return s


@numba.njit
def index_loop(keys: Any, present: Any, weights: Any, queries: Any, codes: Any, theta: float,
               slot_of: Any, lattice: Any, ball: int) -> int:
    s = 0
    for i in range(queries.shape[0]):
        s += nearest(keys, present, weights, queries[i], theta, codes[i], slot_of, lattice,
                     ball)[0]
    return s


if KDTree is not None:
    @numba.njit
    def kd_build(scaled: Any, reps: int) -> int:
        s = 0
        for _ in range(reps):
            s += KDTree(scaled, leafsize=10).size
        return s

    @numba.njit
    def kd_loop(scaled: Any, queries: Any, bound: float) -> int:
        tree = KDTree(scaled, leafsize=10)
        s = 0
        for i in range(queries.shape[0]):
            _, idx, _ = tree.query(queries[i : i + 1], k=1, p=1, distance_upper_bound=bound)
            s += idx[0, 0]
        return s


def rate(fn: Callable[..., int], args: tuple[Any, ...], n: int, repeats: int = 3) -> float:
    """Best of `repeats` of queries per second (after one warm-up run that compiles)."""
    fn(*args)
    best = np.inf
    for _ in range(repeats):
        t = time.perf_counter()
        fn(*args)
        best = min(best, time.perf_counter() - t)
    return n / best


def n_queries(size: int, quick: bool) -> int:
    budget = 2e7 if quick else 2e8
    return int(min(200_000, max(5_000, budget / (size * 10))))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="100,1000,10000")
    parser.add_argument("--quick", action="store_true")
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    rng = np.random.default_rng(0)
    rows: list[tuple[str, int, int, str, str, float, str]] = []
    print("compiling ...", file=sys.stderr)

    for size in sizes:  # continuous, D = 10
        d = 10
        keys = rng.random((d, size), dtype=np.float32)
        present = np.ones(size, dtype=bool)
        w = np.ones(d, dtype=np.float32)
        n = n_queries(size, args.quick)
        queries = rng.random((n, d), dtype=np.float32)
        for theta in (0.5, np.inf):
            qps = rate(brute_loop, (keys, present, w, queries, theta), n)
            rows.append(("continuous", size, d, f"{theta:g}", "brute force", qps, ""))
            if KDTree is not None:
                scaled = np.ascontiguousarray((keys * w[:, None]).T)
                sq = np.ascontiguousarray(queries * w)
                bound = theta_bound(theta) if np.isfinite(theta) else np.inf
                qps = rate(kd_loop, (scaled, sq, bound), n)
                kd_build(scaled, 1)
                reps = max(1, 20_000 // size)
                t = time.perf_counter()
                kd_build(scaled, reps)
                build_us = (time.perf_counter() - t) / reps * 1e6
                rows.append(("continuous", size, d, f"{theta:g}", "numba-kdtree", qps,
                             f"build {build_us:.0f} us"))

    layout = FeatureLayout(32, 32, max_distance=8)
    w = range_weights(layout.start, layout.start + layout.nvec - 1)
    lattice = lattice_of(layout.start, layout.nvec)
    for size in sizes:  # grid features, D = 11
        codes = rng.choice(layout.size, size=size, replace=False)
        keys = np.ascontiguousarray(layout.decode(codes).astype(np.float32).T)
        present = np.ones(size, dtype=bool)
        slot_of = np.full(layout.size, -1, dtype=np.int32)
        slot_of[codes] = np.arange(size)
        n = n_queries(size, args.quick)
        for mix in ("hits", "random"):
            q_codes = (rng.choice(codes, size=n) if mix == "hits"
                       else rng.integers(0, layout.size, size=n))
            queries = layout.decode(q_codes).astype(np.float32)
            hit = float(np.isin(q_codes, codes).mean())
            for theta in (0.0, 1.0, 2.0):
                ball = int(ball_size(lattice, w, theta, 1 << 20))
                note = f"exact hits {hit:.0%}, ball {ball}"
                qps = rate(brute_loop, (keys, present, w, queries, theta), n)
                rows.append((f"features/{mix}", size, 11, f"{theta:g}", "brute force", qps, note))
                qps = rate(index_loop, (keys, present, w, queries, q_codes, theta, slot_of,
                                        lattice, 1), n)
                rows.append((f"features/{mix}", size, 11, f"{theta:g}",
                             "exact code + lattice walk", qps, note))
                qps = rate(index_loop, (keys, present, w, queries, q_codes, theta, slot_of,
                                        lattice, ball), n)
                rows.append((f"features/{mix}", size, 11, f"{theta:g}",
                             f"nearest (walk if ball * {BALL_COST} <= C)", qps, note))

    print("| data | cases | D | theta | method | M queries/s | note |")
    print("| --- | ---: | ---: | ---: | --- | ---: | --- |")
    for data, size, d, theta_s, method, qps, note in rows:
        print(f"| {data} | {size} | {d} | {theta_s} | {method} | {qps / 1e6:.3f} | {note} |")
    if KDTree is None:
        print("\n(numba-kdtree not installed: no kd-tree rows)")


if __name__ == "__main__":
    main()
