"""Curves, classifications and the numbers of the report's tables (spec §7, thesis §6).

The definitions are fixed before any data is seen; the report states them (html.parameters,
the tables' notes). Verdicts are read from the data, never from the display-only LOESS line
(issue 11); a random policy already scores above 0 on some envs, hence "better than random"."""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Iterator, Sequence
from typing import Any

import numpy as np
import pandas as pd

from . import smoothing
from .load import RunSet
from .order import METHOD_ORDER, TIMER_SECTIONS

LEARNED_THRESHOLD = 0.0
LEARNED_MIN_TAIL = 0.10  # a final stretch: one lucky last point is not learning
MIN_SECTION = 0.05
NOISE_Z = 2.0
MIN_RUN = 0.01
COMPARE_POINTS = 1000

MEASURES = ("return", "grp")
AXES = ("episodes", "time")
AXIS_COLUMN = {"episodes": "episode", "time": "wall_time"}
#: dsmc.csv rows of the env rather than of a checkpoint.
REFERENCE_METHODS = ("optimal", "random")
CURVE_TRAIN = "seed-mean SMA (k = {k})"
CURVE_DSMC = "seed means of the checkpoints"


@dataclasses.dataclass(frozen=True)
class Params:
    """The report's fixed parameters (defaults: spec §7; change only on request)."""

    sma_window: int = smoothing.SMA_WINDOW
    loess_frac: float = smoothing.LOESS_FRAC
    loess_it: int = smoothing.LOESS_IT
    horizon: str | None = None
    learned_threshold: float = LEARNED_THRESHOLD
    learned_min_tail: float = LEARNED_MIN_TAIL
    reach_fraction: float = 0.90
    tie_return: float = 1.0  # return units
    tie_grp: float = 0.01  # the DSMC precision ε of the thesis
    min_section: float = MIN_SECTION
    stable_last_k: int = 5
    bootstrap_reps: int = 2000
    bootstrap_seed: int = 0
    budgets: tuple[float, ...] = (0.25, 0.5)

    def tie(self, measure: str) -> float:
        return self.tie_grp if measure == "grp" else self.tie_return


def learned_from(x: np.ndarray, y: np.ndarray, threshold: float = LEARNED_THRESHOLD) -> float | None:
    """The first x from which ``y > threshold`` holds to the end; None if the last y is not."""
    y = np.asarray(y, dtype=float)
    if y.size == 0 or not y[-1] > threshold:
        return None
    below = np.flatnonzero(~(y > threshold))
    return float(np.asarray(x, dtype=float)[0 if below.size == 0 else below[-1] + 1])


def is_learned(
    x: np.ndarray, y: np.ndarray, threshold: float = LEARNED_THRESHOLD, min_tail: float = LEARNED_MIN_TAIL
) -> bool:
    """``y`` stays above ``threshold`` on a final stretch of at least ``min_tail`` of the x-range."""
    x = np.asarray(x, dtype=float)
    start = learned_from(x, y, threshold)
    if start is None:
        return False
    span = x[-1] - x[0]
    return span == 0 or (x[-1] - start) >= min_tail * span


def settled(x: np.ndarray, y: np.ndarray, window: int) -> tuple[np.ndarray, np.ndarray]:
    """The part of an SMA curve whose window is full (episode >= k), if any: one early return
    of 100 is an SMA of 100, so best values and threshold crossings are read from the rest."""
    full = np.asarray(x) >= window
    return (x[full], y[full]) if full.any() else (x, y)


def first_reach(x: np.ndarray, y: np.ndarray, threshold: float) -> float | None:
    """The first x at which ``y >= threshold``; None if never."""
    hits = np.flatnonzero(np.asarray(y, dtype=float) >= threshold)
    return float(np.asarray(x, dtype=float)[hits[0]]) if hits.size else None


@dataclasses.dataclass(frozen=True)
class Comparison:
    """How curve A (n > 1) compares with curve B (n = 1) on their common x-range."""

    verdict: str  # strict | partial | none | n/a
    better: float  # share of the common range where A is better
    worse: float
    at_end: str  # better | equal | worse | n/a
    x_from: float
    x_to: float
    converged_at: float | None  # start of the final stretch of equality, if any


