"""Tests of dcbrl.experiments.stats on small hand-made arrays."""

from __future__ import annotations

import math

import numpy as np
import pytest

from dcbrl.experiments import stats

# ---- bootstrap -------------------------------------------------------------------------------


def test_bootstrap_interval_contains_the_mean_and_narrows_with_more_seeds() -> None:
    rng = np.random.default_rng(7)
    few = rng.normal(0.6, 0.1, size=5)
    many = rng.normal(0.6, 0.1, size=200)
    a, b = stats.bootstrap_mean(few), stats.bootstrap_mean(many)
    for iv, x in ((a, few), (b, many)):
        assert iv.low < iv.mean < iv.high
        assert iv.mean == pytest.approx(x.mean())
        assert iv.n == x.size
    assert (b.high - b.low) < 0.5 * (a.high - a.low)


def test_bootstrap_width_matches_the_standard_error() -> None:
    # For a mean of n values the bootstrap interval is ~ +-1.96 * sd / sqrt(n) (sd with ddof=0).
    x = np.random.default_rng(3).exponential(1.0, size=400)
    iv = stats.bootstrap_mean(x)
    expected = 2 * 1.96 * x.std() / math.sqrt(x.size)
    assert (iv.high - iv.low) == pytest.approx(expected, rel=0.1)
    # and it is (nearly) centred on the mean
    assert (iv.high - iv.mean) == pytest.approx(iv.mean - iv.low, rel=0.3)


def test_bootstrap_is_reproducible_and_seeded() -> None:
    x = np.random.default_rng(5).random(30)
    assert stats.bootstrap_mean(x) == stats.bootstrap_mean(x)
    assert stats.bootstrap_mean(x, seed=1, resamples=200) != stats.bootstrap_mean(
        x, seed=2, resamples=200)


def test_bootstrap_drops_nan_and_handles_tiny_samples() -> None:
    iv = stats.bootstrap_mean([np.nan, 0.5, np.nan, 0.7])
    assert iv.n == 2 and iv.mean == pytest.approx(0.6)
    assert 0.5 <= iv.low <= iv.high <= 0.7
    one = stats.bootstrap_mean([0.3])
    assert (one.mean, one.low, one.high, one.n) == (0.3, 0.3, 0.3, 1)
    none = stats.bootstrap_mean([np.nan])
    assert none.n == 0 and math.isnan(none.mean)


def test_bootstrap_band_is_the_pointwise_mean_with_a_band_around_it() -> None:
    rng = np.random.default_rng(0)
    curves = rng.normal(size=(12, 40)) + np.arange(40)
    curves[3, 5] = np.nan
    curves[:, 7] = np.nan
    mean, low, high = stats.bootstrap_band(curves, resamples=500)
    ok = np.arange(40) != 7
    np.testing.assert_allclose(mean[ok], np.nanmean(curves[:, ok], axis=0))
    assert np.all(low[ok] <= mean[ok]) and np.all(mean[ok] <= high[ok])
    assert np.all(high[ok] - low[ok] > 0)
    assert math.isnan(mean[7]) and math.isnan(low[7]) and math.isnan(high[7])
    # the band of one episode agrees with the scalar bootstrap of that column
    col = stats.bootstrap_mean(curves[:, 0], resamples=500)
    assert (low[0], high[0]) == pytest.approx((col.low, col.high), abs=0.15)


def test_bootstrap_band_is_numpys_quantile_of_the_resample_means_at_each_episode() -> None:
    """Against the definition, episode by episode: the resample means of the finite seeds
    (counts from `stats._draws`) and numpy's linear quantiles of them."""
    rng = np.random.default_rng(5)
    curves = rng.normal(size=(9, 30))
    curves[rng.random(curves.shape) < 0.2] = np.nan
    curves[:, 4] = np.nan
    curves[:8, 6] = np.nan  # one seed left: resamples that miss it are ignored
    counts = stats._draws(9, 300, 11)
    _, low, high = stats.bootstrap_band(curves, resamples=300, seed=11)
    for e in range(30):
        col = curves[:, e]
        ok = np.isfinite(col)
        if not ok.any():
            assert math.isnan(low[e]) and math.isnan(high[e])
            continue
        den = counts @ ok.astype(float)
        means = (counts @ np.where(ok, col, 0.0))[den > 0] / den[den > 0]
        expected = np.quantile(means, [0.025, 0.975])
        assert (low[e], high[e]) == pytest.approx(tuple(expected), rel=1e-12, abs=1e-12)


# ---- smoothing -------------------------------------------------------------------------------


