"""Statistics of the results: per-seed metrics, bootstrap intervals over seeds, smoothing.

Everything here is a small pure function of NumPy arrays, so that the report and the figures
compute each number in exactly one place and the tests can check each on hand-made arrays.

The unit of replication is the seed (one independent run): a metric is first computed per seed
from that run's episodes, then summarised over seeds by its mean and a 95 % percentile bootstrap
interval of that mean (seeds resampled with replacement, a fixed generator seed so that a report
is reproducible). Episodes within a run are not independent, so they are never resampled.
"""

from __future__ import annotations

import functools
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

#: Resamples of the bootstrap of scalar metrics (success rate, steps, ...).
RESAMPLES = 10_000
#: Resamples of the per-episode bootstrap bands of the learning curves (cheaper: one per episode).
CURVE_RESAMPLES = 2_000
#: Seed of the bootstrap's generator: the same store always gives the same intervals.
BOOTSTRAP_SEED = 20240601
#: Confidence level of every interval.
LEVEL = 0.95
#: Default smoothing window of the learning curves, in episodes.
WINDOW = 50
#: Fraction of a run's last episodes over which `success_last` is measured (the last 500 of 2000
#: episodes, say).
LAST_FRACTION = 0.25
#: Per-episode counts beyond the paper's, reported as means per episode when the records hold
#: them: obstacle hits, and choices the safety mask changed (SPEC 6.3).
EXTRA_COUNTS = ("hits", "interventions")
#: Upper bound of the elements of one bootstrap block (memory stays ~100 MB at most).
_BLOCK = 4_000_000

FloatArray = NDArray[np.float64]


@dataclass(frozen=True)
class Interval:
    """A mean over seeds with its bootstrap interval; `n` is the number of seeds that had a value.

    Seeds whose metric is undefined (NaN, e.g. steps to success of a run that never succeeded)
    are left out, and `n` says how many remained. With n == 0 every field is NaN; with n == 1 the
    interval is the single value (a bootstrap of one value cannot show any spread).
    """

    mean: float
    low: float
    high: float
    n: int


# ---- smoothing -------------------------------------------------------------------------------


def moving_average(
    values: ArrayLike,
    window: int,
    *,
    centred: bool = False,
    breaks: Sequence[int] = (),
) -> FloatArray:
    """Moving average along the last axis, ignoring NaN; windows are cut at the edges and breaks.

    Trailing (default): the value at episode e is the mean of episodes e-window+1 .. e, so a curve
    at e only uses the past, as a learner would see it. Centred: episodes e-window//2 ..
    e+(window-1)//2. Near the start, the end and around a break (the first episode index of a new
    segment, e.g. a phase change) the window is truncated to the episodes inside the segment, so a
    drop after a phase change is not smeared backwards or averaged with the previous phase. NaN
    entries (e.g. steps of failed episodes) are skipped: the mean is over the finite entries in the
    window, and NaN where the window has none.
    """
    if window < 1:
        raise ValueError(f"window must be >= 1, got {window}")
    x = np.asarray(values, dtype=np.float64)
    n = x.shape[-1]
    finite = np.isfinite(x)
    zeros = np.zeros((*x.shape[:-1], 1))
    csum = np.concatenate([zeros, np.cumsum(np.where(finite, x, 0.0), axis=-1)], axis=-1)
    ccnt = np.concatenate([zeros, np.cumsum(finite, axis=-1, dtype=np.float64)], axis=-1)
    e = np.arange(n)
    if centred:
        lo, hi = e - window // 2, e + (window - 1) // 2 + 1
    else:
        lo, hi = e - window + 1, e + 1
    cuts = np.array(sorted({0, n, *(b for b in breaks if 0 < b < n)}))
    seg = np.searchsorted(cuts, e, side="right") - 1
    lo = np.maximum(lo, cuts[seg])
    hi = np.minimum(hi, cuts[seg + 1])
    total = csum[..., hi] - csum[..., lo]
    count = ccnt[..., hi] - ccnt[..., lo]
    with np.errstate(invalid="ignore", divide="ignore"):
        out: FloatArray = np.where(count > 0, total / np.maximum(count, 1.0), np.nan)
    return out


def phase_breaks(phase: ArrayLike) -> list[int]:
    """Episode indices where the phase differs from the previous episode's (the phase changes)."""
    p = np.asarray(phase)
    return [int(i) for i in np.flatnonzero(p[1:] != p[:-1]) + 1]


# ---- per-seed metrics ------------------------------------------------------------------------


def _mean(values: FloatArray) -> float:
    return float(np.mean(values)) if values.size else float("nan")


def success_rate(success: ArrayLike) -> float:
    """Successful episodes / all episodes (the paper's success rate); NaN without episodes."""
    return _mean(np.asarray(success, dtype=np.float64))


def success_rate_per_phase(success: ArrayLike, phase: ArrayLike, n_phases: int) -> FloatArray:
    """Success rate of each phase 0..n_phases-1 (NaN for a phase without episodes)."""
    s = np.asarray(success, dtype=np.float64)
    p = np.asarray(phase)
    return np.array([_mean(s[p == k]) for k in range(n_phases)])