NO_COMPARISON = Comparison("n/a", math.nan, math.nan, "n/a", math.nan, math.nan, None)


def compare(
    a: tuple[np.ndarray, np.ndarray],
    b: tuple[np.ndarray, np.ndarray],
    tie: float,
    min_section: float = MIN_SECTION,
    points: int = COMPARE_POINTS,
    se_a: np.ndarray | None = None,
    se_b: np.ndarray | None = None,
) -> Comparison:
    """Strict / partial / no improvement of curve ``a`` (n > 1) over ``b`` (n = 1), x increasing.

    On ``points`` points of the common range, ``a`` is better (worse) where it is higher
    (lower) by more than ``tie`` and, given standard errors at the curves' x, by more than
    ``NOISE_Z`` of them; runs of at most ``MIN_RUN`` of the range do not change the state; a
    leading and a final (converged) stretch of equality are ignored. strict: better all the
    way in between, on at least ``min_section``; partial: better on a contiguous section of
    ``min_section``; else none.
    """
    (xa, ya), (xb, yb) = a, b
    if len(xa) == 0 or len(xb) == 0:
        return NO_COMPARISON
    lo, hi = max(xa[0], xb[0]), min(xa[-1], xb[-1])
    if hi < lo:
        return NO_COMPARISON
    grid = np.array([lo]) if hi == lo else np.linspace(lo, hi, points)
    diff = np.interp(grid, xa, ya) - np.interp(grid, xb, yb)
    band = np.full(len(grid), float(tie))
    if se_a is not None and se_b is not None:
        noise = np.sqrt(np.interp(grid, xa, se_a) ** 2 + np.interp(grid, xb, se_b) ** 2)
        band = np.maximum(band, NOISE_Z * noise)
    state = np.where(diff > band, 1, np.where(diff < -band, -1, 0))
    m = len(state)
    state = _drop_blips(state, math.ceil(MIN_RUN * m) if m > 1 else 0)
    need = max(1, math.ceil(min_section * m))
    nonzero = np.flatnonzero(state != 0)
    at_end = {1: "better", 0: "equal", -1: "worse"}[int(state[-1])]
    better, worse = float(np.mean(state == 1)), float(np.mean(state == -1))
    if nonzero.size == 0:  # equal everywhere
        return Comparison("none", better, worse, at_end, lo, hi, float(grid[0]))
    first, last = nonzero[0], nonzero[-1]
    converged_at = float(grid[last + 1]) if last + 1 < m else None
    core = state[first : last + 1]
    if np.all(core == 1) and core.size >= need:
        verdict = "strict"
    elif _longest_run(state == 1) >= need:
        verdict = "partial"
    else:
        verdict = "none"
    return Comparison(verdict, better, worse, at_end, float(lo), float(hi), converged_at)


def _runs(state: np.ndarray) -> list[tuple[int, int]]:
    edges = np.flatnonzero(np.diff(state)) + 1
    return list(zip(np.r_[0, edges], np.r_[edges, len(state)], strict=True))


def _drop_blips(state: np.ndarray, longest: int) -> np.ndarray:
    """Runs of at most ``longest`` points do not change the state: a short better/worse run
    becomes equal; a short equal run between two runs of the same sign takes that sign."""
    if longest < 1 or len(state) == 0:
        return state
    out = state.copy()
    for start, stop in _runs(state):
        if out[start] != 0 and stop - start <= longest:
            out[start:stop] = 0
    runs = _runs(out)
    for i in range(1, len(runs) - 1):
        start, stop = runs[i]
        before, after = out[runs[i - 1][0]], out[runs[i + 1][0]]
        if out[start] == 0 and stop - start <= longest and before == after != 0:
            out[start:stop] = before
    return out


def _longest_run(mask: np.ndarray) -> int:
    return max((stop - start for start, stop in _runs(mask) if mask[start]), default=0)


@dataclasses.dataclass
class SeedTrain:
    episode: np.ndarray
    wall_time: np.ndarray | None
    sma: np.ndarray
    se: np.ndarray  # standard error of each SMA value


