"""Tests of dcbrl.experiments.aggregate: values worked by hand, rliable's own functions, and the
properties of the stratified bootstrap (determinism, stratification, ragged tasks, errors)."""

from __future__ import annotations

import functools
from collections.abc import Iterator
from types import ModuleType
from typing import Any

import numpy as np
import pytest

from dcbrl.experiments import aggregate as ag

# ---- values worked by hand -------------------------------------------------------------------


def test_iqm_of_eight_values_trims_two_at_each_end() -> None:
    # 0.25 * 8 = 2 runs cut at each end: mean of 3, 4, 5, 6
    assert ag.iqm([[8, 1, 2, 7, 3, 6, 4, 5]]) == 4.5


def test_iqm_of_ten_values_trims_floor_of_two_and_a_half_and_pools_the_tasks() -> None:
    # 0.25 * 10 = 2.5: scipy's trim_mean cuts floor(2.5) = 2 runs at each end, leaving
    # 3, 4, 5, 6, 7, 10 of 1, 2, ..., 7, 10, 20, 30 (cutting 3 would give mean(4..7) = 5.5)
    tasks = [[30, 1, 7], [2, 20, 3, 10, 4, 6, 5]]
    assert ag.iqm(tasks) == pytest.approx((3 + 4 + 5 + 6 + 7 + 10) / 6)
    # the runs of all tasks are pooled (not an average of per-task IQMs)
    assert ag.iqm(tasks) != pytest.approx((ag.iqm(tasks[:1]) + ag.iqm(tasks[1:])) / 2)


def test_mean_and_median_are_over_the_per_task_means() -> None:
    ragged = [[0.0, 1.0], [1.0]]
    assert ag.mean(ragged) == pytest.approx(0.75)  # (0.5 + 1) / 2, not the pooled 2/3
    assert ag.median([[0.0], [0.5, 0.7], [1.0, 1.0, 1.0]]) == pytest.approx(0.6)
    # the median of the task means 0, 0.8, 1, not of the runs (which would be 1.0)
    assert ag.median([[0.0, 0.0], [0.2, 1.0, 1.0, 1.0], [1.0, 1.0]]) == pytest.approx(0.8)


def test_optimality_gap_clips_at_gamma() -> None:
    assert ag.optimality_gap([[0.5, 1.2, 0.9]]) == pytest.approx(1 - (0.5 + 1.0 + 0.9) / 3)
    assert ag.optimality_gap([[0.5, 1.2, 0.9]], gamma=0.8) == pytest.approx(
        0.8 - (0.5 + 0.8 + 0.8) / 3
    )
    assert ag.optimality_gap([[1.0, 1.0], [2.0]]) == 0.0


def test_probability_of_improvement_by_hand() -> None:
    assert ag.probability_of_improvement([[3, 4]], [[1, 2]]) == 1.0
    assert ag.probability_of_improvement([[1, 2]], [[3, 4]]) == 0.0
    assert ag.probability_of_improvement([[1, 2]], [[1, 2]]) == 0.5
    # pairs (2,1) > , (2,2) tie, twice: (1 + 0.5 + 1 + 0.5) / 4
    assert ag.probability_of_improvement([[2, 2]], [[1, 2]]) == 0.75
    # averaged over tasks (each task weighs the same)
    assert ag.probability_of_improvement([[3, 4], [2, 2]], [[1, 2], [1, 2]]) == 0.875
    # different numbers of runs of x and y: 2 of the 3 pairs have x > y
    assert ag.probability_of_improvement([[2.0]], [[1.0, 1.5, 3.0]]) == pytest.approx(2 / 3)


def test_score_distribution_by_hand() -> None:
    got = ag.score_distribution([[0.1, 0.5, 0.9]], [0.0, 0.5, 1.0])
    np.testing.assert_allclose(got, [1.0, 1 / 3, 0.0])
    # pooled over tasks: 3 of the 4 runs exceed 0.2
    np.testing.assert_allclose(ag.score_distribution([[0.1, 0.5], [0.9, 0.3]], [0.2]), [0.75])


def test_tasks_of_takes_the_columns() -> None:
    cols = ag.tasks_of([[1, 2, 3], [4, 5, 6]])
    assert [c.tolist() for c in cols] == [[1, 4], [2, 5], [3, 6]]


# ---- inputs ----------------------------------------------------------------------------------


