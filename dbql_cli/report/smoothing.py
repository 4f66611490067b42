"""Smoothing and averaging over seeds: pure functions on arrays and frames (spec §7).

Fixed defaults, chosen before looking at any data (thesis §6.1.2):

- training returns: a simple moving average over the *previous* ``k = 100`` returns,
  the current one included; the first ``k − 1`` episodes average all returns so far;
- DSMC results: LOESS (``statsmodels.nonparametric.smoothers_lowess.lowess``) with
  ``frac = 1/4`` (share of the points in each local fit: 5 of 20 checkpoints) and
  ``it = 0`` robustifying iterations. The line is for display only; no number of the
  report is read from it (issue 11). ``it = 0`` makes LOESS a fixed weighted local
  linear fit, so no checkpoint can be declared an outlier and ignored: the statsmodels
  default ``it = 3`` (with ``frac = 2/3``) drew an elevators curve whose seed means were
  0, 0, 0, 1/3, 2/3, 1, … at 1.0 from the first checkpoint, and the end of a racetrack
  curve (last seed mean 0.296) at 0. ``frac = 1/4`` keeps a phase that spans a few
  checkpoints visible (a larger window averages it away). Fewer than three points are
  left unsmoothed, since a local linear fit through one or two points is the points
  themselves;
- means over seeds: taken only where *every* seed has data (training: up to the shortest
  run; DSMC: the checkpoints all seeds share), so a mean never silently changes which
  seeds it is made of. By wall time, each seed's value at time t is the value of its last
  episode finished by t, on a grid from the time all seeds have finished their first
  episode to the time the shortest run ended.
"""

from __future__ import annotations

import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd

SMA_WINDOW = 100
LOESS_FRAC = 0.25
LOESS_IT = 0
TIME_GRID_POINTS = 500


def sma(values: Sequence[float] | np.ndarray, k: int = SMA_WINDOW) -> np.ndarray:
    """Trailing mean of the last ``k`` values (all of them while fewer than ``k`` exist)."""
    if k < 1:
        raise ValueError(f"SMA window must be >= 1, got {k}")
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return v.copy()
    # A cumulative sum makes this O(n); float64 keeps the error far below any plotted digit.
    c = np.concatenate([[0.0], np.cumsum(v)])
    i = np.arange(1, v.size + 1)
    lo = np.maximum(i - k, 0)
    return (c[i] - c[lo]) / (i - lo)


def sma_se(values: Sequence[float] | np.ndarray, k: int = SMA_WINDOW) -> np.ndarray:
    """Standard error of each SMA value: sample s.d. of its window / sqrt(window size).

    Zero for a one-value window. Used as the noise band when two training curves are
    compared (``analysis.compare``); the curves themselves are plain ``sma``.
    """
    v = np.asarray(values, dtype=float)
    if v.size == 0:
        return v.copy()
    mean = sma(v, k)
    c2 = np.concatenate([[0.0], np.cumsum(v * v)])
    i = np.arange(1, v.size + 1)
    m = i - np.maximum(i - k, 0)
    ss = (c2[i] - c2[i - m]) - m * mean * mean  # sum of squared deviations in the window
    var = np.where(m > 1, np.maximum(ss, 0.0) / np.maximum(m - 1, 1), 0.0)
    return np.sqrt(var / m)


def loess(
    x: Sequence[float] | np.ndarray,
    y: Sequence[float] | np.ndarray,
    frac: float = LOESS_FRAC,
    it: int = LOESS_IT,
) -> np.ndarray:
    """LOESS fitted values at ``x``, in the order given (``y`` unchanged below 3 points)."""
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    if xa.shape != ya.shape:
        raise ValueError("x and y must have the same length")
    if not 0.0 < frac <= 1.0:
        raise ValueError(f"LOESS fraction must be in (0, 1], got {frac}")
    if xa.size < 3 or np.ptp(xa) == 0:
        return ya.copy()
    from statsmodels.nonparametric.smoothers_lowess import lowess

    with warnings.catch_warnings():
        # lowess divides by zero residual scales on exactly fitting data; the fit is still right.
        warnings.simplefilter("ignore", RuntimeWarning)
        fitted = lowess(ya, xa, frac=frac, it=it, return_sorted=False)
    # On degenerate neighbourhoods (all x equal within a window) lowess returns NaN there.
    bad = ~np.isfinite(fitted)
    if bad.any():
        fitted[bad] = ya[bad]
    return fitted