def steps_to_success(steps: ArrayLike, success: ArrayLike) -> float:
    """Mean total steps of the successful episodes only (failures excluded); NaN if none."""
    st = np.asarray(steps, dtype=np.float64)
    return _mean(st[np.asarray(success, dtype=bool)])


def steps_to_success_per_phase(
    steps: ArrayLike, success: ArrayLike, phase: ArrayLike, n_phases: int
) -> FloatArray:
    """Mean total steps of the successful episodes of each phase (NaN where none succeeded)."""
    st = np.asarray(steps, dtype=np.float64)
    ok = np.asarray(success, dtype=bool)
    p = np.asarray(phase)
    return np.array([_mean(st[ok & (p == k)]) for k in range(n_phases)])


def per_episode(values: ArrayLike) -> float:
    """Mean of a per-episode count (messages, bytes) over all episodes."""
    return _mean(np.asarray(values, dtype=np.float64))


def per_successful_episode(values: ArrayLike, success: ArrayLike) -> float:
    """Mean of a per-episode count over the successful episodes only (NaN if none)."""
    v = np.asarray(values, dtype=np.float64)
    return _mean(v[np.asarray(success, dtype=bool)])


def case_base_size(cb_size: ArrayLike) -> tuple[float, float]:
    """(final, mean) case-base size: after the last episode, and averaged over all episodes."""
    c = np.asarray(cb_size, dtype=np.float64)
    if not c.size:
        return float("nan"), float("nan")
    return float(c[-1]), float(c.mean())


def steps_of_successes(steps: ArrayLike, success: ArrayLike) -> FloatArray:
    """Steps per episode with failed episodes set to NaN (the input of the steps curve)."""
    return np.where(np.asarray(success, dtype=bool), np.asarray(steps, dtype=np.float64), np.nan)


def success_last(success: ArrayLike, fraction: float = LAST_FRACTION) -> float:
    """Success rate over the last `fraction` of the episodes (at least one episode)."""
    s = np.asarray(success, dtype=np.float64)
    if not s.size:
        return float("nan")
    return _mean(s[s.size - max(1, int(round(fraction * s.size))):])


def greedy_metrics(success: ArrayLike, phase: ArrayLike, n_phases: int) -> dict[str, float]:
    """Greedy success (SPEC 6.1) of one run's evaluation episodes: ``greedy_success`` over all of
    them and ``greedy_success_phase_k`` over those played in phase k (NaN where none was)."""
    out = {"greedy_success": success_rate(success)}
    for k, v in enumerate(success_rate_per_phase(success, phase, n_phases)):
        out[f"greedy_success_phase_{k}"] = float(v)
    return out


def seed_metrics(
    *,
    phase: ArrayLike,
    success: ArrayLike,
    team_return: ArrayLike,
    steps: ArrayLike,
    messages: ArrayLike,
    bytes_: ArrayLike,
    cb_size: ArrayLike,
    n_phases: int,
) -> dict[str, float]:
    """Every metric of one run (one seed) from its episode arrays, keyed by metric name.

    Keys: ``success``, ``success_last`` (the last `LAST_FRACTION` of the episodes),
    ``success_phase_k``, ``steps_to_success``, ``steps_to_success_phase_k``,
    ``team_return``, ``messages_per_episode``, ``messages_per_success``, ``bytes_per_episode``,
    ``bytes_per_success``, ``cb_final``, ``cb_mean`` (k = 0-based phase).
    """
    out = {
        "success": success_rate(success),
        "success_last": success_last(success),
        "steps_to_success": steps_to_success(steps, success),
        "team_return": per_episode(team_return),
        "messages_per_episode": per_episode(messages),
        "messages_per_success": per_successful_episode(messages, success),
        "bytes_per_episode": per_episode(bytes_),
        "bytes_per_success": per_successful_episode(bytes_, success),
    }
    out["cb_final"], out["cb_mean"] = case_base_size(cb_size)
    for k, v in enumerate(success_rate_per_phase(success, phase, n_phases)):
        out[f"success_phase_{k}"] = float(v)
    for k, v in enumerate(steps_to_success_per_phase(steps, success, phase, n_phases)):
        out[f"steps_to_success_phase_{k}"] = float(v)
    return out


# ---- intervals over seeds --------------------------------------------------------------------


def _resample_counts(n: int, resamples: int, rng: np.random.Generator) -> FloatArray:
    """[resamples, n] how often each of n seeds is drawn in each bootstrap resample."""
    idx = rng.integers(0, n, size=(resamples, n))
    flat = (idx + n * np.arange(resamples)[:, None]).ravel()
    return np.bincount(flat, minlength=resamples * n).reshape(resamples, n).astype(np.float64)


