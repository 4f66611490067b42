"""Find the runs under some paths and read them into tidy frames (docs/run-directory.md).

A run is a directory with ``config.yaml`` and ``episodes.csv``; run-like directories that
are not, unfinished and unreadable runs are skipped with a reason, never stopping the
report. Every frame carries the run keys (``KEY_COLUMNS``). Plain files only (no torch)."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import os
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

from ..errors import DbqlError
from .order import DIAGNOSTIC_PANELS

#: Written into every report directory so that discovery never mistakes one for runs.
REPORT_MARKER = ".dbql-report"
KEY_COLUMNS = ["run", "env", "agent", "exploration", "n", "seed", "variant", "group"]
#: Directories below a run that are never runs themselves.
_NOT_RUNS = {"checkpoints", "resume", ".hydra", "__pycache__", ".git", ".venv"}
_EPISODE_COLUMNS = ["episode", "global_step", "return", "length", "goal", "epsilon", "wall_time"]
_EPISODE_COLUMNS += list(DIAGNOSTIC_PANELS)  # where the run has them (from 0.3)
_DSMC_REQUIRED = ["episode", "method", "horizon", "grp", "return"]
_DSMC_OPTIONAL = (
    "checkpoint global_step wall_time grp_low grp_high return_low return_high n_runs cut_off eps delta"
).split()
#: ``where`` shorthands for the run keys.
KEY_ALIASES = {"env": "env.name", "agent": "agent.name", "exploration": "exploration.name"}
#: Keys under ``train.`` that, when set, make a run a timeout (wall-clock budget) experiment.
_TIME_BUDGET_KEYS = ("seconds", "max_seconds", "time_limit", "timeout", "wall_seconds", "budget_seconds")
#: Keys that never make two runs different configurations: identity, paths, and how a run
#: was watched or resumed (a grid's resumed jobs have train.resume=true, the others false).
_IGNORED_DIFF = ("seed", "hydra.", "paths.", "output", "run_dir", "train.resume", "train.progress",
                 "train.log_every_seconds", "train.flush_every_seconds", "logger")  # fmt: skip
_UNREADABLE = (OSError, ValueError, pd.errors.ParserError, pd.errors.EmptyDataError)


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


def _same(actual: Any, wanted: str) -> bool:
    if str(actual) == wanted or (isinstance(actual, bool) and str(actual).lower() == wanted.lower()):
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
    dirs: list[Path] = dataclasses.field(default_factory=list)  # the runs' directories

    @property
    def empty(self) -> bool:
        return self.runs.empty


def flatten(cfg: Any, prefix: str = "") -> dict[str, Any]:
    """``{"a": {"b": 1}}`` → ``{"a.b": 1}``; lists stay values."""
    out: dict[str, Any] = {}
    if not isinstance(cfg, dict):
        return out
    for k, v in cfg.items():
        key = f"{prefix}.{k}" if prefix else str(k)
        out.update(flatten(v, key) if isinstance(v, dict) else {key: v})
    return out


def discover(paths: Sequence[Path]) -> tuple[list[Path], list[Skipped]]:
    """Run directories under ``paths`` (sorted) and run-like directories that are not runs."""
    runs: list[Path] = []
    skipped: list[Skipped] = []
    for root in map(Path, paths):
        if not root.exists():
            raise DbqlError(f"{root}: no such file or directory")
        if not root.is_dir():
            raise DbqlError(f"{root}: not a directory (give a run directory or a directory of runs)")
        for dirpath, dirnames, filenames in os.walk(root, followlinks=False):
            here, names = Path(dirpath), set(filenames)
            dirnames[:] = sorted(n for n in dirnames if n not in _NOT_RUNS and not n.startswith("."))
            if REPORT_MARKER in names:
                dirnames[:] = []
            elif "config.yaml" in names and "episodes.csv" in names:
                runs.append(here)
                dirnames[:] = []  # runs do not nest
            else:
                # A job with train.seeds (tuning) holds its runs in seed<k>/ beside objective.json.
                hydra_job = (here / ".hydra").is_dir() and not names & {"multirun.yaml", "objective.json"}
                if "config.yaml" in names or "summary.json" in names or hydra_job:
                    missing = [f for f in ("config.yaml", "episodes.csv") if f not in names]
                    skipped.append(Skipped(str(here), f"no {' or '.join(missing)}"))
                    dirnames[:] = []
    return sorted(set(runs)), skipped


def _key(cfg: dict[str, Any], name: str) -> Any:
    """A run key from the config: ``env: {name: x}`` or ``env: x``."""
    value = cfg.get(name)
    return value.get("name") if isinstance(value, dict) else value


def _read_config(run: Path) -> dict[str, Any]:
    with open(run / "config.yaml", encoding="utf-8") as f:
        cfg = yaml.safe_load(f)
    if not isinstance(cfg, dict):
        raise ValueError("config.yaml is not a mapping")
    return cfg


def _time_budget(flat: dict[str, Any]) -> float | None:
    for value in (flat.get(f"train.{k}") for k in _TIME_BUDGET_KEYS):
        if isinstance(value, int | float) and not isinstance(value, bool) and value > 0:
            return float(value)
    return None


def _csv_with(path: Path, required: Sequence[str]) -> list[str]:
    """The columns of a CSV file; ValueError if one of ``required`` is missing."""
    columns = list(pd.read_csv(path, nrows=0).columns)
    missing = [c for c in required if c not in columns]
    if missing:
        raise ValueError(f"{path.name} has no column {', '.join(missing)}")
    return columns


def _read_episodes(path: Path) -> tuple[pd.DataFrame, int]:
    """The episode rows with a numeric episode and return, sorted; and how many were dropped."""
    cols = [c for c in _EPISODE_COLUMNS if c in _csv_with(path, ["episode", "return"])]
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
    _csv_with(path, _DSMC_REQUIRED)
    df = pd.read_csv(path, dtype={"method": str, "horizon": str, "checkpoint": str})
    df = df.reindex(columns=[*df.columns, *(c for c in _DSMC_OPTIONAL if c not in df.columns)])
    for c in ["episode", "grp", "return"] + [c for c in _DSMC_OPTIONAL if c != "checkpoint"]:
        df[c] = pd.to_numeric(df[c], errors="coerce")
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
    totals, counts = data.get("totals") or {}, data.get("counts") or {}
    means = {k: v for k, v in (data.get("means") or {}).items() if isinstance(v, int | float)}
    rows = [
        {"section": str(k), "mean": float(v), "total": float(totals.get(k, np.nan))}
        | {"count": float(counts.get(k, np.nan))}
        for k, v in means.items()
    ]
    return rows, data.get("cache") or {}


def _read_summary(run: Path) -> tuple[str, str, str]:
    """(status, which implementation ran each part, the kernels' CPU) from summary.json, if
    there is one."""
    if not (run / "summary.json").is_file():
        return "unknown", "", "—"
    with open(run / "summary.json", encoding="utf-8") as f:
        summary = json.load(f)
    parts = summary.get("implementation") or {}  # older runs: not recorded
    implementation = " ".join(f"{part}={impl}" for part, impl in parts.items())
    return str(summary.get("status", "unknown")), implementation, str(summary.get("cpu") or "—")


class _Skip(Exception):
    """A run that cannot be reported (the message is the reason)."""


@contextlib.contextmanager
def _unreadable(name: str, errors: tuple[type[BaseException], ...] = _UNREADABLE) -> Iterator[None]:
    try:
        yield
    except errors as exc:
        raise _Skip(f"unreadable {name} ({first_line(exc)})") from exc


class _Loader:
    """Reads the runs one by one into rows and frames, collecting skips and notes."""

    def __init__(self, where: Sequence[Filter], group_by: Sequence[str], include_incomplete: bool):
        self.where, self.group_by, self.include_incomplete = where, group_by, include_incomplete
        self.runs: list[dict[str, Any]] = []
        self.dirs: list[Path] = []  # the run directories of ``runs``
        self.episodes: list[pd.DataFrame] = []
        self.dsmc: list[pd.DataFrame] = []
        self.timers: list[pd.DataFrame] = []
        self.notes: list[str] = []
        self.excluded = 0

    def config(self, run: Path) -> tuple[dict[str, Any], dict[str, Any]] | None:
        """(run keys, flattened config), or None if ``--where`` excludes the run."""
        with _unreadable("config.yaml", (OSError, ValueError, yaml.YAMLError)):
            cfg = _read_config(run)
        flat = flatten(cfg)
        env, agent = _key(cfg, "env"), _key(cfg, "agent")
        if env is None or agent is None:
            raise _Skip(f"config.yaml has no {'env.name' if env is None else 'agent.name'}")
        exploration = _key(cfg, "exploration") or "none"
        n, seed = cfg.get("n", flat.get("agent.n", 1)), cfg.get("seed")
        try:
            n = int(n)
            seed = int(seed) if seed is not None else 0
        except (TypeError, ValueError) as exc:
            raise _Skip(f"config.yaml has a non-integer n or seed ({n!r}, {seed!r})") from exc
        flat.setdefault("n", n)
        flat.setdefault("seed", seed)
        flat.setdefault("env.name", env)
        flat.setdefault("agent.name", agent)
        flat.setdefault("exploration.name", exploration)
        if not all(f.matches(flat) for f in self.where):
            self.excluded += 1
            return None
        keys = {"env": str(env), "agent": str(agent), "exploration": str(exploration), "n": n, "seed": seed}
        return {**keys, **_names(keys, flat, self.group_by)}, flat

    def read(self, run: Path, rel: str) -> None:
        """Add one run; raises _Skip if it cannot be reported."""
        found = self.config(run)
        if found is None:
            return
        keys, flat = {"run": rel, **found[0]}, found[1]
        with _unreadable("summary.json", (OSError, ValueError, AttributeError)):
            status, implementation, cpu = _read_summary(run)
        if status != "complete" and not self.include_incomplete:
            why = "no summary.json" if status == "unknown" else f"status {status!r}"
            raise _Skip(f"incomplete run ({why}; --include-incomplete reports it)")
        with _unreadable("episodes.csv"):
            episodes, dropped = _read_episodes(run / "episodes.csv")
        if episodes.empty:
            raise _Skip("episodes.csv has no complete episode rows")
        if dropped:
            self.notes.append(
                f"{rel}: ignored {dropped} episodes.csv row(s) with missing or non-numeric values"
            )
        budget = _time_budget(flat)
        row: dict[str, Any] = {
            **keys,
            "status": status,
            "episodes": int(episodes["episode"].max()),
            "wall_time": float(episodes["wall_time"].max()) if "wall_time" in episodes else np.nan,
            "time_budget": budget,
            "timeout": budget is not None,
            "dsmc_checkpoints": 0,
            "cache_hit_rate": np.nan,
            "implementation": implementation,
            "cpu": cpu,  # a seed repeats its returns only on the same CPU
            "config": flat,
        }
        self.episodes.append(episodes.assign(**keys))
        if (run / "dsmc.csv").is_file():
            try:
                dsmc, dropped = _read_dsmc(run / "dsmc.csv")
                if dropped:
                    self.notes.append(f"{rel}: ignored {dropped} dsmc.csv row(s) with missing values")
                self.dsmc.append(dsmc.assign(**keys))
                policy = ~dsmc["method"].isin(["optimal", "random"])
                row["dsmc_checkpoints"] = int(dsmc.loc[policy, "episode"].nunique())
            except _UNREADABLE as exc:
                self.notes.append(f"{rel}: dsmc.csv ignored ({first_line(exc)})")
        else:
            self.notes.append(f"{rel}: no dsmc.csv (not evaluated yet: dbql dsmc {run})")
        if (run / "timers.json").is_file():
            try:
                rows, cache = _read_timers(run / "timers.json")
                self.timers += [pd.DataFrame([{**keys, **r} for r in rows])] if rows else []
                looked_up = (cache.get("hits") or 0) + (cache.get("misses") or 0)
                # An agent without a cache reports 0 hits of 0 look-ups: no rate, not 0 %.
                if isinstance(cache.get("hit_rate"), int | float) and looked_up:
                    row["cache_hit_rate"] = float(cache["hit_rate"])
            except (OSError, ValueError, TypeError) as exc:
                self.notes.append(f"{rel}: timers.json ignored ({first_line(exc)})")
        self.runs.append(row)
        self.dirs.append(run)


def _frame(parts: list[pd.DataFrame], columns: list[str]) -> pd.DataFrame:
    return pd.concat(parts, ignore_index=True) if parts else pd.DataFrame(columns=columns)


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
    loader = _Loader(where, group_by, include_incomplete)
    for run in found:
        try:
            loader.read(run, os.path.relpath(run.resolve(), base))
        except _Skip as exc:
            skipped.append(Skipped(str(run), str(exc)))
    runs = pd.DataFrame(loader.runs)
    frames = {
        "episodes": _frame(loader.episodes, KEY_COLUMNS),
        "dsmc": _frame(loader.dsmc, KEY_COLUMNS),
        "timers": _frame(loader.timers, KEY_COLUMNS + ["section", "mean"]),
    }
    if runs.empty:
        runs = pd.DataFrame(columns=KEY_COLUMNS)
    else:
        _split_settings(runs, frames, group_by, loader.notes)
        runs = runs.sort_values(["env", "agent", "exploration", "n", "variant", "seed", "run"])
        runs = runs.reset_index(drop=True)
    return RunSet(
        runs=runs,
        **frames,
        skipped=sorted(skipped, key=lambda s: s.path),
        notes=loader.notes,
        excluded=loader.excluded,
        roots=roots,
        group_by=list(group_by),
        dirs=loader.dirs,
    )


def _split_settings(
    runs: pd.DataFrame, frames: dict[str, pd.DataFrame], group_by: list[str], notes: list[str]
) -> None:
    """Runs of one configuration that share a seed but differ in a setting (the masked and
    the unmasked DQN of thesis_exploration, two presets' runs of one cell) are different
    configurations: the keys that tell them apart join ``group_by``, as if given by
    ``--group-by``, and every run is named anew. Identical repeats are averaged, with a note."""
    given = len(group_by)
    for _, rows in runs[runs.duplicated(["group", "seed"], keep=False)].groupby("group"):
        configs = rows["config"].tolist()
        group_by += [k for k in _naming(configs, _differing(configs)) if k not in group_by]
    if len(group_by) > given:  # name every run anew, as the loader would have with these keys
        for i, row in runs.iterrows():
            runs.loc[i, ["variant", "group"]] = list(_names(row, row["config"], group_by).values())
        names = runs.set_index("run")[["variant", "group"]]
        for frame in frames.values():
            if not frame.empty:
                frame[["variant", "group"]] = names.loc[frame["run"]].to_numpy()
    for group, rows in runs[runs.duplicated(["group", "seed"], keep=False)].groupby("group"):
        notes.append(
            f"{group}: several runs share a seed ({', '.join(rows['run'])}) and every setting; "
            "they are averaged as if they were different seeds"
        )


def _names(keys: Any, flat: dict[str, Any], group_by: Sequence[str]) -> dict[str, str]:
    """A run's ``variant``, the curve name of legends and tables (``dbql_dp · egreedy · n=3`` and the
    ``group_by`` values it has), and ``group``; a key the run's config lacks (``agent.mask`` of a
    dbql run) is left out."""
    extra = [f"{k}={flat[k]}" for k in group_by if flat.get(k) is not None]
    variant = " · ".join([str(keys["agent"]), str(keys["exploration"]), f"n={keys['n']}", *extra])
    return {"variant": variant, "group": f"{keys['env']} · {variant}"}


def _naming(configs: list[dict[str, Any]], keys: list[str]) -> list[str]:
    """The one key that tells the configurations apart as all ``keys`` do (the preset's name
    first: a preset's runs differ from another's in every budget), else all of them."""
    distinct = len({tuple(repr(c.get(k)) for k in keys) for c in configs})
    for key in sorted(keys, key=lambda k: (k != "experiment.name", k)):
        if len({repr(c.get(key)) for c in configs}) == distinct:
            return [key]
    return keys


def _differing(configs: list[dict[str, Any]]) -> list[str]:
    keys = sorted(k for k in set().union(*configs) if not k.startswith(_IGNORED_DIFF))
    return [k for k in keys if len({repr(c.get(k)) for c in configs}) > 1][:8]


def first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return text[0] if text else type(exc).__name__