@dataclasses.dataclass
class TrainCurves:
    """Training return SMA of one configuration: per seed and mean over seeds."""

    seeds: dict[int, SeedTrain]
    mean: dict[str, tuple[np.ndarray, np.ndarray]]  # axis -> (x, mean SMA)
    se: dict[str, np.ndarray]  # axis -> standard error of the mean SMA (at mean's x)


@dataclasses.dataclass
class DsmcCurves:
    """One DSMC measure of one configuration at one horizon."""

    seeds: dict[int, pd.DataFrame]  # episode, wall_time, value, low, high, method
    mean: dict[str, tuple[np.ndarray, np.ndarray]]  # axis -> (x, seed mean)
    smooth: dict[str, tuple[np.ndarray, np.ndarray]]  # axis -> (x, LOESS of the seed mean)
    methods: list[str]


@dataclasses.dataclass
class Analysis:
    """Everything the figures and tables draw from."""

    rs: RunSet
    params: Params
    configs: pd.DataFrame  # one row per configuration (group)
    train: dict[str, TrainCurves]
    dsmc: dict[str, dict[str, DsmcCurves]]  # group -> measure -> curves
    horizon: dict[str, str]  # env -> horizon used
    horizons_present: dict[str, list[str]]  # env -> every policy horizon in dsmc.csv
    optimal: dict[str, dict[str, float]]  # env -> measure -> optimal value at the horizon
    random: dict[str, dict[str, float]]  # env -> measure -> uniform random policy's value at the horizon
    random_train: dict[str, float | None]  # env -> random policy's return within the training T
    train_threshold: dict[str, float | None]
    grp_threshold: dict[str, tuple[float, str] | None]  # env -> (value, what it is)
    learning: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)
    dsmc_table: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)
    improvement: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)
    timers: pd.DataFrame = dataclasses.field(default_factory=pd.DataFrame)
    seedstats: Any = None  # seedstats.SeedStats (rliable numbers), set by analyse


def _train_curves(rs: RunSet, p: Params) -> dict[str, TrainCurves]:
    out: dict[str, TrainCurves] = {}
    if rs.episodes.empty:
        return out
    has_time = "wall_time" in rs.episodes.columns
    for group, frame in rs.episodes.groupby("group", sort=False):
        seeds: dict[int, SeedTrain] = {}
        for seed, f in frame.groupby("seed", sort=True):
            wt = f["wall_time"].to_numpy(float) if has_time else None
            if wt is not None:
                # NaN: this run's episodes.csv has no wall_time column; a resumed run's clock must not go back
                wt = None if np.isnan(wt).any() else np.maximum.accumulate(wt)
            r = f["return"].to_numpy(float)
            seeds[int(seed)] = SeedTrain(
                f["episode"].to_numpy(float),
                wt,
                smoothing.sma(r, p.sma_window),
                smoothing.sma_se(r, p.sma_window),
            )
        ss = list(seeds.values())
        mean_of = {"episodes": smoothing.seed_mean_by_episode}
        if has_time and all(s.wall_time is not None for s in ss):
            mean_of["time"] = smoothing.seed_mean_by_time
        mean, se = {}, {}
        for axis, seed_mean in mean_of.items():
            xs = [s.episode if axis == "episodes" else s.wall_time for s in ss]
            mean[axis] = seed_mean([(x, s.sma) for x, s in zip(xs, ss, strict=True)])
            # SE of a mean of independent seeds: sqrt(mean of the seeds' SE^2 / seeds).
            se[axis] = np.sqrt(seed_mean([(x, s.se**2) for x, s in zip(xs, ss, strict=True)])[1] / len(ss))
        out[str(group)] = TrainCurves(seeds, mean, se)
    return out


def _horizon_sort(h: str) -> float:
    try:
        return float(h)
    except ValueError:
        return math.inf


