"""Smoothing and means over seeds (spec §7, thesis §6.1.2), with defaults fixed before any
data was seen (why LOESS has it = 0 and frac = 1/4: html.parameters). Means over seeds are
taken only where *every* seed has data, so a mean never changes which seeds it is of."""

from __future__ import annotations

import functools
import warnings
from collections.abc import Sequence

import numpy as np
import pandas as pd

SMA_WINDOW = 100
LOESS_FRAC = 0.25
LOESS_IT = 0
TIME_GRID_POINTS = 500

Curves = Sequence[tuple[np.ndarray, np.ndarray]]


def sma(values: Sequence[float] | np.ndarray, k: int = SMA_WINDOW) -> np.ndarray:
    """Trailing mean of the last ``k`` values (all of them while fewer than ``k`` exist)."""
    if k < 1:
        raise ValueError(f"SMA window must be >= 1, got {k}")
    v = np.asarray(values, dtype=float)
    c = np.concatenate([[0.0], np.cumsum(v)])
    i = np.arange(1, v.size + 1)
    lo = np.maximum(i - k, 0)
    return (c[i] - c[lo]) / (i - lo)


def sma_se(values: Sequence[float] | np.ndarray, k: int = SMA_WINDOW) -> np.ndarray:
    """Standard error of each SMA value (s.d. of its window / sqrt(size); 0 for one value):
    the noise band of ``analysis.compare`` on training curves."""
    v = np.asarray(values, dtype=float)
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
    fitted[bad] = ya[bad]
    return fitted


def seed_mean_by_episode(curves: Curves) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds at the episodes every seed has; ``curves`` = [(episodes, values)]."""
    if not curves:
        return np.empty(0), np.empty(0)
    common = np.unique(functools.reduce(np.intersect1d, (x for x, _ in curves)))
    if common.size == 0:
        return np.empty(0), np.empty(0)
    series = (pd.Series(np.asarray(y, dtype=float), index=np.asarray(x)) for x, y in curves)
    stack = [s[~s.index.duplicated(keep="last")].reindex(common).to_numpy() for s in series]
    return common.astype(float), np.mean(np.vstack(stack), axis=0)


def seed_mean_by_time(curves: Curves, points: int = TIME_GRID_POINTS) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds on a wall-time grid; ``curves`` = [(wall_time, values)], times sorted."""
    curves = [(np.asarray(t, float), np.asarray(v, float)) for t, v in curves if len(t)]
    start = max((t[0] for t, _ in curves), default=np.inf)
    end = min((t[-1] for t, _ in curves), default=-np.inf)
    if end < start:  # no curves, or one seed ended before another finished its first episode
        return np.empty(0), np.empty(0)
    grid = np.array([start]) if end == start else np.linspace(start, end, points)
    # The value of the last episode finished at or before each grid time (a step function).
    rows = [v[np.clip(np.searchsorted(t, grid, side="right") - 1, 0, len(v) - 1)] for t, v in curves]
    return grid, np.mean(np.vstack(rows), axis=0)


def matched_checkpoints(seeds: Sequence[pd.DataFrame], x: str, value: str) -> tuple[np.ndarray, np.ndarray]:
    """Columns ``x`` and ``value`` (seeds × checkpoints) at the checkpoints matched across seeds.

    Matched by episode when the seeds share at least half of them (checkpoints every K
    episodes), else by rank (checkpoints every X seconds, as in timeout experiments).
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
        return np.empty((0, 0)), np.empty((0, 0))
    common = functools.reduce(np.intersect1d, (e for e, _, _ in per_seed))
    if len(common) and len(common) >= 0.5 * min(len(e) for e, _, _ in per_seed):
        idx = [np.searchsorted(e, common) for e, _, _ in per_seed]
    else:
        idx = [np.arange(min(len(e) for e, _, _ in per_seed))] * len(per_seed)
    xs = np.vstack([xv[i] for (_, xv, _), i in zip(per_seed, idx, strict=True)])
    return xs, np.vstack([vv[i] for (_, _, vv), i in zip(per_seed, idx, strict=True)])


def match_checkpoints(
    seeds: Sequence[pd.DataFrame], x: str, value: str
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(mean ``x``, mean ``value``, seeds) per matched checkpoint, sorted by ``x``."""
    xs, vs = matched_checkpoints(seeds, x, value)
    if not len(xs):
        return np.empty(0), np.empty(0), np.empty(0)
    mx = np.mean(xs, axis=0)
    order = np.argsort(mx, kind="stable")
    return mx[order], np.mean(vs, axis=0)[order], np.full(len(mx), len(xs))