def test_non_finite_scores_are_dropped() -> None:
    dirty = [[0.2, np.nan, 0.4, np.inf], [-np.inf, 1.0]]
    clean = [[0.2, 0.4], [1.0]]
    for f in (ag.iqm, ag.mean, ag.median, ag.optimality_gap):
        assert f(dirty) == f(clean)
        a, b = ag.stratified_bootstrap(f, dirty), ag.stratified_bootstrap(f, clean)
        assert a == b
        assert a.n == 3
    assert ag.probability_of_improvement(dirty, clean) == 0.5
    np.testing.assert_array_equal(
        ag.score_distribution(dirty, [0.3]), ag.score_distribution(clean, [0.3])
    )


def test_invalid_inputs_raise() -> None:
    with pytest.raises(ValueError, match="empty"):
        ag.iqm([])
    with pytest.raises(ValueError, match=r"tasks\[1\]"):
        ag.mean([[0.5], [np.nan, np.nan]])
    with pytest.raises(ValueError, match=r"tasks\[0\]"):
        ag.stratified_bootstrap(ag.iqm, [[]])
    with pytest.raises(ValueError, match=r"y_tasks\[0\]"):
        ag.probability_of_improvement([[1.0]], [[np.nan]])
    with pytest.raises(ValueError, match="2 tasks"):
        ag.probability_of_improvement([[1.0], [2.0]], [[1.0]])
    with pytest.raises(ValueError, match="2 tasks"):
        ag.probability_of_improvement_interval([[1.0], [2.0]], [[1.0]])
    with pytest.raises(ValueError, match="1-D"):
        ag.iqm([[[0.1, 0.2]]])
    with pytest.raises(ValueError, match="one of"):
        ag.stratified_bootstrap(lambda t: 0.0, [[0.1, 0.2]])
    with pytest.raises(TypeError, match="tasks_of"):
        ag.iqm(np.zeros((5, 2)))  # a [runs, tasks] matrix would be read as rows


# ---- stratified bootstrap --------------------------------------------------------------------

STATISTICS = (ag.iqm, ag.mean, ag.median, ag.optimality_gap)


@pytest.fixture
def four_tasks() -> list[np.ndarray]:
    rng = np.random.default_rng(11)
    return [rng.beta(a, 2.0, size=30) for a in (1.0, 2.0, 4.0, 8.0)]


def test_bootstrap_is_deterministic_and_seeded(four_tasks: list[np.ndarray]) -> None:
    for f in STATISTICS:
        a = ag.stratified_bootstrap(f, four_tasks, resamples=2000)
        assert a == ag.stratified_bootstrap(f, four_tasks, resamples=2000)
        assert a != ag.stratified_bootstrap(f, four_tasks, resamples=2000, seed=1)
        assert a.mean == f(four_tasks)
        assert a.n == 120


def test_interval_contains_the_point_estimate_and_narrows_with_level(
    four_tasks: list[np.ndarray],
) -> None:
    for f in STATISTICS:
        iv = ag.stratified_bootstrap(f, four_tasks)
        assert iv.low < iv.mean < iv.high
        narrow = ag.stratified_bootstrap(f, four_tasks, level=0.5)
        assert iv.low < narrow.low < narrow.high < iv.high


def test_mean_interval_width_matches_its_standard_error(four_tasks: list[np.ndarray]) -> None:
    # the mean of 4 task means of 30 runs: se^2 = sum_t var_t / 30 / 16 (var with ddof=0)
    se = np.sqrt(sum(t.var() / t.size for t in four_tasks)) / 4
    iv = ag.stratified_bootstrap(ag.mean, four_tasks)
    assert iv.high - iv.low == pytest.approx(2 * 1.96 * se, rel=0.1)


def test_bootstrap_is_stratified_by_task() -> None:
    # every resample keeps 10 runs of each task: the mean of the task means is always 0.5 (an
    # unstratified bootstrap of the 20 pooled runs would spread around it)
    tasks = [np.zeros(10), np.ones(10)]
    iv = ag.stratified_bootstrap(ag.mean, tasks)
    assert iv.low == iv.high == iv.mean == 0.5
    # while within a task the runs are resampled
    iv = ag.stratified_bootstrap(ag.mean, [np.r_[np.zeros(10), np.ones(10)]])
    assert iv.low < 0.4 and iv.high > 0.6


def test_single_run_tasks_give_a_degenerate_interval() -> None:
    tasks = [[0.3], [0.7], [0.4]]
    for f in STATISTICS:
        iv = ag.stratified_bootstrap(f, tasks)
        assert iv.low == iv.high == iv.mean == f(tasks)
        assert iv.n == 3
    iv = ag.probability_of_improvement_interval([[0.5]], [[0.2]])
    assert iv.low == iv.high == iv.mean == 1.0