@functools.lru_cache(maxsize=64)
def _draws(n: int, resamples: int, seed: int) -> FloatArray:
    """`_resample_counts` from a fresh generator of `seed`, computed once per (n, resamples,
    seed): every metric of a report draws the same resamples of its seeds (read-only)."""
    counts = _resample_counts(n, resamples, np.random.default_rng(seed))
    counts.setflags(write=False)
    return counts


def bootstrap_mean(
    values: ArrayLike,
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> Interval:
    """Mean over seeds and its percentile bootstrap interval (seeds resampled with replacement).

    Non-finite values are dropped first. The resample means are computed at once as a matrix
    product of the draw counts with the values (vectorised, no Python loop over resamples).
    """
    x = np.asarray(values, dtype=np.float64).ravel()
    x = x[np.isfinite(x)]
    n = x.size
    if n == 0:
        return Interval(float("nan"), float("nan"), float("nan"), 0)
    mean = float(x.mean())
    if n == 1:
        return Interval(mean, mean, mean, 1)
    means = _draws(n, resamples, seed) @ x / n
    lo, hi = np.quantile(means, [(1 - level) / 2, (1 + level) / 2])
    return Interval(mean, float(lo), float(hi), n)


def _row_quantiles(a: FloatArray, q: Sequence[float]) -> list[FloatArray]:
    """Linear-interpolation quantiles of each row of `a`, ignoring NaN (NaN if all are).

    The same definition as ``numpy.quantile(method="linear")`` on the finite values of each
    row, vectorised (``numpy.nanquantile`` loops in Python). Rows without NaN (most) need only
    the order statistics next to each quantile: a partition along contiguous memory, not a sort.
    """
    width = a.shape[1]
    k = np.isfinite(a).sum(axis=1)
    out = [np.full(a.shape[0], np.nan) for _ in q]
    full = k == width
    if full.any():
        top = width - 1
        ranks = [(level * top, int(np.floor(level * top))) for level in q]
        kth = sorted({r for _, below in ranks for r in (below, min(below + 1, top))})
        part = np.partition(a if full.all() else a[full], kth, axis=1)
        for o, (pos, below) in zip(out, ranks, strict=True):
            lo, hi = part[:, below], part[:, min(below + 1, top)]
            o[full] = lo + (pos - below) * (hi - lo)
    rest = ~full
    if rest.any():
        sub, ks = a[rest], k[rest]
        srt = np.sort(sub, axis=1)  # NaN sort last
        for o, level in zip(out, q, strict=True):
            pos = level * np.maximum(ks - 1, 0)
            below = np.floor(pos).astype(int)
            above = np.minimum(below + 1, np.maximum(ks - 1, 0))
            lo = np.take_along_axis(srt, below[:, None], axis=1)[:, 0]
            hi = np.take_along_axis(srt, above[:, None], axis=1)[:, 0]
            o[rest] = np.where(ks > 0, lo + (pos - below) * (hi - lo), np.nan)
    return out


def bootstrap_band(
    curves: ArrayLike,
    *,
    resamples: int = CURVE_RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(mean, low, high) per episode of curves [seeds, episodes]: a pointwise bootstrap band.

    The same resamples of seeds are used for every episode. NaN entries (a seed without a value
    at that episode) are left out of the mean of each resample; a resample that drew only such
    seeds is ignored at that episode. Episodes where no seed has a value are NaN.
    """
    c = np.atleast_2d(np.asarray(curves, dtype=np.float64))
    n_seeds, n_ep = c.shape
    finite = np.isfinite(c)
    vals = np.where(finite, c, 0.0)
    cnt = finite.sum(axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = np.where(cnt > 0, vals.sum(axis=0) / np.maximum(cnt, 1), np.nan)
    low, high = mean.copy(), mean.copy()
    if n_seeds < 2:
        return mean, low, high
    # [seeds, resamples]: the draw counts, so that each episode's resample means come out as
    # one contiguous row of (values [episodes, seeds] @ counts)
    weights = _draws(n_seeds, resamples, seed).T
    q = [(1 - level) / 2, (1 + level) / 2]
    step = max(1, _BLOCK // resamples)
    for start in range(0, n_ep, step):
        sl = slice(start, start + step)
        num = vals[:, sl].T @ weights  # [episodes, resamples]
        if finite[:, sl].all():  # every resample draws n_seeds values: den == n_seeds
            boot = num / float(n_seeds)
        else:
            den = finite[:, sl].T.astype(np.float64) @ weights
            with np.errstate(invalid="ignore", divide="ignore"):
                boot = np.where(den > 0, num / np.maximum(den, 1.0), np.nan)
        lo, hi = _row_quantiles(boot, q)
        low[sl], high[sl] = lo, hi
    return mean, low, high


def summarize(
    per_seed: Sequence[Mapping[str, float]],
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> dict[str, Interval]:
    """For each metric name in the per-seed dicts, its mean and bootstrap interval over seeds."""
    keys: list[str] = []
    for m in per_seed:
        keys += [k for k in m if k not in keys]
    return {
        k: bootstrap_mean(
            [m.get(k, float("nan")) for m in per_seed], resamples=resamples, level=level, seed=seed
        )
        for k in keys
    }