def _choose_horizons(rs: RunSet, p: Params) -> tuple[dict[str, str], dict[str, list[str]]]:
    chosen: dict[str, str] = {}
    present: dict[str, list[str]] = {}
    if rs.dsmc.empty:
        return chosen, present
    policy = rs.dsmc[~rs.dsmc["method"].isin(REFERENCE_METHODS)]
    for env, f in policy.groupby("env"):
        counts = f["horizon"].value_counts()
        present[str(env)] = sorted(counts.index, key=_horizon_sort)
        if p.horizon is None:
            # The horizon most rows have; ties go to the smaller horizon (the training T).
            chosen[str(env)] = max(counts.index, key=lambda h: (counts[h], -_horizon_sort(h)))
        elif p.horizon in counts.index:
            chosen[str(env)] = p.horizon
    return chosen, present


def _policy_rows(f: pd.DataFrame) -> tuple[pd.DataFrame, str | None]:
    """The rows of the preferred evaluation method of one run at one horizon."""
    methods = [m for m in METHOD_ORDER if (f["method"] == m).any()]
    methods += sorted(set(f["method"]) - set(METHOD_ORDER) - set(REFERENCE_METHODS))
    return (f[f["method"] == methods[0]], methods[0]) if methods else (f.iloc[0:0], None)


def value_range(rs: RunSet, env: str, measure: str) -> tuple[float, float]:
    """The range a DSMC measure can take: GRP [0, 1]; return [bad_reward, goal_reward]."""
    if measure == "grp":
        return 0.0, 1.0
    cfg = rs.runs.loc[rs.runs["env"] == env, "config"]
    flat = cfg.iloc[0] if len(cfg) else {}
    try:
        bad, goal = float(flat.get("env.bad_reward", -20.0)), float(flat.get("env.goal_reward", 100.0))
    except (TypeError, ValueError):
        return -20.0, 100.0
    return min(bad, 0.0), max(goal, 0.0)


def _dsmc_curves(rs: RunSet, p: Params, horizon: dict[str, str]) -> dict[str, dict[str, DsmcCurves]]:
    out: dict[str, dict[str, DsmcCurves]] = {}
    if rs.dsmc.empty:
        return out
    for group, frame in rs.dsmc[~rs.dsmc["method"].isin(REFERENCE_METHODS)].groupby("group", sort=False):
        env = str(frame["env"].iloc[0])
        frame = frame[frame["horizon"] == horizon.get(env)]
        per_measure: dict[str, DsmcCurves] = {}
        for measure in MEASURES:
            seeds: dict[int, pd.DataFrame] = {}
            for seed, f in frame.groupby("seed", sort=True):
                rows, method = _policy_rows(f)
                if method is None or rows.empty:
                    continue
                rows = rows.drop_duplicates("episode", keep="last").sort_values("episode")
                cols = {"episode": "episode", "wall_time": "wall_time", measure: "value"}
                cols |= {f"{measure}_low": "low", f"{measure}_high": "high"}
                rows = rows[list(cols)].rename(columns=cols).astype(float).reset_index(drop=True)
                seeds[int(seed)] = rows.assign(method=method)
            if not seeds:
                continue
            lo, hi = value_range(rs, env, measure)
            mean, smooth = {}, {}
            for axis, col in AXIS_COLUMN.items():
                if axis == "time" and any(s[col].isna().any() for s in seeds.values()):
                    continue
                x, y, _ = smoothing.match_checkpoints(list(seeds.values()), col, "value")
                mean[axis] = (x, y)
                # A local linear fit overshoots at the ends; a GRP below 0 is not a result.
                smooth[axis] = (x, np.clip(smoothing.loess(x, y, p.loess_frac, p.loess_it), lo, hi))
            methods = sorted({s["method"].iloc[0] for s in seeds.values()})
            per_measure[measure] = DsmcCurves(seeds, mean, smooth, methods)
        if per_measure:
            out[str(group)] = per_measure
    return out


def _reference(rs: RunSet, horizon: dict[str, str], method: str) -> dict[str, dict[str, float]]:
    """Per env, the ``method`` reference row's values (``optimal`` or ``random``) at the horizon."""
    out: dict[str, dict[str, float]] = {}
    if rs.dsmc.empty:
        return out
    for env, f in rs.dsmc[rs.dsmc["method"] == method].groupby("env"):
        f = f[f["horizon"] == horizon.get(str(env))]
        if not f.empty:
            # Every run repeats the reference; the median is robust to a stray row from
            # a different model version.
            out[str(env)] = {m: float(f[m].median()) for m in MEASURES}
    return out


