"""Find the runs under some paths and read them into tidy frames (docs/run-directory.md).

A directory is a run iff it holds ``config.yaml`` and ``episodes.csv``. Directories that
look like a run but are not one (a Hydra job dir with ``.hydra/`` or ``summary.json`` but
no ``config.yaml``/``episodes.csv``), runs that are not finished (``summary.json`` status
other than ``complete``) and runs whose files cannot be read are *skipped* with a reason;
they never stop the report. Runs excluded by ``--where`` are counted, not skipped.

Every frame carries the run's keys: ``run`` (path relative to the inputs), ``env``,
``agent``, ``exploration``, ``n``, ``seed``, ``variant`` (the curve a run belongs to:
agent · exploration · n, plus any ``--group-by`` keys) and ``group`` (env + variant).
Only plain files are read; nothing here imports torch.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from ..errors import DbqlError

#: Written into every report directory so that discovery never mistakes one for runs.
REPORT_MARKER = ".dbql-report"
#: Directories below a run that are never runs themselves.
_NOT_RUNS = {"checkpoints", "resume", ".hydra", "__pycache__", ".git", ".venv"}
_EPISODE_COLUMNS = ["episode", "global_step", "return", "length", "goal", "epsilon", "wall_time"]
_DSMC_REQUIRED = ["episode", "method", "horizon", "grp", "return"]
_DSMC_OPTIONAL = [
    "checkpoint",
    "global_step",
    "wall_time",
    "grp_low",
    "grp_high",
    "return_low",
    "return_high",
    "n_runs",
    "cut_off",
    "eps",
    "delta",
]
#: ``where`` shorthands for the run keys.
KEY_ALIASES = {"env": "env.name", "agent": "agent.name", "exploration": "exploration.name"}
#: Config keys that, when set, make a run a timeout (fixed wall-clock budget) experiment.
_TIME_BUDGET_KEYS = (
    "train.seconds",
    "train.max_seconds",
    "train.time_limit",
    "train.timeout",
    "train.wall_seconds",
    "train.budget_seconds",
)


@dataclasses.dataclass(frozen=True)
class Skipped:
    """A directory that looked like a run but could not be reported, and why."""

    path: str
    reason: str


@dataclasses.dataclass(frozen=True)
class Filter:
    """``key=value[,value...]`` or ``key!=value[,...]`` over a run's flattened config."""

    key: str
    values: tuple[str, ...]
    negate: bool = False

    @classmethod
    def parse(cls, text: str) -> Filter:
        negate = "!=" in text
        key, sep, value = text.partition("!=" if negate else "=")
        key, value = key.strip(), value.strip()
        if not sep or not key or not value:
            raise DbqlError(f"--where expects KEY=VALUE or KEY!=VALUE, got {text!r}")
        return cls(KEY_ALIASES.get(key, key), tuple(v.strip() for v in value.split(",")), negate)

    def matches(self, flat: dict[str, Any]) -> bool:
        hit = self.key in flat and any(_same(flat[self.key], v) for v in self.values)
        return hit != self.negate

    def __str__(self) -> str:
        return f"{self.key}{'!=' if self.negate else '='}{','.join(self.values)}"


def _same(actual: Any, wanted: str) -> bool:
    if str(actual) == wanted:
        return True
    try:  # n=1 matches 1 and 1.0; lr=5e-3 matches 0.005
        return float(actual) == float(wanted)
    except (TypeError, ValueError):
        return False


