"""SMA, LOESS and means over seeds (dbql_cli.report.smoothing) on known values."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from statsmodels.nonparametric.smoothers_lowess import lowess

from dbql_cli.report import smoothing


def test_sma_is_the_mean_of_the_previous_k_returns():
    r = np.arange(1.0, 11.0)  # 1..10
    got = smoothing.sma(r, k=3)
    # fewer than k: all available; then the last three
    assert got.tolist() == pytest.approx([1.0, 1.5, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0])


def test_sma_default_window_is_100():
    r = np.r_[np.zeros(100), np.full(100, 100.0)]
    got = smoothing.sma(r)
    assert smoothing.SMA_WINDOW == 100
    assert got[99] == 0.0
    assert got[149] == pytest.approx(50.0)  # 50 zeros and 50 hundreds in the window
    assert got[199] == pytest.approx(100.0)


def test_sma_with_fewer_than_k_returns_averages_all_of_them():
    r = [-20.0, 100.0, 0.0]
    assert smoothing.sma(r, k=100).tolist() == pytest.approx([-20.0, 40.0, 80.0 / 3])


def test_sma_edge_cases():
    assert smoothing.sma([], k=5).size == 0
    assert smoothing.sma([7.0], k=5).tolist() == [7.0]
    assert smoothing.sma([1.0, 2.0, 3.0], k=1).tolist() == [1.0, 2.0, 3.0]
    with pytest.raises(ValueError):
        smoothing.sma([1.0], k=0)


def test_sma_matches_pandas_rolling_on_random_returns():
    r = np.random.default_rng(3).choice([-20.0, 0.0, 100.0], size=5000)
    want = pd.Series(r).rolling(100, min_periods=1).mean().to_numpy()
    np.testing.assert_allclose(smoothing.sma(r), want, rtol=0, atol=1e-9)


def test_sma_se_is_window_sd_over_sqrt_n():
    r = np.array([0.0, 10.0, 0.0, 10.0])
    se = smoothing.sma_se(r, k=2)
    # window of one: 0; windows {0,10}: sd = 7.071, / sqrt(2) = 5
    assert se.tolist() == pytest.approx([0.0, 5.0, 5.0, 5.0])
    rr = np.random.default_rng(0).normal(size=300)
    want = pd.Series(rr).rolling(50, min_periods=1).std().fillna(0).to_numpy() / np.sqrt(
        np.minimum(np.arange(1, 301), 50)
    )
    np.testing.assert_allclose(smoothing.sma_se(rr, 50), want, atol=1e-9)


def test_loess_is_statsmodels_lowess_with_the_stated_defaults():
    rng = np.random.default_rng(1)
    x = np.arange(500.0, 10001.0, 500.0)
    y = 80 / (1 + np.exp(-(x - 4000) / 800)) + rng.normal(0, 3, x.size)
    got = smoothing.loess(x, y)
    want = lowess(y, x, frac=0.25, it=0, return_sorted=False)
    np.testing.assert_allclose(got, want)
    assert (smoothing.LOESS_FRAC, smoothing.LOESS_IT) == (0.25, 0)


# Issue 11: seed means of exact GRP at H = 100 on elevators (dbql, 3 seeds, 20 checkpoints).
ELEVATORS_X = np.arange(1000.0, 20001.0, 1000.0)
ELEVATORS_MEAN = np.r_[0.0, 0.0, 0.0, 1 / 3, 2 / 3, np.ones(15)]
# The end of a racetrack curve (dbql_dp n = 1): flat at 0, rising to 0.296 at the last checkpoint.
RACETRACK_MEAN = np.r_[np.zeros(16), 0.02, 0.1, 0.2, 0.296]


def test_default_loess_keeps_the_phase_before_learning():
    """Robust LOESS (it = 3) drew this curve at 1.0 from episode 1,000; the default may not."""
    y = np.clip(smoothing.loess(ELEVATORS_X, ELEVATORS_MEAN), 0, 1)
    assert np.all(y[:3] < 0.2)  # episodes 1,000-3,000: every seed at 0
    assert np.all(y[5:] > 0.85)
    assert np.max(np.abs(y - ELEVATORS_MEAN)) < 0.12  # never far from a seed mean


def test_default_loess_keeps_the_end_of_the_curve():
    """Robust LOESS ended this curve at 0; the default ends near the last seed mean 0.296."""
    y = np.clip(smoothing.loess(ELEVATORS_X, RACETRACK_MEAN), 0, 1)
    assert y[-1] == pytest.approx(0.296, abs=0.03)
    assert np.max(np.abs(y - RACETRACK_MEAN)) < 0.05


def test_loess_keeps_input_order_and_fits_a_line_exactly():
    x = np.array([5.0, 1.0, 3.0, 2.0, 4.0])
    y = 2 * x + 1
    np.testing.assert_allclose(smoothing.loess(x, y, frac=0.8), y, atol=1e-9)


def test_loess_with_fewer_than_three_points_returns_them_unchanged():
    assert smoothing.loess([1000.0], [0.4]).tolist() == [0.4]  # a single checkpoint
    assert smoothing.loess([1.0, 2.0], [0.1, 0.9]).tolist() == [0.1, 0.9]
    assert smoothing.loess([], []).size == 0
    assert smoothing.loess([3.0, 3.0, 3.0], [1.0, 2.0, 3.0]).tolist() == [1.0, 2.0, 3.0]


def test_loess_rejects_bad_fraction():
    with pytest.raises(ValueError):
        smoothing.loess([1.0, 2.0, 3.0], [1.0, 2.0, 3.0], frac=0.0)


def test_seed_mean_by_episode_uses_the_episodes_all_seeds_have():
    a = (np.array([1, 2, 3, 4]), np.array([0.0, 10.0, 20.0, 30.0]))
    b = (np.array([1, 2, 3]), np.array([10.0, 20.0, 30.0]))
    x, y = smoothing.seed_mean_by_episode([a, b])
    assert x.tolist() == [1, 2, 3]
    assert y.tolist() == [5.0, 15.0, 25.0]


def test_seed_mean_by_episode_single_seed_and_empty():
    x, y = smoothing.seed_mean_by_episode([(np.array([1, 2]), np.array([3.0, 4.0]))])
    assert y.tolist() == [3.0, 4.0]
    x, y = smoothing.seed_mean_by_episode([])
    assert x.size == 0


def test_seed_mean_by_time_steps_each_seed_at_its_last_finished_episode():
    a = (np.array([1.0, 2.0, 3.0, 4.0]), np.array([0.0, 10.0, 20.0, 30.0]))
    b = (np.array([1.5, 3.5]), np.array([100.0, 200.0]))
    x, y = smoothing.seed_mean_by_time([a, b], points=6)
    # grid from 1.5 (both seeds have an episode) to 3.5 (the shorter run's end)
    assert x.tolist() == pytest.approx([1.5, 1.9, 2.3, 2.7, 3.1, 3.5])
    want_a = [0.0, 0.0, 10.0, 10.0, 20.0, 20.0]
    want_b = [100.0, 100.0, 100.0, 100.0, 100.0, 200.0]
    assert y.tolist() == pytest.approx([(p + q) / 2 for p, q in zip(want_a, want_b, strict=True)])


def test_seed_mean_by_time_without_overlap_is_empty():
    a = (np.array([1.0, 2.0]), np.array([1.0, 2.0]))
    b = (np.array([5.0, 6.0]), np.array([1.0, 2.0]))
    x, _ = smoothing.seed_mean_by_time([a, b])
    assert x.size == 0


def _ck(episodes, values, times=None):
    times = times if times is not None else [e / 100 for e in episodes]
    return pd.DataFrame({"episode": episodes, "wall_time": times, "value": values})


def test_match_checkpoints_by_episode():
    a = _ck([500, 1000, 1500], [0.1, 0.5, 0.9])
    b = _ck([500, 1000], [0.3, 0.7])
    x, y, n = smoothing.match_checkpoints([a, b], "episode", "value")
    assert x.tolist() == [500, 1000]
    assert y.tolist() == pytest.approx([0.2, 0.6])
    assert n.tolist() == [2, 2]


def test_match_checkpoints_by_rank_when_seeds_checkpoint_at_different_episodes():
    # timeout runs: a checkpoint every X seconds lands on different episodes per seed
    a = _ck([90, 200, 310], [0.0, 0.4, 0.8], times=[11.0, 22.0, 33.0])
    b = _ck([110, 180], [0.2, 0.6], times=[11.2, 22.1])
    x, y, _ = smoothing.match_checkpoints([a, b], "wall_time", "value")
    assert x.tolist() == pytest.approx([11.1, 22.05])
    assert y.tolist() == pytest.approx([0.1, 0.5])