def _random_train(rs: RunSet) -> dict[str, float | None]:
    """Per env, the random policy's expected return within the training step limit T."""
    out: dict[str, float | None] = {}
    for env, f in rs.runs.groupby("env"):
        flat = f["config"].iloc[0]
        try:
            label = str(int(flat.get("train.max_episode_steps", flat.get("env.max_steps"))))
        except (TypeError, ValueError):
            out[str(env)] = None
            continue
        out[str(env)] = _reference(rs, {str(env): label}, "random").get(str(env), {}).get("return")
    return out


def _time_of_episode(tc: TrainCurves, episode: float) -> float:
    """The latest wall time (over seeds) at which ``episode`` was reached."""
    times = [
        float(s.wall_time[np.searchsorted(s.episode, episode)])
        for s in tc.seeds.values()
        if s.wall_time is not None and len(s.episode) and episode <= s.episode[-1]
    ]
    return max(times, default=-math.inf)


def _above_from(x: np.ndarray, y: np.ndarray, floor: float | None, tie: float, p: Params) -> tuple[Any, Any]:
    """(is the curve above ``floor + tie`` on its final stretch?, from which x) — None without a floor."""
    if floor is None or not len(x):
        return None, None
    return is_learned(x, y, floor + tie, p.learned_min_tail), learned_from(x, y, floor + tie)


def floor(a: Analysis, env: str, measure: str) -> float:
    """The bar of "learned" per seed: the uniform random policy's value plus the tie (0 + tie
    without a random reference)."""
    rnd = a.random.get(env, {}).get(measure)
    return (a.params.learned_threshold if rnd is None else rnd) + a.params.tie(measure)


def seed_learned(seed: pd.DataFrame, bar: float, p: Params) -> bool:
    """A seed's DSMC checkpoints stay above ``bar`` on their final stretch (thesis §6.2, per seed)."""
    return is_learned(seed["episode"].to_numpy(float), seed["value"].to_numpy(float), bar, p.learned_min_tail)


def first_all_seeds(seeds: Sequence[pd.DataFrame], axis: str, threshold: float) -> float | None:
    """The first matched checkpoint at which *every* seed is at or above ``threshold``; by
    time, the latest seed's wall time of that checkpoint."""
    xs, values = smoothing.matched_checkpoints(seeds, AXIS_COLUMN[axis], "value")
    if not len(xs):
        return None
    x = np.max(xs, axis=0)
    order = np.argsort(x, kind="stable")
    return first_reach(x[order], np.min(values, axis=0)[order], threshold)


def stability(seeds: Sequence[pd.DataFrame], threshold: float | None, k: int) -> tuple[float, float]:
    """(mean over seeds, lowest seed) of the share of a seed's last ``k`` checkpoints at or
    above ``threshold``; NaN without a threshold."""
    shares = [tail_share(s, threshold, k) for s in seeds if len(s)] if threshold is not None else []
    return (float(np.mean(shares)), float(np.min(shares))) if shares else (math.nan, math.nan)


def tail_share(seed: pd.DataFrame, threshold: float, k: int) -> float:
    """The share of a seed's last ``k`` checkpoints whose value is at or above ``threshold``."""
    return float(np.mean(seed["value"].to_numpy(float)[-k:] >= threshold))


_CONFIG_COLS = ["env", "agent", "exploration", "n", "variant", "group", "seeds", "episodes", "wall_time"]


