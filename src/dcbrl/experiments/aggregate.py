"""Aggregate metrics over tasks and runs, with stratified bootstrap intervals.

The evaluation protocol of [lit] Agarwal et al. (NeurIPS 2021, "Deep RL at the Edge of the
Statistical Precipice"), with the formulas of its `rliable` package, as [lit] Gorsane et al.
(NeurIPS 2022) recommend for MARL: interquartile mean, mean, median, optimality gap, probability
of improvement and score distributions (performance profiles), each with a percentile interval
of a bootstrap that resamples the runs of each task independently (stratified by task).

A run's score is one number (here a success rate). The input is always one 1-D array of run
scores per task, ``tasks: Sequence[ArrayLike]``, so that tasks may have different numbers of
runs; when they all have the same number the results equal rliable's on the matrix
[runs, tasks] (`tasks_of` turns such a matrix into columns). Non-finite scores are dropped.

The bootstrap is vectorised: the resamples of all tasks are drawn at once into a matrix
[resamples, runs of all tasks] (`Resampled`) and every statistic has a row-wise form that
computes all resamples at once; the point estimate is the same form on the data (one row).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.stats
from numpy.typing import ArrayLike, NDArray

from dcbrl.experiments.stats import BOOTSTRAP_SEED, LEVEL, RESAMPLES, Interval, _row_quantiles

FloatArray = NDArray[np.float64]
IndexArray = NDArray[np.intp]
#: A scalar aggregate of the runs of several tasks (`iqm`, `mean`, `median`, `optimality_gap`).
Statistic = Callable[[Sequence[ArrayLike]], float]


# ---- inputs ----------------------------------------------------------------------------------


def tasks_of(scores: ArrayLike) -> list[FloatArray]:
    """The columns of a matrix [runs, tasks] (rliable's layout), as the per-task input here."""
    m = np.asarray(scores, dtype=np.float64)
    if m.ndim != 2:
        raise ValueError(f"expected a matrix [runs, tasks], got shape {m.shape}")
    return [m[:, t].copy() for t in range(m.shape[1])]


def _clean(tasks: Sequence[ArrayLike], what: str = "tasks") -> list[FloatArray]:
    """The finite run scores of each task; ValueError if there is no task or a task has none."""
    if isinstance(tasks, np.ndarray):
        # iterating a [runs, tasks] matrix would silently take its rows as tasks
        raise TypeError(
            f"{what} must be a sequence of per-task arrays, not an array "
            "(use tasks_of(matrix) for a matrix [runs, tasks])"
        )
    if len(tasks) == 0:
        raise ValueError(f"{what} is empty: at least one task is needed")
    out = []
    for t, task in enumerate(tasks):
        x = np.asarray(task, dtype=np.float64)
        if x.ndim != 1:
            raise ValueError(f"{what}[{t}] must be a 1-D array of run scores, got shape {x.shape}")
        x = x[np.isfinite(x)]
        if x.size == 0:
            raise ValueError(f"{what}[{t}] has no finite run score")
        out.append(x)
    return out


@dataclass(frozen=True, eq=False)
class Resampled:
    """Run scores of R resamples side by side: `values` [R, N], the runs of task t in columns
    offsets[t]:offsets[t+1]. The data themselves are the case R == 1 (`Resampled.of`)."""

    values: FloatArray
    offsets: IndexArray

    @classmethod
    def of(cls, tasks: Sequence[FloatArray]) -> Resampled:
        """The data as one row (tasks already cleaned)."""
        return cls(np.concatenate(tasks)[None, :], _offsets(tasks))

    @classmethod
    def draw(
        cls, tasks: Sequence[FloatArray], resamples: int, rng: np.random.Generator
    ) -> Resampled:
        """`resamples` stratified resamples: each task's runs drawn with replacement, tasks in
        order, one [resamples, n_t] block of indices per task from `rng`."""
        blocks = [task[rng.integers(0, task.size, size=(resamples, task.size))] for task in tasks]
        return cls(np.concatenate(blocks, axis=1), _offsets(tasks))

    @property
    def sizes(self) -> IndexArray:
        """Runs per task."""
        return np.diff(self.offsets)

    def task_means(self) -> FloatArray:
        """[R, T] mean score of each task in each row."""
        sums = np.add.reduceat(self.values, self.offsets[:-1], axis=1)
        out: FloatArray = sums / self.sizes
        return out


def _offsets(tasks: Sequence[FloatArray]) -> IndexArray:
    return np.concatenate([[0], np.cumsum([t.size for t in tasks])]).astype(np.intp)


# ---- row-wise forms (one value per row of a Resampled) ---------------------------------------


def _iqm_rows(s: Resampled) -> FloatArray:
    return np.asarray(scipy.stats.trim_mean(s.values, 0.25, axis=1), dtype=np.float64)


def _mean_rows(s: Resampled) -> FloatArray:
    out: FloatArray = s.task_means().mean(axis=1)
    return out


def _median_rows(s: Resampled) -> FloatArray:
    out: FloatArray = np.median(s.task_means(), axis=1)
    return out


def _optimality_gap_rows(s: Resampled, gamma: float = 1.0) -> FloatArray:
    out: FloatArray = gamma - np.minimum(s.values, gamma).mean(axis=1)
    return out


def _exceed_rows(s: Resampled, taus: FloatArray) -> FloatArray:
    """[R, K] fraction of the runs of each row with score > taus[k]."""
    out = np.empty((s.values.shape[0], taus.size))
    for k, tau in enumerate(taus):  # a loop over thresholds, each vectorised over rows
        out[:, k] = np.count_nonzero(s.values > tau, axis=1)
    out /= s.values.shape[1]
    return out


# ---- aggregates ------------------------------------------------------------------------------


def iqm(tasks: Sequence[ArrayLike]) -> float:
    """Interquartile mean of all runs of all tasks pooled: the 25 % trimmed mean
    (`scipy.stats.trim_mean`, which cuts floor(0.25 N) runs at each end), robust to outlier runs
    yet less noisy than the median ([lit] Agarwal et al. 2021; rliable's `aggregate_iqm`)."""
    return float(_iqm_rows(Resampled.of(_clean(tasks)))[0])


def mean(tasks: Sequence[ArrayLike]) -> float:
    """Mean over tasks of each task's mean run score, so that every task weighs the same however
    many runs it has (rliable's `aggregate_mean`, [lit] Agarwal et al. 2021)."""
    return float(_mean_rows(Resampled.of(_clean(tasks)))[0])


def median(tasks: Sequence[ArrayLike]) -> float:
    """Median over tasks of each task's mean run score (rliable's `aggregate_median`, [lit]
    Agarwal et al. 2021): not the median of the runs."""
    return float(_median_rows(Resampled.of(_clean(tasks)))[0])


def optimality_gap(tasks: Sequence[ArrayLike], gamma: float = 1.0) -> float:
    """gamma - mean of min(score, gamma) over all runs pooled: how far the runs fall short of
    the target gamma, with no credit beyond it (rliable's `aggregate_optimality_gap`, [lit]
    Agarwal et al. 2021). With ragged tasks each task weighs by its number of runs."""
    return float(_optimality_gap_rows(Resampled.of(_clean(tasks)), gamma)[0])


def _improvement(x: FloatArray, y: FloatArray) -> FloatArray:
    """[R] P(X > Y) + P(X == Y) / 2 of the runs of one task: the Mann-Whitney U of the rows of
    x [R, n_x] over those of y [R, n_y], divided by n_x * n_y. One row (the data) goes to
    `scipy.stats.mannwhitneyu`; the bootstrap's rows count the pairs at once (the same U, by its
    definition; 5x faster than mannwhitneyu along axis 1, which ranks each row). Identical rows
    give exactly 0.5 (U of x over y equals U of y over x and they sum to n_x n_y), rliable's
    rule."""
    if x.shape[0] == 1:
        with np.errstate(divide="ignore", invalid="ignore"):  # the p-value of constant rows
            u = scipy.stats.mannwhitneyu(x[0], y[0], alternative="greater", method="asymptotic")
        return np.array([float(u.statistic) / (x.shape[1] * y.shape[1])])
    out = np.zeros(x.shape[0])
    step = max(1, _PAIRS // max(x.shape[1] * y.shape[1], 1))
    for start in range(0, x.shape[0], step):
        a, b = x[start:start + step, :, None], y[start:start + step, None, :]
        out[start:start + step] = (np.count_nonzero(a > b, axis=(1, 2))
                                   + 0.5 * np.count_nonzero(a == b, axis=(1, 2)))
    result: FloatArray = out / (x.shape[1] * y.shape[1])
    return result


#: Pairs compared at once by `_improvement` (bounds its memory to a few tens of MB).
_PAIRS = 4_000_000


def probability_of_improvement(x_tasks: Sequence[ArrayLike], y_tasks: Sequence[ArrayLike]) -> float:
    """Average over tasks of P(X > Y) for a random run X of algorithm x and Y of y on that task,
    ties counted 1/2 (the Mann-Whitney U / (n_x n_y)); identical arrays give 0.5 (rliable's
    `probability_of_improvement`, [lit] Agarwal et al. 2021). Runs per task may differ."""
    xs, ys = _clean_pair(x_tasks, y_tasks)
    per_task = [
        0.5 if np.array_equal(x, y) else float(_improvement(x[None, :], y[None, :])[0])
        for x, y in zip(xs, ys, strict=True)
    ]
    return float(np.mean(per_task))


def _clean_pair(
    x_tasks: Sequence[ArrayLike], y_tasks: Sequence[ArrayLike]
) -> tuple[list[FloatArray], list[FloatArray]]:
    xs, ys = _clean(x_tasks, "x_tasks"), _clean(y_tasks, "y_tasks")
    if len(xs) != len(ys):
        raise ValueError(f"x_tasks has {len(xs)} tasks but y_tasks has {len(ys)}")
    return xs, ys


def score_distribution(tasks: Sequence[ArrayLike], taus: ArrayLike) -> FloatArray:
    """Performance profile: for each threshold tau the fraction of all runs (all tasks pooled)
    with score > tau (rliable's `score_distributions`, the default profile of
    `create_performance_profile`, [lit] Agarwal et al. 2021)."""
    t = np.asarray(taus, dtype=np.float64).ravel()
    out: FloatArray = _exceed_rows(Resampled.of(_clean(tasks)), t)[0]
    return out


# ---- stratified bootstrap --------------------------------------------------------------------

#: The row-wise form of each statistic `stratified_bootstrap` accepts.
_ROWS: dict[Callable[..., float], Callable[..., FloatArray]] = {
    iqm: _iqm_rows,
    mean: _mean_rows,
    median: _median_rows,
    optimality_gap: _optimality_gap_rows,
}


def _rows_of(statistic: Callable[..., float]) -> Callable[[Resampled], FloatArray]:
    """The row-wise form of an aggregate, or of a `functools.partial` of one with keywords
    (e.g. ``partial(optimality_gap, gamma=0.5)``)."""
    kwargs: dict[str, Any] = {}
    func = statistic
    if isinstance(statistic, functools.partial) and not statistic.args:
        func, kwargs = statistic.func, dict(statistic.keywords)
    rows = _ROWS.get(func)
    if rows is None:
        names = ", ".join(f.__name__ for f in _ROWS)
        raise ValueError(f"statistic must be one of {names} (or a partial of one with keywords)")
    return functools.partial(rows, **kwargs)


def _quantiles(values: FloatArray, level: float) -> tuple[float, float]:
    """Percentile interval of bootstrap values (linear interpolation, as rliable via arch)."""
    lo, hi = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


def stratified_bootstrap(
    statistic: Statistic,
    tasks: Sequence[ArrayLike],
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> Interval:
    """The statistic on the data (`mean` field) and its percentile bootstrap interval, the runs
    of each task resampled with replacement independently (rliable's `StratifiedBootstrap`,
    [lit] Agarwal et al. 2021); `n` is the number of runs of all tasks.

    `statistic` is `iqm`, `mean`, `median` or `optimality_gap` (or a keyword partial of one).
    All resamples are computed at once; a task with a single run is the same in every resample.
    """
    rows = _rows_of(statistic)
    clean = _clean(tasks)
    point = float(rows(Resampled.of(clean))[0])
    boot = rows(Resampled.draw(clean, resamples, np.random.default_rng(seed)))
    lo, hi = _quantiles(boot, level)
    return Interval(point, lo, hi, sum(t.size for t in clean))


def probability_of_improvement_interval(
    x_tasks: Sequence[ArrayLike],
    y_tasks: Sequence[ArrayLike],
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> Interval:
    """`probability_of_improvement` of x over y and its percentile bootstrap interval, the runs
    of x and those of y resampled independently within each task (rliable's
    `StratifiedIndependentBootstrap`); `n` is the number of runs of x and y together."""
    xs, ys = _clean_pair(x_tasks, y_tasks)
    point = probability_of_improvement(xs, ys)
    rng = np.random.default_rng(seed)
    bx, by = Resampled.draw(xs, resamples, rng), Resampled.draw(ys, resamples, rng)
    per_task = [
        _improvement(
            bx.values[:, bx.offsets[t] : bx.offsets[t + 1]],
            by.values[:, by.offsets[t] : by.offsets[t + 1]],
        )
        for t in range(len(xs))
    ]
    lo, hi = _quantiles(np.mean(per_task, axis=0), level)
    return Interval(point, lo, hi, sum(t.size for t in xs) + sum(t.size for t in ys))


def score_distribution_band(
    tasks: Sequence[ArrayLike],
    taus: ArrayLike,
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    seed: int = BOOTSTRAP_SEED,
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """(profile, low, high) per tau: `score_distribution` and its pointwise percentile band
    over stratified resamples of the runs (rliable's `create_performance_profile`)."""
    t = np.asarray(taus, dtype=np.float64).ravel()
    clean = _clean(tasks)
    point = _exceed_rows(Resampled.of(clean), t)[0]
    boot = _exceed_rows(Resampled.draw(clean, resamples, np.random.default_rng(seed)), t)
    low, high = _row_quantiles(np.ascontiguousarray(boot.T), [(1 - level) / 2, (1 + level) / 2])
    return point, low, high