def test_trailing_moving_average_by_hand() -> None:
    x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    # e=0: 1; e=1: (1+2)/2; e=2: (1+2+3)/3; then (2+3+4)/3 ...
    np.testing.assert_allclose(stats.moving_average(x, 3), [1, 1.5, 2, 3, 4, 5])
    np.testing.assert_allclose(stats.moving_average(x, 1), x)


def test_centred_moving_average_by_hand() -> None:
    x = [1.0, 2.0, 3.0, 4.0, 5.0, 6.0]
    np.testing.assert_allclose(stats.moving_average(x, 3, centred=True),
                               [1.5, 2, 3, 4, 5, 5.5])


def test_moving_average_restarts_at_breaks_and_skips_nan() -> None:
    x = [1.0, 2.0, 3.0, 10.0, 20.0, 30.0]
    np.testing.assert_allclose(stats.moving_average(x, 3, breaks=[3]), [1, 1.5, 2, 10, 15, 20])
    y = [4.0, np.nan, 8.0, np.nan, np.nan, np.nan]
    out = stats.moving_average(y, 2)
    np.testing.assert_allclose(out[:4], [4, 4, 8, 8])
    assert np.isnan(out[4:]).all()


def test_moving_average_works_row_wise_and_rejects_bad_window() -> None:
    m = np.array([[1.0, 3.0, 5.0], [2.0, 2.0, 8.0]])
    np.testing.assert_allclose(stats.moving_average(m, 2), [[1, 2, 4], [2, 2, 5]])
    with pytest.raises(ValueError, match="window"):
        stats.moving_average(m, 0)


def test_phase_breaks() -> None:
    assert stats.phase_breaks([0, 0, 1, 1, 1, 2]) == [2, 5]
    assert stats.phase_breaks([0, 0, 0]) == []


# ---- per-seed metrics ------------------------------------------------------------------------

PHASE = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, 2])
SUCCESS = np.array([1, 0, 1, 1, 0, 0, 1, 1, 1, 1], dtype=bool)
STEPS = np.array([12, 99, 14, 12, 50, 40, 16, 14, 18, 16])


def test_success_rate_overall_and_per_phase() -> None:
    assert stats.success_rate(SUCCESS) == pytest.approx(7 / 10)
    np.testing.assert_allclose(stats.success_rate_per_phase(SUCCESS, PHASE, 3), [3 / 4, 1 / 3, 1])
    per = stats.success_rate_per_phase(SUCCESS, PHASE, 4)
    assert math.isnan(per[3])


def test_steps_to_success_ignores_failures() -> None:
    assert stats.steps_to_success(STEPS, SUCCESS) == pytest.approx((12 + 14 + 12 + 16 + 14 + 18
                                                                    + 16) / 7)
    np.testing.assert_allclose(stats.steps_to_success_per_phase(STEPS, SUCCESS, PHASE, 3),
                               [38 / 3, 16, 16])
    assert math.isnan(stats.steps_to_success(STEPS, np.zeros(10, dtype=bool)))
    curve = stats.steps_of_successes(STEPS, SUCCESS)
    assert np.isnan(curve[~SUCCESS]).all()
    np.testing.assert_array_equal(curve[SUCCESS], STEPS[SUCCESS])


def test_costs_and_case_base() -> None:
    msgs = np.array([5, 0, 3, 2, 9, 9, 1, 0, 0, 1])
    assert stats.per_episode(msgs) == pytest.approx(3.0)
    assert stats.per_successful_episode(msgs, SUCCESS) == pytest.approx((5 + 3 + 2 + 1 + 1) / 7)
    assert stats.case_base_size([0, 2, 3, 3, 1]) == pytest.approx((1.0, 9 / 5))


def test_seed_metrics_combines_the_pieces() -> None:
    m = stats.seed_metrics(phase=PHASE, success=SUCCESS, team_return=np.arange(10.0),
                           steps=STEPS, messages=STEPS, bytes_=2 * STEPS, cb_size=PHASE,
                           n_phases=3)
    assert m["success"] == pytest.approx(0.7)
    assert m["success_phase_1"] == pytest.approx(1 / 3)
    assert m["steps_to_success_phase_0"] == pytest.approx(38 / 3)
    assert m["bytes_per_episode"] == pytest.approx(2 * m["messages_per_episode"])
    assert m["team_return"] == pytest.approx(4.5)
    assert (m["cb_final"], m["cb_mean"]) == pytest.approx((2.0, PHASE.mean()))
    summary = stats.summarize([m, m | {"success": 0.5}])
    assert summary["success"].mean == pytest.approx(0.6)
    assert summary["success"].n == 2