def _train_row(a: Analysis, tc: TrainCurves, env: str) -> dict[str, Any]:
    p = a.params
    x, y = tc.mean["episodes"]
    floor = a.random_train.get(env)
    sx, sy = settled(x, y, p.sma_window)
    thr = a.train_threshold.get(env)
    row: dict[str, Any] = {
        "learned": is_learned(x, y, p.learned_threshold, p.learned_min_tail) if len(x) else False,
        "learned_from_episode": learned_from(x, y, p.learned_threshold) if len(x) else None,
        "seeds_learned": sum(
            is_learned(s.episode, s.sma, p.learned_threshold, p.learned_min_tail) for s in tc.seeds.values()
        ),
        "train_random_return": floor,
    }
    above = _above_from(x, y, floor, p.tie_return, p)
    row["better_than_random"], row["better_than_random_from_episode"] = above
    row["final_sma"] = float(y[-1]) if len(y) else math.nan
    row["best_sma"] = float(np.max(sy)) if len(sy) else math.nan
    row["episodes_to_threshold"] = first_reach(sx, sy, thr) if thr is not None and len(sx) else None
    row["seconds_to_threshold"] = None
    if "time" in tc.mean and thr is not None and len(sx):
        # The wall-time curve from the time the episode curve settles.
        tx, ty = tc.mean["time"]
        keep = tx >= _time_of_episode(tc, float(sx[0]))
        row["seconds_to_threshold"] = first_reach(tx[keep], ty[keep], thr) if keep.any() else None
    return row


def _learning_table(a: Analysis) -> pd.DataFrame:
    p = a.params
    rows = []
    for _, c in a.configs.iterrows():
        env, dc = c["env"], a.dsmc.get(c["group"], {})
        row: dict[str, Any] = {k: c[k] for k in _CONFIG_COLS}
        if c["group"] in a.train:
            row.update(_train_row(a, a.train[c["group"]], env))
        for measure in MEASURES:
            cur, learned, above, start, seeds_above = dc.get(measure), None, None, None, None
            if cur is not None and "episodes" in cur.mean:
                x, y = cur.mean["episodes"]
                learned = is_learned(x, y, p.learned_threshold, p.learned_min_tail)
                above, start = _above_from(x, y, a.random.get(env, {}).get(measure), p.tie(measure), p)
                seeds_above = sum(seed_learned(s, floor(a, env, measure), p) for s in cur.seeds.values())
            row[f"dsmc_{measure}_learned"] = learned
            row[f"dsmc_{measure}_better_than_random"] = above
            row[f"dsmc_{measure}_better_than_random_from_episode"] = start
            row[f"dsmc_{measure}_seeds_above_random"] = seeds_above
        cur, thr = dc.get("grp"), a.grp_threshold.get(env)
        seeds = list(cur.seeds.values()) if cur is not None else []
        for axis, what in (("episodes", "episodes"), ("time", "seconds")):
            col = f"dsmc_grp_{what}_to_threshold"
            found = cur is not None and thr is not None and axis in cur.mean
            row[col] = first_reach(*cur.mean[axis], thr[0]) if found else None
            row[f"{col}_all_seeds"] = first_all_seeds(seeds, axis, thr[0]) if found else None
        stable = stability(seeds, thr[0] if thr else None, p.stable_last_k)
        row["dsmc_grp_stable_share"], row["dsmc_grp_stable_share_min_seed"] = stable
        rows.append(row)
    return pd.DataFrame(rows)


def _dsmc_table(a: Analysis) -> pd.DataFrame:
    rows = []
    for _, c in a.configs.iterrows():
        dc = a.dsmc.get(c["group"])
        if not dc:
            continue
        env = c["env"]
        row: dict[str, Any] = {k: c[k] for k in _CONFIG_COLS}
        row["horizon"] = a.horizon.get(env)
        row["method"] = "/".join(sorted(set().union(*(cur.methods for cur in dc.values()))))
        row["checkpoints"] = max(len(s) for cur in dc.values() for s in cur.seeds.values())
        for measure, cur in dc.items():
            final, best = _final_and_best(cur)
            row.update({f"final_{measure}{k}": v for k, v in final.items()})
            row.update({f"best_{measure}{k}": v for k, v in best.items()})
            opt = a.optimal.get(env, {}).get(measure)
            rnd = a.random.get(env, {}).get(measure)
            row[f"optimal_{measure}"] = opt
            row[f"random_{measure}"] = rnd
            ok = opt is not None and opt > 0
            row[f"final_{measure}_ratio"] = row[f"final_{measure}"] / opt if ok else None
            row[f"best_{measure}_ratio"] = row[f"best_{measure}"] / opt if ok else None
            # Share of the way from random (0) to optimal (1): the final seed mean.
            span = None if opt is None or rnd is None else opt - rnd
            good = span is not None and span > 1e-12
            row[f"final_{measure}_normalised"] = (row[f"final_{measure}"] - rnd) / span if good else None
            row[f"final_{measure}_better_than_random"] = (
                None if rnd is None else bool(row[f"final_{measure}"] > rnd + a.params.tie(measure))
            )
        rows.append(row)
    return pd.DataFrame(rows)