@dataclasses.dataclass
class RunSet:
    """Everything the report needs, as tidy frames (one row per run / episode / ...)."""

    runs: pd.DataFrame
    episodes: pd.DataFrame
    dsmc: pd.DataFrame
    timers: pd.DataFrame
    skipped: list[Skipped]
    notes: list[str]
    excluded: int
    roots: list[Path]
    group_by: list[str]

    @property
    def empty(self) -> bool:
        return self.runs.empty


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``; lists stay values."""
    out: dict[str, Any] = {}
    if isinstance(cfg, dict):
        for k, v in cfg.items():
            key = f"{prefix}.{k}" if prefix else str(k)
            if isinstance(v, dict):
                out.update(flatten(v, key))
            else:
                out[key] = v
    return out


def discover(paths: Sequence[Path]) -> tuple[list[Path], list[Skipped]]:
    """Run directories under ``paths`` (sorted) and run-like directories that are not runs."""
    runs: list[Path] = []
    skipped: list[Skipped] = []
    for root in paths:
        root = Path(root)
        if not root.exists():
            raise DbqlError(f"{root}: no such file or directory")
        if not root.is_dir():
            raise DbqlError(f"{root}: not a directory (give a run directory or a directory of runs)")
        for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
            here = Path(dirpath)
            names = set(filenames)
            if REPORT_MARKER in names:
                dirnames[:] = []
                continue
            dirnames[:] = sorted(n for n in dirnames if n not in _NOT_RUNS and not n.startswith("."))
            if "config.yaml" in names and "episodes.csv" in names:
                runs.append(here)
                dirnames[:] = []  # runs do not nest
                continue
            # A job with train.seeds (tuning) holds its runs in seed<k>/ beside objective.json.
            seeds_job = "objective.json" in names
            hydra_job = (here / ".hydra").is_dir() and "multirun.yaml" not in names and not seeds_job
            if "config.yaml" in names or "summary.json" in names or hydra_job:
                missing = [f for f in ("config.yaml", "episodes.csv") if f not in names]
                skipped.append(Skipped(str(here), f"no {' or '.join(missing)}"))
                dirnames[:] = []
    return sorted(set(runs)), skipped


def _key(cfg: dict[str, Any], name: str) -> Any:
    """A run key from the config: ``env: {name: x}`` or ``env: x``."""
    value = cfg.get(name)
    if isinstance(value, dict):
        return value.get("name")
    return value


def _read_config(run: Path) -> dict[str, Any]:
    with open(run / "config.yaml", encoding="utf-8") as f:
        cfg = yaml.safe_load(f)
    if not isinstance(cfg, dict):
        raise ValueError("config.yaml is not a mapping")
    return cfg


def _time_budget(flat: dict[str, Any]) -> float | None:
    for key in _TIME_BUDGET_KEYS:
        value = flat.get(key)
        if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
            return float(value)
    return None


def _read_episodes(path: Path) -> tuple[pd.DataFrame, int]:
    """The episode rows with a numeric episode and return, sorted; and how many were dropped."""
    head = pd.read_csv(path, nrows=0)
    missing = [c for c in ("episode", "return") if c not in head.columns]
    if missing:
        raise ValueError(f"episodes.csv has no column {', '.join(missing)}")
    cols = [c for c in _EPISODE_COLUMNS if c in head.columns]
    df = pd.read_csv(path, usecols=cols)
    for c in cols:
        df[c] = pd.to_numeric(df[c], errors="coerce")
    total = len(df)
    # A row with NaN anywhere that matters is unusable: SMA and means must not see NaN.
    need = [c for c in ("episode", "return", "wall_time") if c in df.columns]
    df = df.dropna(subset=need)
    df = df[np.isfinite(df[need]).all(axis=1)]
    df = df.drop_duplicates("episode", keep="last").sort_values("episode", kind="stable")
    return df.reset_index(drop=True), total - len(df)


def _horizon_label(value: Any) -> str:
    try:
        f = float(value)
    except (TypeError, ValueError):
        return str(value)
    if math.isinf(f):
        return "inf"
    return str(int(f)) if f == int(f) else str(f)


def _read_dsmc(path: Path) -> tuple[pd.DataFrame, int]:
    head = pd.read_csv(path, nrows=0)
    missing = [c for c in _DSMC_REQUIRED if c not in head.columns]
    if missing:
        raise ValueError(f"dsmc.csv has no column {', '.join(missing)}")
    df = pd.read_csv(path, dtype={"method": str, "horizon": str, "checkpoint": str})
    for c in ["episode", "grp", "return"] + [c for c in _DSMC_OPTIONAL if c != "checkpoint"]:
        if c in df.columns:
            df[c] = pd.to_numeric(df[c], errors="coerce")
    for c in _DSMC_OPTIONAL:
        if c not in df.columns:
            df[c] = np.nan
    total = len(df)
    df = df.dropna(subset=["grp", "return", "method", "horizon"])
    df["method"] = df["method"].str.strip().str.lower()
    # The optimal and random references belong to the env, not to a checkpoint: `dbql dsmc`
    # writes them once per horizon with an empty checkpoint/episode.
    df = df[df["episode"].notna() | df["method"].isin(["optimal", "random"])]
    df["horizon"] = df["horizon"].map(_horizon_label)
    return df.reset_index(drop=True), total - len(df)


def _read_timers(path: Path) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    with open(path, encoding="utf-8") as f:
        data = json.load(f)
    if not isinstance(data, dict):
        raise ValueError("timers.json is not an object")
    means = data.get("means") or {}
    totals = data.get("totals") or {}
    counts = data.get("counts") or {}
    rows = [
        {
            "section": str(k),
            "mean": float(v),
            "total": float(totals.get(k, np.nan)),
            "count": float(counts.get(k, np.nan)),
        }
        for k, v in means.items()
        if isinstance(v, int | float)
    ]
    cache = data.get("cache") or {}
    return rows, cache


def variant_label(agent: str, exploration: str, n: int, extra: Iterable[tuple[str, Any]] = ()) -> str:
    """The curve name used in legends and tables: ``dbql_dp · egreedy · n=3``."""
    parts = [str(agent), str(exploration), f"n={n}"] + [f"{k}={v}" for k, v in extra]
    return " · ".join(parts)


def load(
    paths: Sequence[Path | str],
    where: Sequence[Filter] = (),
    group_by: Sequence[str] = (),
    include_incomplete: bool = False,
) -> RunSet:
    """Discover and read every run under ``paths``; never raises for a broken run."""
    roots = [Path(p) for p in paths]
    if not roots:
        raise DbqlError("give at least one path")
    group_by = [KEY_ALIASES.get(k, k) for k in group_by]
    found, skipped = discover(roots)
    base = Path(os.path.commonpath([str(r.resolve()) for r in roots]))
    if len(roots) == 1 and roots[0].resolve() in {r.resolve() for r in found}:
        base = roots[0].resolve().parent  # one run given: name it by its own directory

    run_rows, ep_frames, dsmc_frames, timer_rows, notes = [], [], [], [], []
    excluded = 0
    for run in found:
        rel = os.path.relpath(run.resolve(), base)
        try:
            cfg = _read_config(run)
        except (OSError, ValueError, yaml.YAMLError) as exc:
            skipped.append(Skipped(str(run), f"unreadable config.yaml ({_first_line(exc)})"))
            continue
        flat = flatten(cfg)
        env, agent = _key(cfg, "env"), _key(cfg, "agent")
        if env is None or agent is None:
            what = "env.name" if env is None else "agent.name"
            skipped.append(Skipped(str(run), f"config.yaml has no {what}"))
            continue
        exploration = _key(cfg, "exploration") or "none"
        n = cfg.get("n", flat.get("agent.n", 1))
        seed = cfg.get("seed")
        try:
            n = int(n)
            seed = int(seed) if seed is not None else 0
        except (TypeError, ValueError):
            skipped.append(Skipped(str(run), f"config.yaml has a non-integer n or seed ({n!r}, {seed!r})"))
            continue
        flat.setdefault("n", n)
        flat.setdefault("seed", seed)
        flat.setdefault("env.name", env)
        flat.setdefault("agent.name", agent)
        flat.setdefault("exploration.name", exploration)
        if not all(f.matches(flat) for f in where):
            excluded += 1
            continue

        status, implementation = "unknown", ""
        summary_path = run / "summary.json"
        if summary_path.is_file():
            try:
                with open(summary_path, encoding="utf-8") as f:
                    summary = json.load(f)
                status = str(summary.get("status", "unknown"))
                # which implementation ran each part (older runs: not recorded)
                parts = summary.get("implementation") or {}
                implementation = " ".join(f"{part}={impl}" for part, impl in parts.items())
            except (OSError, ValueError, AttributeError) as exc:
                skipped.append(Skipped(str(run), f"unreadable summary.json ({_first_line(exc)})"))
                continue
        if status != "complete" and not include_incomplete:
            why = "no summary.json" if status == "unknown" else f"status {status!r}"
            skipped.append(Skipped(str(run), f"incomplete run ({why}; --include-incomplete reports it)"))
            continue

        try:
            episodes, dropped = _read_episodes(run / "episodes.csv")
        except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
            skipped.append(Skipped(str(run), f"unreadable episodes.csv ({_first_line(exc)})"))
            continue
        if episodes.empty:
            skipped.append(Skipped(str(run), "episodes.csv has no complete episode rows"))
            continue
        if dropped:
            notes.append(f"{rel}: ignored {dropped} episodes.csv row(s) with missing or non-numeric values")

        extra = tuple((k, flat.get(k)) for k in group_by)
        variant = variant_label(agent, exploration, n, extra)
        keys = {
            "run": rel,
            "env": str(env),
            "agent": str(agent),
            "exploration": str(exploration),
            "n": n,
            "seed": seed,
            "variant": variant,
            "group": f"{env} · {variant}",
        }
        budget = _time_budget(flat)
        row: dict[str, Any] = dict(keys)
        row.update(
            path=str(run),
            status=status,
            episodes=int(episodes["episode"].max()),
            wall_time=float(episodes["wall_time"].max()) if "wall_time" in episodes else np.nan,
            time_budget=budget,
            timeout=budget is not None,
            horizon_cfg=flat.get("dsmc.horizon"),
            dsmc_checkpoints=0,
            cache_hit_rate=np.nan,
            implementation=implementation,
            config=flat,
        )
        ep = episodes.assign(**keys)
        ep_frames.append(ep)

        dsmc_path = run / "dsmc.csv"
        if dsmc_path.is_file():
            try:
                dsmc, dropped = _read_dsmc(dsmc_path)
                if dropped:
                    notes.append(f"{rel}: ignored {dropped} dsmc.csv row(s) with missing values")
                dsmc_frames.append(dsmc.assign(**keys))
                row["dsmc_checkpoints"] = int(
                    dsmc.loc[~dsmc["method"].isin(["optimal", "random"]), "episode"].nunique()
                )
            except (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError) as exc:
                notes.append(f"{rel}: dsmc.csv ignored ({_first_line(exc)})")
        else:
            notes.append(f"{rel}: no dsmc.csv (not evaluated yet: dbql dsmc {run})")

        timers_path = run / "timers.json"
        if timers_path.is_file():
            try:
                rows, cache = _read_timers(timers_path)
                timer_rows.extend({**keys, **r} for r in rows)
                looked_up = (cache.get("hits") or 0) + (cache.get("misses") or 0)
                # An agent without a cache reports 0 hits of 0 look-ups: no rate, not 0 %.
                if isinstance(cache.get("hit_rate"), int | float) and looked_up:
                    row["cache_hit_rate"] = float(cache["hit_rate"])
            except (OSError, ValueError, TypeError) as exc:
                notes.append(f"{rel}: timers.json ignored ({_first_line(exc)})")
        run_rows.append(row)

    key_cols = ["run", "env", "agent", "exploration", "n", "seed", "variant", "group"]
    runs = pd.DataFrame(run_rows)
    if runs.empty:
        runs = pd.DataFrame(columns=key_cols)
    else:
        runs = runs.sort_values(["env", "agent", "exploration", "n", "variant", "seed", "run"])
        runs = runs.reset_index(drop=True)
        dup = runs[runs.duplicated(["group", "seed"], keep=False)]
        for group, rows in dup.groupby("group"):
            notes.append(
                f"{group}: several runs share a seed ({', '.join(rows['run'])}); they are averaged "
                f"as if they were different seeds. Config keys that differ: "
                f"{', '.join(_differing(rows['config'].tolist())) or 'none'} (see --group-by)"
            )
    episodes = pd.concat(ep_frames, ignore_index=True) if ep_frames else pd.DataFrame(columns=key_cols)
    dsmc = pd.concat(dsmc_frames, ignore_index=True) if dsmc_frames else pd.DataFrame(columns=key_cols)
    timers = pd.DataFrame(timer_rows) if timer_rows else pd.DataFrame(columns=key_cols + ["section", "mean"])
    return RunSet(
        runs=runs,
        episodes=episodes,
        dsmc=dsmc,
        timers=timers,
        skipped=sorted(skipped, key=lambda s: s.path),
        notes=notes,
        excluded=excluded,
        roots=roots,
        group_by=list(group_by),
    )


# Keys that differ between any two runs of a sweep and are not hyperparameters.
_IGNORED_DIFF = ("seed", "hydra.", "paths.", "output", "run_dir")


def _differing(configs: list[dict[str, Any]]) -> list[str]:
    keys = set().union(*configs)
    out = []
    for k in sorted(keys):
        if any(k == p or k.startswith(p) for p in _IGNORED_DIFF):
            continue
        if len({repr(c.get(k)) for c in configs}) > 1:
            out.append(k)
    return out[:8]


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