def _loop_reference(
    rows: Any, tasks: list[np.ndarray], resamples: int, seed: int, level: float
) -> tuple[float, float]:
    """The bootstrap written naively: the same draws (per task, in order), one resample at a
    time, the statistic computed by the public function on per-task lists."""
    rng = np.random.default_rng(seed)
    idx = [rng.integers(0, t.size, size=(resamples, t.size)) for t in tasks]
    values = [rows([t[i[r]] for t, i in zip(tasks, idx, strict=True)]) for r in range(resamples)]
    lo, hi = np.quantile(values, [(1 - level) / 2, (1 + level) / 2])
    return float(lo), float(hi)


@pytest.mark.parametrize(
    "statistic",
    [*STATISTICS, functools.partial(ag.optimality_gap, gamma=0.6)],
    ids=["iqm", "mean", "median", "optimality_gap", "optimality_gap_0.6"],
)
def test_vectorised_bootstrap_equals_a_loop_over_resamples_on_ragged_tasks(
    statistic: Any,
) -> None:
    rng = np.random.default_rng(2)
    tasks = [rng.random(12), rng.random(5), rng.random(1), rng.random(7)]
    iv = ag.stratified_bootstrap(statistic, tasks, resamples=300, seed=9, level=0.9)
    lo, hi = _loop_reference(statistic, tasks, 300, 9, 0.9)
    assert iv.low == pytest.approx(lo, abs=1e-12)
    assert iv.high == pytest.approx(hi, abs=1e-12)
    assert iv.mean == statistic(tasks)
    assert iv.n == 25


def test_probability_of_improvement_interval() -> None:
    rng = np.random.default_rng(4)
    x = [rng.normal(0.6, 0.1, 20), rng.normal(0.5, 0.1, 15)]
    y = [rng.normal(0.5, 0.1, 10), rng.normal(0.5, 0.1, 25)]
    iv = ag.probability_of_improvement_interval(x, y)
    assert iv.mean == ag.probability_of_improvement(x, y)
    assert iv.low < iv.mean < iv.high
    assert iv.n == 70
    assert iv == ag.probability_of_improvement_interval(x, y)
    # against a loop: x's draws (tasks in order), then y's, from one generator
    g = np.random.default_rng(3)
    ix = [g.integers(0, t.size, size=(200, t.size)) for t in x]
    iy = [g.integers(0, t.size, size=(200, t.size)) for t in y]
    ref = [
        ag.probability_of_improvement(
            [t[i[r]] for t, i in zip(x, ix, strict=True)],
            [t[i[r]] for t, i in zip(y, iy, strict=True)],
        )
        for r in range(200)
    ]
    small = ag.probability_of_improvement_interval(x, y, resamples=200, seed=3)
    np.testing.assert_allclose([small.low, small.high], np.quantile(ref, [0.025, 0.975]))
    # x always better, whatever the resample: a degenerate interval at 1
    iv = ag.probability_of_improvement_interval([[0.8, 0.9]], [[0.1, 0.2, 0.3]])
    assert iv.low == iv.high == iv.mean == 1.0


def test_score_distribution_band(four_tasks: list[np.ndarray]) -> None:
    taus = np.linspace(-0.1, 1.0, 23)
    point, low, high = ag.score_distribution_band(four_tasks, taus)
    np.testing.assert_array_equal(point, ag.score_distribution(four_tasks, taus))
    assert np.all(low <= point) and np.all(point <= high)
    assert point[0] == low[0] == high[0] == 1.0  # every run exceeds -0.1 in every resample
    assert point[-1] == low[-1] == high[-1] == 0.0
    middle = (taus > 0.2) & (taus < 0.8)
    assert np.all(high[middle] - low[middle] > 0.05)  # a real band where runs straddle tau
    assert np.all(np.diff(point) <= 0)


# ---- against rliable -------------------------------------------------------------------------


def _metrics() -> ModuleType:
    return pytest.importorskip("rliable.metrics")


def _library() -> ModuleType:
    pytest.importorskip("rliable")
    try:
        from rliable import library

        library.StratifiedBootstrap(np.zeros((2, 1)))
    except Exception as e:
        # rliable 1.2 passes `random_state` to `arch`'s bootstraps, which arch >= 8 no longer
        # takes, while arch < 8 does not import with pandas >= 3
        pytest.skip(f"rliable.library does not work with this arch/pandas: {e!r}")
    return library


@pytest.fixture
def global_numpy_seed() -> Iterator[None]:
    """rliable's bootstraps draw from NumPy's global generator: seed it, then restore it."""
    state = np.random.get_state()  # noqa: NPY002
    np.random.seed(1234)  # noqa: NPY002
    yield
    np.random.set_state(state)  # noqa: NPY002