def _final_and_best(cur: DsmcCurves) -> tuple[dict[str, float], dict[str, float]]:
    """Seed means of the last and of the best checkpoint, with mean interval bounds (which
    contain the mean of the true values when every seed's interval holds: union bound)."""
    seeds = list(cur.seeds.values())
    last = {col: [float(s[col].iloc[-1]) for s in seeds] for col in ("value", "low", "high", "episode")}
    mean = {col: float(np.mean(v)) for col, v in last.items()}
    final = {"": mean["value"], "_low": mean["low"], "_high": mean["high"], "_seed_min": min(last["value"])}
    final |= {"_seed_max": max(last["value"]), "_episode": mean["episode"]}
    # Best: the checkpoint (matched across seeds) with the highest seed mean.
    x, v, _ = smoothing.match_checkpoints(seeds, "episode", "value")
    if not len(v):
        return final, dict.fromkeys(["", "_low", "_high", "_episode"], math.nan)
    i = int(np.argmax(v))
    best = {f"_{c}": float(smoothing.match_checkpoints(seeds, "episode", c)[1][i]) for c in ("low", "high")}
    return final, {"": float(v[i]), **best, "_episode": float(x[i])}


_COMPARISON_COLUMNS = "verdict better_share worse_share at_end x_from x_to converged_at".split()


def _improvement_table(a: Analysis) -> pd.DataFrame:
    rows = []
    family = ["env", "agent", "exploration"] + [f"by:{k}" for k in a.rs.group_by]
    for _, fam in a.configs.groupby(family, sort=False, dropna=False):
        base = fam[fam["n"] == 1]
        if base.empty:
            continue
        b = base.iloc[0]
        for _, c in fam[fam["n"] > 1].iterrows():
            for measure, axis, (ca, cb), tie, ses, curve in _comparable(a, c["group"], b["group"]):
                comp = NO_COMPARISON
                if ca is not None and cb is not None:
                    comp = compare(ca, cb, tie, a.params.min_section, se_a=ses[0], se_b=ses[1])
                row = {k: c[k] for k in ("env", "agent", "exploration", "n")} | {"baseline": b["variant"]}
                row |= {"variant": c["variant"], "measure": measure, "timescale": axis}
                row |= dict(zip(_COMPARISON_COLUMNS, dataclasses.astuple(comp), strict=True))
                rows.append(row | {"tie": tie, "curve": curve})
    return pd.DataFrame(rows)


def _comparable(a: Analysis, ga: str, gb: str) -> Iterator[tuple]:
    """(measure, axis, (curve n>1, curve n=1), tie, (SE n>1, SE n=1), curve name) per
    comparison, on the data (seed-mean SMA, seed means of the checkpoints), never LOESS."""
    p = a.params
    ta, tb = a.train.get(ga), a.train.get(gb)
    for axis in AXES:
        pair = (ta.mean.get(axis) if ta else None, tb.mean.get(axis) if tb else None)
        ses = (ta.se.get(axis) if ta else None, tb.se.get(axis) if tb else None)
        yield "train_return", axis, pair, p.tie_return, ses, CURVE_TRAIN.format(k=p.sma_window)
    for measure in MEASURES:
        da, db = a.dsmc.get(ga, {}).get(measure), a.dsmc.get(gb, {}).get(measure)
        for axis in AXES:
            pair = (da.mean.get(axis) if da else None, db.mean.get(axis) if db else None)
            yield f"dsmc_{measure}", axis, pair, p.tie(measure), (None, None), CURVE_DSMC


