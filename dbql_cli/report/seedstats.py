"""rliable's statistics over seeds (Agarwal et al., NeurIPS 2021; issue 11) on the DSMC GRP
of each seed's checkpoint: IQM with stratified-bootstrap intervals (per env at the final
checkpoint and at budgets, across envs on GRP / optimal), probability of improvement and
performance profiles. The bootstrap is done here as rliable's ``StratifiedBootstrap`` does
it (rliable 1.2.0's needs an ``arch`` that does not import with pandas 3), with a fixed seed."""

from __future__ import annotations

import dataclasses
import itertools
import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import pandas as pd
import scipy.stats
from rliable import metrics

from .order import ordered_configs

CONFIDENCE = 0.95
SCORE_DECIMALS = 9
PROFILE_TAUS = np.linspace(0.0, 1.0, 51)


def iqm(scores: np.ndarray) -> float:
    """Interquartile mean of a (runs × tasks) score matrix (rliable)."""
    return float(metrics.aggregate_iqm(np.asarray(scores, dtype=float)))


def _interval(stats: np.ndarray, size: float = CONFIDENCE) -> np.ndarray:
    return np.percentile(stats, [50 * (1 - size), 50 * (1 + size)], axis=0)


def stratified_bootstrap(
    func: Callable[[np.ndarray], float], scores: np.ndarray, reps: int, seed: int, size: float = CONFIDENCE
) -> tuple[float, float, float]:
    """``func`` on ``scores`` (runs × tasks) and its percentile interval, runs resampled
    within each task: (point estimate, low, high)."""
    x = np.asarray(scores, dtype=float).reshape(len(scores), -1)
    runs, tasks = x.shape
    idx = np.random.default_rng(seed).integers(0, runs, size=(reps, runs, tasks))
    resampled = x[idx, np.arange(tasks)[None, None, :]]  # (reps, runs, tasks)
    if func is iqm:  # rliable's aggregate_iqm of every resample at once
        stats = scipy.stats.trim_mean(resampled.reshape(reps, -1), proportiontocut=0.25, axis=1)
    else:
        stats = np.array([func(r) for r in resampled])
    lo, hi = _interval(stats, size)
    return float(func(x)), float(lo), float(hi)


def poi_bootstrap(
    x: np.ndarray, y: np.ndarray, reps: int, seed: int, size: float = CONFIDENCE
) -> tuple[float, float, float]:
    """P(X > Y) (rliable) with an interval from resampling the runs of X and of Y independently."""
    x = np.asarray(x, dtype=float).reshape(len(x), -1)
    y = np.asarray(y, dtype=float).reshape(len(y), -1)
    rng = np.random.default_rng(seed)
    ix = rng.integers(0, len(x), size=(reps, len(x)))
    iy = rng.integers(0, len(y), size=(reps, len(y)))
    lo, hi = _interval(_poi_many(x[ix], y[iy]), size)
    return float(metrics.probability_of_improvement(x, y)), float(lo), float(hi)


def _poi_many(x: np.ndarray, y: np.ndarray) -> np.ndarray:
    """rliable's probability of improvement for a batch of resamples (reps, runs, tasks):
    per task the Mann–Whitney share P(x > y) + ½·P(x = y), averaged over tasks."""
    gt = (x[:, :, None, :] > y[:, None, :, :]).mean(axis=(1, 2))
    eq = (x[:, :, None, :] == y[:, None, :, :]).mean(axis=(1, 2))
    return (gt + 0.5 * eq).mean(axis=1)


def profile(scores: np.ndarray, taus: np.ndarray, reps: int, seed: int) -> tuple[np.ndarray, ...]:
    """Performance profile: share of runs with a score > τ, and its bootstrap band."""
    x = np.asarray(scores, dtype=float).reshape(-1)
    point = np.array([np.mean(x > t) for t in taus])
    idx = np.random.default_rng(seed).integers(0, len(x), size=(reps, len(x)))
    lo, hi = _interval((x[idx][:, :, None] > taus[None, None, :]).mean(axis=1))
    return point, lo, hi


IQM_COLUMNS = ["env", "agent", "exploration", "n", "variant", "budget", "episode", "runs"]
IQM_COLUMNS += ["iqm", "iqm_low", "iqm_high", "mean"]
POI_COLUMNS = ["env", "x", "y", "runs_x", "runs_y", "p_x_better", "p_low", "p_high"]
OVERALL_COLUMNS = ["variant", "envs", "runs", "iqm_normalised", "iqm_low", "iqm_high"]