def _matrices() -> list[np.ndarray]:
    rng = np.random.default_rng(21)
    return [
        rng.random((10, 3)),
        rng.random((7, 1)),
        rng.integers(0, 11, size=(25, 5)) / 10,  # many ties, as success rates have
        rng.normal(0.5, 0.4, size=(13, 4)),  # scores beyond [0, 1] exercise the clipping
    ]


@pytest.mark.parametrize("m", _matrices(), ids=lambda m: "x".join(map(str, m.shape)))
def test_aggregates_equal_rliable(m: np.ndarray) -> None:
    metrics = _metrics()
    tasks = ag.tasks_of(m)
    assert ag.iqm(tasks) == pytest.approx(metrics.aggregate_iqm(m), abs=1e-12)
    assert ag.mean(tasks) == pytest.approx(metrics.aggregate_mean(m), abs=1e-12)
    assert ag.median(tasks) == pytest.approx(metrics.aggregate_median(m), abs=1e-12)
    assert ag.optimality_gap(tasks) == pytest.approx(metrics.aggregate_optimality_gap(m), abs=1e-12)
    assert ag.optimality_gap(tasks, 0.7) == pytest.approx(
        metrics.aggregate_optimality_gap(m, 0.7), abs=1e-12
    )


@pytest.mark.parametrize("m", _matrices(), ids=lambda m: "x".join(map(str, m.shape)))
def test_probability_of_improvement_equals_rliable(m: np.ndarray) -> None:
    metrics = _metrics()
    rng = np.random.default_rng(m.size)
    other = np.round(rng.random((m.shape[0] + 3, m.shape[1])), 1)  # other runs, ties with m
    for x, y in ((m, other), (other, m), (m, m)):
        ours = ag.probability_of_improvement(ag.tasks_of(x), ag.tasks_of(y))
        assert ours == pytest.approx(metrics.probability_of_improvement(x, y), abs=1e-12)


@pytest.mark.parametrize("m", _matrices(), ids=lambda m: "x".join(map(str, m.shape)))
def test_score_distribution_equals_rliable(m: np.ndarray) -> None:
    library = _library()
    taus = np.linspace(-0.2, 1.2, 29)
    np.testing.assert_allclose(
        ag.score_distribution(ag.tasks_of(m), taus),
        library.score_distributions(m, taus),
        rtol=0,
        atol=1e-12,
    )


@pytest.mark.usefixtures("global_numpy_seed")
def test_iqm_interval_is_close_to_rliables() -> None:
    library, metrics = _library(), _metrics()
    m = np.random.default_rng(8).beta(2.0, 2.0, size=(30, 4))
    points, intervals = library.get_interval_estimates(
        {"a": m}, lambda s: np.array([metrics.aggregate_iqm(s)]), reps=5000
    )
    iv = ag.stratified_bootstrap(ag.iqm, ag.tasks_of(m))
    assert iv.mean == pytest.approx(float(points["a"][0]), abs=1e-12)
    assert iv.low == pytest.approx(float(intervals["a"][0, 0]), abs=0.02)
    assert iv.high == pytest.approx(float(intervals["a"][1, 0]), abs=0.02)
    assert iv.high - iv.low > 0.05  # the comparison is not vacuous


@pytest.mark.usefixtures("global_numpy_seed")
def test_probability_of_improvement_interval_is_close_to_rliables() -> None:
    library, metrics = _library(), _metrics()
    rng = np.random.default_rng(6)
    x, y = rng.beta(3.0, 2.0, size=(20, 3)), rng.beta(2.0, 2.0, size=(15, 3))
    points, intervals = library.get_interval_estimates(
        {"xy": [x, y]}, lambda a, b: np.array([metrics.probability_of_improvement(a, b)]), reps=500
    )
    iv = ag.probability_of_improvement_interval(ag.tasks_of(x), ag.tasks_of(y))
    assert iv.mean == pytest.approx(float(points["xy"][0]), abs=1e-12)
    assert iv.low == pytest.approx(float(intervals["xy"][0, 0]), abs=0.03)
    assert iv.high == pytest.approx(float(intervals["xy"][1, 0]), abs=0.03)


@pytest.mark.usefixtures("global_numpy_seed")
def test_score_distribution_band_is_close_to_rliables() -> None:
    library = _library()
    m = np.random.default_rng(12).beta(2.0, 2.0, size=(30, 4))
    taus = np.linspace(0.0, 1.0, 11)
    profiles, cis = library.create_performance_profile({"a": m}, taus, reps=2000)
    point, low, high = ag.score_distribution_band(ag.tasks_of(m), taus)
    np.testing.assert_allclose(point, profiles["a"], rtol=0, atol=1e-12)
    np.testing.assert_allclose(low, cis["a"][0], rtol=0, atol=0.03)
    np.testing.assert_allclose(high, cis["a"][1], rtol=0, atol=0.03)