def _timers_table(a: Analysis) -> pd.DataFrame:
    t, runs = a.rs.timers, a.rs.runs
    rows = []
    for _, c in a.configs.iterrows():
        mine = runs.loc[runs["group"] == c["group"]]
        f = t[t["group"] == c["group"]] if not t.empty else t
        if f.empty and mine["cache_hit_rate"].isna().all():
            continue  # nothing timed
        row: dict[str, Any] = {k: c[k] for k in _CONFIG_COLS}
        for section in TIMER_SECTIONS:
            s = f[f["section"] == section]["mean"] if not f.empty else pd.Series(dtype=float)
            row[f"{section}_ms"] = float(s.mean() * 1e3) if len(s) else math.nan
        hr = mine["cache_hit_rate"].dropna()
        row["cache_hit_rate"] = float(hr.mean()) if len(hr) else math.nan
        ran = mine.get("implementation", pd.Series(dtype=str))
        row["implementation"] = "; ".join(sorted({str(v) for v in ran.dropna() if v})) or "—"
        rows.append(row)
    return pd.DataFrame(rows)


def _configs(rs: RunSet) -> pd.DataFrame:
    rows = []
    for group, f in rs.runs.groupby("group", sort=False):
        first = f.iloc[0]
        row = {
            **{k: first[k] for k in ("env", "agent", "exploration")},
            "n": int(first["n"]),
            "variant": first["variant"],
            "group": group,
            "seeds": len(f),
            "episodes": float(f["episodes"].mean()),
            "wall_time": float(f["wall_time"].mean()),
        }
        row.update({f"by:{k}": str(first["config"].get(k)) for k in rs.group_by})
        rows.append(row)
    return pd.DataFrame(rows)


def _thresholds(a: Analysis) -> None:
    r = a.params.reach_fraction
    for env, f in a.configs.groupby("env"):
        env = str(env)
        sma = [settled(*a.train[g].mean["episodes"], a.params.sma_window)[1] for g in f["group"]]
        best = max((float(np.max(y)) for y in sma if len(y)), default=math.nan)
        a.train_threshold[env] = r * best if best > 0 else None
        opt = a.optimal.get(env, {}).get("grp")
        if opt is not None and opt > 0:
            a.grp_threshold[env] = (r * opt, f"{r:.0%} of the optimal GRP {opt:.4g}")
            continue
        grp = [
            a.dsmc[g]["grp"].mean.get("episodes", ((), ()))[1]
            for g in f["group"]
            if "grp" in a.dsmc.get(g, {})
        ]
        top = max((float(np.max(y)) for y in grp if len(y)), default=math.nan)
        what = f"{r:.0%} of the best seed-mean GRP {top:.4g} (no optimal rows)"
        a.grp_threshold[env] = (r * top, what) if top > 0 else None


def analyse(rs: RunSet, params: Params | None = None) -> Analysis:
    """Curves, classifications and table frames for a loaded run set."""
    p = params or Params()
    horizon, present = _choose_horizons(rs, p)
    a = Analysis(
        rs,
        p,
        _configs(rs),
        _train_curves(rs, p),
        _dsmc_curves(rs, p, horizon),
        horizon,
        present,
        _reference(rs, horizon, "optimal"),
        _reference(rs, horizon, "random"),
        _random_train(rs),
        train_threshold={},
        grp_threshold={},
    )
    _thresholds(a)
    if not a.configs.empty:
        a.learning = _learning_table(a)
        a.dsmc_table = _dsmc_table(a)
        a.improvement = _improvement_table(a)
        a.timers = _timers_table(a)
        from . import seedstats  # rliable's statistics over seeds

        a.seedstats = seedstats.compute(a)
    return a


def families(a: Analysis) -> list[tuple[tuple[Any, ...], pd.DataFrame]]:
    """Configurations grouped by env · agent · exploration (· --group-by): the "by n" plots."""
    keys = ["env", "agent", "exploration"] + [f"by:{k}" for k in a.rs.group_by]
    return [
        (k if isinstance(k, tuple) else (k,), f.sort_values("n"))
        for k, f in a.configs.groupby(keys, sort=False)
    ]


def envs(a: Analysis) -> Sequence[str]:
    return list(dict.fromkeys(a.configs["env"])) if not a.configs.empty else []