@dataclasses.dataclass
class SeedStats:
    """rliable's numbers for the tables and figures."""

    iqm: pd.DataFrame  # per env × configuration × budget (IQM_COLUMNS)
    overall: pd.DataFrame  # per configuration, across envs (GRP / optimal)
    poi: pd.DataFrame  # per env × pair of configurations
    profiles: dict[str, list[tuple[str, np.ndarray, np.ndarray, np.ndarray]]]  # env -> (variant, y, lo, hi)
    reps: int


def _value_at(seed: pd.DataFrame, episode: float | None) -> float:
    """A seed's GRP at its last checkpoint at or before ``episode`` (None: its final one)."""
    if episode is None:
        return float(seed["value"].iloc[-1])
    f = seed[seed["episode"] <= episode + 1e-9]
    return float(f["value"].iloc[-1]) if len(f) else math.nan


def scores(seeds: Sequence[pd.DataFrame], episode: float | None = None) -> np.ndarray:
    """Each seed's score at ``episode`` (None: its final checkpoint), rounded to
    ``SCORE_DECIMALS`` (float noise of exact evaluation is not a difference)."""
    return np.round(np.array([_value_at(s, episode) for s in seeds], dtype=float), SCORE_DECIMALS)


def compute(a: Any) -> SeedStats:
    """IQM, probability of improvement and performance profiles of an ``Analysis``."""
    p = a.params
    reps, seed = int(p.bootstrap_reps), int(p.bootstrap_seed)
    rows, poi_rows, overall_rows = [], [], []
    profiles: dict[str, list] = {}
    finals: dict[str, dict[str, np.ndarray]] = {}  # variant -> env -> final GRP / optimal per seed
    ordered = ordered_configs(a.configs)
    for env in dict.fromkeys(c["env"] for c in ordered):
        cfgs = [c for c in ordered if c["env"] == env and "grp" in a.dsmc.get(c["group"], {})]
        if not cfgs:
            continue
        reached = min(
            min(s["episode"].iloc[-1] for s in a.dsmc[c["group"]]["grp"].seeds.values()) for c in cfgs
        )
        budgets = [(f"{b:.0%} ({int(round(b * reached))} ep.)", b * reached) for b in p.budgets]
        scores_final: dict[str, np.ndarray] = {}
        for c in cfgs:
            seeds = list(a.dsmc[c["group"]]["grp"].seeds.values())
            for label, episode in [("final", None), *budgets]:
                v = scores(seeds, episode)
                v = v[~np.isnan(v)]
                if not len(v):
                    continue
                config = (env, c["agent"], c["exploration"], int(c["n"]), c["variant"])
                at = math.nan if episode is None else float(episode)
                ci = stratified_bootstrap(iqm, v, reps, seed)
                rows.append((*config, label, at, len(v), *ci, float(np.mean(v))))
                if episode is None:
                    scores_final[c["variant"]] = v
        opt = a.optimal.get(env, {}).get("grp")
        normalise = opt is not None and opt > 0
        profiles[env] = []
        for variant, v in scores_final.items():
            if normalise:
                finals.setdefault(variant, {})[env] = v / opt
            profiles[env].append((variant, *profile(v / opt if normalise else v, PROFILE_TAUS, reps, seed)))
        for (vx, x), (vy, y) in itertools.combinations(scores_final.items(), 2):
            poi_rows.append((env, vx, vy, len(x), len(y), *poi_bootstrap(x, y, reps, seed)))
    for variant, per_env in finals.items():
        runs = min(len(v) for v in per_env.values())
        matrix = np.column_stack([v[:runs] for v in per_env.values()])
        overall_rows.append((variant, len(per_env), runs, *stratified_bootstrap(iqm, matrix, reps, seed)))
    frames = [
        pd.DataFrame(r, columns=cols)
        for r, cols in ((rows, IQM_COLUMNS), (overall_rows, OVERALL_COLUMNS), (poi_rows, POI_COLUMNS))
    ]
    return SeedStats(*frames, profiles, reps)


def note(seeds: Sequence[int] = ()) -> str:
    """What the numbers are, and the warning about few seeds."""
    few = min(seeds) if len(seeds) else 0
    text = (
        "IQM and [CI]: rliable, see seed statistics in Parameters and definitions; score = DSMC GRP of each "
        "seed's checkpoint at the report's horizon (final, or the last checkpoint at or before the budget)."
    )
    if few and few < 10:
        text += (
            f" With {few} seeds these intervals are wide and unreliable: a bootstrap of {few} values "
            "cannot resolve small differences"
            + (", and the IQM of 3 runs on one env trims nothing (it is the mean)" if few <= 3 else "")
            + "; read them as a statement of how little the seeds tell."
        )
    return text