def seed_mean_by_episode(curves: Sequence[tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds at the episodes every seed has; ``curves`` = [(episodes, values)]."""
    if not curves:
        return np.empty(0), np.empty(0)
    common = curves[0][0]
    for x, _ in curves[1:]:
        common = np.intersect1d(common, x)
    common = np.unique(common)
    if common.size == 0:
        return np.empty(0), np.empty(0)
    stack = []
    for x, y in curves:
        s = pd.Series(np.asarray(y, dtype=float), index=np.asarray(x))
        s = s[~s.index.duplicated(keep="last")]
        stack.append(s.reindex(common).to_numpy())
    return common.astype(float), np.mean(np.vstack(stack), axis=0)


def seed_mean_by_time(
    curves: Sequence[tuple[np.ndarray, np.ndarray]], points: int = TIME_GRID_POINTS
) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds on a wall-time grid; ``curves`` = [(wall_time, values)], times sorted."""
    grid, rows = _on_time_grid(curves, points)
    if not len(grid):
        return grid, grid
    return grid, np.mean(np.vstack(rows), axis=0)


def _on_time_grid(
    curves: Sequence[tuple[np.ndarray, np.ndarray]], points: int
) -> tuple[np.ndarray, list[np.ndarray]]:
    curves = [(np.asarray(t, float), np.asarray(v, float)) for t, v in curves if len(t)]
    if not curves:
        return np.empty(0), []
    start = max(t[0] for t, _ in curves)
    end = min(t[-1] for t, _ in curves)
    if end < start:  # one seed ended before another finished its first episode
        return np.empty(0), []
    grid = np.array([start]) if end == start else np.linspace(start, end, points)
    rows = []
    for t, v in curves:
        # The value of the last episode finished at or before each grid time (a step function).
        idx = np.searchsorted(t, grid, side="right") - 1
        rows.append(v[np.clip(idx, 0, len(v) - 1)])
    return grid, rows


def match_checkpoints(
    seeds: Sequence[pd.DataFrame], x: str, value: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mean over seeds of DSMC ``value`` per checkpoint, and of the axis column ``x``.

    Checkpoints are matched by episode when the seeds share at least half of them
    (checkpoints every K episodes); otherwise by rank, the k-th checkpoint of every seed
    (checkpoints every X seconds, as in timeout experiments). Returns (x, mean, n_seeds).
    """
    # numpy, not pandas: this runs for every configuration, measure and axis on ~20 rows.
    per_seed = []
    for f in seeds:
        if not len(f):
            continue
        e = f["episode"].to_numpy(float)
        order = np.argsort(e, kind="stable")
        e, xv, vv = e[order], f[x].to_numpy(float)[order], f[value].to_numpy(float)[order]
        last = np.r_[e[1:] != e[:-1], True]  # a checkpoint evaluated twice: the later row
        per_seed.append((e[last], xv[last], vv[last]))
    if not per_seed:
        return np.empty(0), np.empty(0), np.empty(0)
    common = per_seed[0][0]
    for e, _, _ in per_seed[1:]:
        common = np.intersect1d(common, e)
    if len(common) and len(common) >= 0.5 * min(len(e) for e, _, _ in per_seed):
        idx = [np.searchsorted(e, common) for e, _, _ in per_seed]
    else:
        m = min(len(e) for e, _, _ in per_seed)
        idx = [np.arange(m)] * len(per_seed)
    xs = np.mean(np.vstack([xv[i] for (_, xv, _), i in zip(per_seed, idx, strict=True)]), axis=0)
    ys = np.mean(np.vstack([vv[i] for (_, _, vv), i in zip(per_seed, idx, strict=True)]), axis=0)
    order = np.argsort(xs, kind="stable")
    return xs[order], ys[order], np.full(len(xs), len(per_seed))
