"""``dbql dsmc``: evaluate every checkpoint of every run, incrementally and in parallel: one task
per checkpoint with (method, horizon) pairs not yet in its run's ``dsmc.csv`` (all with
``force``); the parent, the only writer, merges each finished task's rows at once (locked,
atomic), so an interrupted evaluation keeps what it finished (docs/run-directory.md)."""

from __future__ import annotations

import concurrent.futures as cf
import contextlib
import csv
import dataclasses
import io
import json
import math
import multiprocessing as mp
import os
import re
import sys
import time
import zlib
from collections.abc import Callable, Iterator, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from ..atomic import atomic_write_text
from ..config import DsmcConfig, EnvConfig
from ..envs import registry
from ..errors import DbqlError
from ..paths import is_run_dir
from .bounds import Precision
from .exact import exact, policy_actions
from .reference import optimal_reference, random_reference
from .selfloops import with_self_loops
from .smc import DEFAULT_MAX_RUN_LENGTH, horizon_label, smc

# The contract's columns (docs/run-directory.md), then ours: `eps` is the GRP ε,
# `eps_return` the return ε (empty: the return did not determine N).
COLUMNS = [
    "checkpoint", "episode", "global_step", "wall_time", "method", "horizon",
    "grp", "grp_low", "grp_high", "return", "return_low", "return_high",
    "n_runs", "cut_off", "seconds", "eps", "delta", "eps_return",
]  # fmt: skip
METHODS = ("exact", "smc", "both")
CSV_NAME = "dsmc.csv"
#: Rows of the env, not of a checkpoint: the optimal value (ceiling) and the uniform random one (floor).
REFERENCE_METHODS = ("optimal", "random")
#: Options of a ``dbql dsmc`` call, never read from a run's config.
CALL_OPTIONS = ("force", "jobs")

Horizon = int | None  # None: unbounded


@dataclasses.dataclass
class DsmcOptions(DsmcConfig):
    """What to evaluate and how precisely: a run's ``dsmc`` section and the call's options."""

    force: bool = False
    jobs: int | None = None  # None: all cores
    max_run_length: int = DEFAULT_MAX_RUN_LENGTH  # cap of unbounded SMC runs

    def __post_init__(self) -> None:
        """No :func:`~dbql_cli.config.check`: :meth:`validated`'s errors name the flags."""

    @classmethod
    def from_mapping(cls, m: Mapping[str, Any] | DictConfig | None) -> DsmcOptions:
        """From a config section; unknown keys are ignored."""
        if isinstance(m, DictConfig):
            m = OmegaConf.to_container(m, resolve=True)
        known = {f.name for f in dataclasses.fields(cls)}
        kwargs = {k: v for k, v in dict(m or {}).items() if k in known}
        if kwargs.get("horizons") is not None:
            kwargs["horizons"] = [parse_horizon(h) for h in kwargs["horizons"]]
        return cls(**kwargs).validated()

    def validated(self) -> DsmcOptions:
        checks = [
            (self.method in METHODS, f"invalid dsmc method {self.method!r}; allowed: {', '.join(METHODS)}"),
            (self.eps_grp > 0, f"--eps-grp must be > 0, got {self.eps_grp}"),
            (
                self.eps_return is None or self.eps_return > 0,
                f"--eps-return must be > 0 (or 'none'), got {self.eps_return}",
            ),
            (0 < self.delta < 1, f"--delta must be in (0, 1), got {self.delta}"),
            (self.jobs is None or self.jobs >= 1, f"--jobs must be >= 1, got {self.jobs}"),
            (self.max_run_length >= 1, f"max_run_length must be >= 1, got {self.max_run_length}"),
            *((h is None or h >= 1, f"horizon must be >= 1 or inf, got {h}") for h in self.horizons or []),
        ]
        for ok, msg in checks:
            if not ok:
                raise DbqlError(msg)
        return self

    @property
    def methods(self) -> list[str]:
        return ["exact", "smc"] if self.method == "both" else [self.method]

    def precision(self) -> Precision:
        return Precision(eps_grp=self.eps_grp, eps_return=self.eps_return, delta=self.delta)


def parse_horizon(value: Any) -> Horizon:
    """``100`` → 100; ``inf`` / ``unbounded`` / ``none`` / None → None (unbounded)."""
    if value is None or (isinstance(value, float) and math.isinf(value)):
        return None
    text = str(value).strip().lower()
    if text in ("inf", "unbounded", "none", "infinity"):
        return None
    try:
        h = int(text)
    except ValueError:
        raise DbqlError(f"invalid horizon {value!r}; expected a number of decisions or 'inf'") from None
    if h < 1:
        raise DbqlError(f"horizon must be >= 1 or inf, got {h}")
    return h


def discover_runs(paths: Sequence[str | Path]) -> list[Path]:
    """Run directories at or below ``paths`` (sorted, no duplicates)."""
    found: set[Path] = set()
    for raw in paths:
        path = Path(raw)
        if not path.exists():
            raise DbqlError(f"{path} does not exist")
        if not path.is_dir():
            raise DbqlError(f"{path} is not a directory (give run directories or a multirun directory)")
        nested = (p.parent for p in path.rglob("config.yaml"))
        runs = [path] if is_run_dir(path) else [r for r in nested if is_run_dir(r)]
        if not runs:
            raise DbqlError(f"no runs under {path} (a run directory contains config.yaml and episodes.csv)")
        found.update(r.resolve() for r in runs)
    return sorted(found)


def checkpoints(run_dir: Path) -> list[Path]:
    return sorted((run_dir / "checkpoints").glob("ckpt_*.pt"))


def run_env(run_dir: Path) -> EnvConfig:
    """The run's env config from its ``config.yaml``."""
    try:
        cfg = OmegaConf.load(run_dir / "config.yaml")
    except Exception as exc:  # OSError, YAML syntax (yaml.YAMLError), OmegaConf errors
        raise DbqlError(f"{run_dir}: cannot read config.yaml: {_one_line(exc)}") from None
    if not isinstance(cfg, DictConfig) or "env" not in cfg:
        raise DbqlError(f"{run_dir}: config.yaml has no env section")
    return _env_from(cfg.env, f"{run_dir}/config.yaml")


def _env_from(raw: Any, where: str) -> EnvConfig:
    try:
        return registry.validate(raw if isinstance(raw, DictConfig) else OmegaConf.create(raw))
    except DbqlError as exc:
        raise DbqlError(f"{where}: {exc}") from None
    except (OmegaConfBaseException, ValueError, TypeError) as exc:
        raise DbqlError(f"{where}: invalid env config: {str(exc).splitlines()[0]}") from None


def run_options(run_dir: Path) -> dict[str, Any]:
    """The ``dsmc`` section of the run's config (empty if absent)."""
    with contextlib.suppress(Exception):  # unreadable: run_env() reports it
        section = OmegaConf.load(run_dir / "config.yaml").get("dsmc")
        if isinstance(section, DictConfig):
            return dict(OmegaConf.to_container(section, resolve=True))
    return {}


def options_for(run_dir: Path, overrides: Mapping[str, Any] | None = None) -> DsmcOptions:
    """The run's ``dsmc`` section with ``overrides`` (explicit flags) on top, else the defaults."""
    section = {k: v for k, v in run_options(run_dir).items() if k not in CALL_OPTIONS}
    try:
        return DsmcOptions.from_mapping({**section, **(overrides or {})})
    except (DbqlError, TypeError) as exc:
        raise DbqlError(f"{run_dir}/config.yaml dsmc section: {exc}") from None


def read_rows(path: Path) -> list[dict[str, str]]:
    """The rows of an existing ``dsmc.csv`` ([] if there is none)."""
    if not path.exists():
        return []
    try:
        with path.open(newline="", encoding="utf-8") as f:
            reader = csv.DictReader(f)
            rows = list(reader)
            fields = reader.fieldnames or []
    except (OSError, UnicodeDecodeError, csv.Error) as exc:
        raise DbqlError(f"cannot read {path} ({exc}); not touching it") from None
    missing = {"checkpoint", "method", "horizon"} - set(fields)
    if rows and missing:
        raise DbqlError(f"{path} has no column(s) {', '.join(sorted(missing))}; not touching it")
    return rows


def row_key(row: Mapping[str, Any]) -> tuple[str, str, str]:
    return str(row.get("checkpoint", "")), str(row.get("method", "")), str(row.get("horizon", ""))


def _sort_key(row: Mapping[str, Any]) -> tuple:
    """References first, then by episode, checkpoint, horizon (inf last) and method."""
    h, method = str(row.get("horizon", "")), str(row.get("method"))
    try:
        episode = float(row.get("episode") or -1)
    except ValueError:
        episode = -1.0
    return (
        method not in REFERENCE_METHODS,
        episode,
        str(row.get("checkpoint", "")),
        float(h) if h.replace(".", "", 1).isdigit() else math.inf,
        {"optimal": 0, "random": 1, "exact": 2, "smc": 3}.get(method, 4),
    )


def _cell(v: Any) -> str:
    if v is None:
        return ""
    return repr(float(v)) if isinstance(v, float | np.floating) else str(v)  # repr: inf, -inf, nan


def merge_rows(run_dir: Path, new_rows: Sequence[Mapping[str, Any]]) -> None:
    """Add ``new_rows`` to ``run_dir/dsmc.csv``, replacing rows with the same
    (checkpoint, method, horizon) and keeping all others (and unknown columns)."""
    if not new_rows:
        return
    path = run_dir / CSV_NAME
    # Serializes read-merge-write between processes (e.g. training and `dbql dsmc`).
    with FileLock(str(run_dir / ".dsmc.csv.lock")):
        old = read_rows(path)
        replaced = {row_key(r) for r in new_rows}
        rows = [r for r in old if row_key(r) not in replaced]
        rows += [{k: _cell(v) for k, v in r.items()} for r in new_rows]
        rows.sort(key=_sort_key)
        fields = COLUMNS + sorted({k for r in old for k in r} - set(COLUMNS) - {None})
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=fields, extrasaction="ignore", lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        atomic_write_text(path, buf.getvalue())


@dataclasses.dataclass(frozen=True)
class Task:
    """One checkpoint (or, with ``checkpoint=None``, the references of an env)."""

    run_dir: Path
    checkpoint: Path | None
    env: dict[str, Any]  # the run's EnvConfig as a dict (picklable)
    items: tuple[tuple[str, Horizon], ...]  # (method, horizon)
    options: DsmcOptions
    also: tuple[Path, ...] = ()  # reference tasks: further runs of the same env that get the rows


@dataclasses.dataclass
class TaskResult:
    task: Task
    rows: list[dict[str, Any]]
    error: str | None = None


def _policy_api() -> tuple[Callable[[Path], dict], Callable[[dict, Any], Callable[[np.ndarray], np.ndarray]]]:
    """``(load_checkpoint, greedy_policy)``, imported when a checkpoint is evaluated."""
    try:
        from ..nn.checkpoint import load_checkpoint
        from .policy import greedy_policy
    except ImportError as exc:
        raise DbqlError(f"the agents package cannot load checkpoints ({exc})") from None
    return load_checkpoint, greedy_policy


_MODELS: dict[str, Any] = {}


def _model_key(env: EnvConfig) -> str:
    return json.dumps(dataclasses.asdict(env), sort_keys=True, default=str)


def _model(env: EnvConfig) -> Any:
    """The env's compiled model, built once per process (and cached on disk)."""
    key = _model_key(env)
    if key not in _MODELS:
        try:
            built = registry.build(env)
        except DbqlError as exc:
            raise DbqlError(f"cannot rebuild env {env.name!r}: {exc}") from None
        except Exception as exc:  # momba parse errors and the like
            raise DbqlError(f"cannot rebuild env {env.name!r}: {_one_line(exc)}") from None
        if built.model.backend != "compiled":
            raise DbqlError(
                f"env {env.name!r} is not compiled (on-the-fly backend); dsmc needs a compiled model"
            )
        if len(_MODELS) >= 4:  # bound memory when a directory mixes many envs
            _MODELS.pop(next(iter(_MODELS)))
        _MODELS[key] = built.model
    return _MODELS[key]


def _one_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return f"{type(exc).__name__}: {text[0]}" if text else type(exc).__name__


def _row(base: dict[str, Any], *values: Any) -> dict[str, Any]:
    """``base`` (checkpoint, episode, global_step, wall_time) and the other COLUMNS' values."""
    return base | dict(zip(COLUMNS[4:], values, strict=True))


def _exact_row(base: dict[str, Any], method: str, h: Horizon, grp: float, ret: float, seconds: float) -> dict:
    """Exact values: no interval, no runs, no precision."""
    return _row(base, method, horizon_label(h), grp, grp, grp, ret, ret, ret, 0, 0, seconds, "", "", "")


def _reference_rows(task: Task) -> list[dict[str, Any]]:
    model = _model(_env_from(task.env, str(task.run_dir)))
    base = {"checkpoint": "", "episode": "", "global_step": "", "wall_time": ""}
    rows = []
    for method, h in task.items:
        ref = random_reference(model, h) if method == "random" else optimal_reference(model, h)
        rows.append(_exact_row(base, method, h, ref["grp"], ref["return"], ref["seconds"]))
    return rows


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    try:
        import torch
    except ImportError:
        yield
        return
    old = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        yield
    finally:
        torch.set_num_threads(old)


def checkpoint_actions(ckpt: Mapping[str, Any], model: Any) -> np.ndarray:
    """The greedy action of every decision state in one batched pass, on one torch thread
    (a small MLP: extra intra-op threads mostly wait)."""
    with torch_threads(1):
        return policy_actions(model, _policy_api()[1](dict(ckpt), model))


def _checkpoint_rows(task: Task) -> list[dict[str, Any]]:
    assert task.checkpoint is not None
    name, load_checkpoint = task.checkpoint.name, _policy_api()[0]
    try:
        ckpt = load_checkpoint(task.checkpoint)
    except DbqlError as exc:
        raise DbqlError(f"cannot load checkpoint: {exc}") from None
    except Exception as exc:  # torch/pickle/zip errors of a corrupt file
        raise DbqlError(f"corrupt checkpoint ({_one_line(exc)})") from None
    if not isinstance(ckpt, Mapping):
        raise DbqlError("corrupt checkpoint (not a dict)")
    env = (
        _env_from(ckpt["env"], f"{name}: env") if ckpt.get("env") else _env_from(task.env, str(task.run_dir))
    )
    model = _model(env)
    names = ckpt.get("feature_names")
    if names is not None and list(names) != list(model.feature_names):
        raise DbqlError(
            f"the checkpoint's features {list(names)} do not match env {env.name!r}'s {model.feature_names}"
        )
    started = time.perf_counter()
    try:
        actions = checkpoint_actions(ckpt, model)
    except DbqlError:
        raise
    except Exception as exc:
        raise DbqlError(f"cannot compute the greedy policy ({_one_line(exc)})") from None
    # A DQN trained with agent.mask=false may pick unavailable actions: self-loops (momba.gym).
    model = with_self_loops(model, actions)
    policy_seconds = time.perf_counter() - started
    o, run_length = task.options, task.options.max_run_length
    episode = re.search(r"ckpt_(\d+)", name)
    base = {
        "checkpoint": name,
        "episode": ckpt.get("episode", str(int(episode.group(1))) if episode else ""),
        "global_step": ckpt.get("global_step", ""),
        "wall_time": ckpt.get("wall_time", ""),
    }
    rows = []
    for method, h in task.items:
        if method == "exact":
            r = exact(model, actions, h)
            rows.append(_exact_row(base, "exact", h, r.grp, r.ret, policy_seconds + r.seconds))
            continue
        # Seeded reproducibly and distinctly per checkpoint and horizon (crc32 is stable).
        seed = [int(o.seed), zlib.crc32(name.encode()), 0 if h is None else int(h)]
        s = smc(
            model, actions, h, o.precision(), sequential=o.sequential, seed=seed, max_run_length=run_length
        )
        e, seconds = s.estimate, policy_seconds + s.seconds
        intervals = (e.grp, e.grp_low, e.grp_high, e.ret, e.ret_low, e.ret_high)
        precision = (o.eps_grp, o.delta, "" if o.eps_return is None else o.eps_return)
        rows.append(_row(base, "smc", horizon_label(h), *intervals, e.n, e.cut_off, seconds, *precision))
    return rows


def evaluate_task(task: Task) -> TaskResult:
    """Run one task; failures come back as a one-line message, never as an exception."""
    try:
        return TaskResult(task, _reference_rows(task) if task.checkpoint is None else _checkpoint_rows(task))
    except DbqlError as exc:
        return TaskResult(task, [], str(exc))
    except Exception as exc:  # a bug or an unexpected file: report it, keep going
        return TaskResult(task, [], _one_line(exc))


def _worker_init() -> None:
    # One process per core already: more torch threads per process would oversubscribe.
    with contextlib.suppress(ImportError):
        import torch

        torch.set_num_threads(1)


@dataclasses.dataclass
class Summary:
    runs: int = 0
    evaluated: int = 0  # checkpoint tasks that succeeded
    skipped: int = 0  # checkpoints with nothing left to do
    failures: list[str] = dataclasses.field(default_factory=list)
    rows: int = 0

    @property
    def ok(self) -> bool:
        return not self.failures


def plan(run_dir: Path, options: DsmcOptions, only: Path | None = None) -> tuple[list[Task], int]:
    """The tasks still to do for one run (only checkpoint ``only`` and the references, if
    given), and how many checkpoints are done already."""
    env = run_env(run_dir)
    horizons = list(
        dict.fromkeys(options.horizons if options.horizons is not None else [env.max_steps, None])
    )
    done = set() if options.force else {row_key(r) for r in read_rows(run_dir / CSV_NAME)}

    def todo(name: str, methods: Sequence[str]) -> tuple[tuple[str, Horizon], ...]:
        return tuple((m, h) for h in horizons for m in methods if (name, m, horizon_label(h)) not in done)

    env_dict = dataclasses.asdict(env)
    tasks, skipped = [], 0
    if ref_items := todo("", REFERENCE_METHODS):
        tasks.append(Task(run_dir, None, env_dict, ref_items, options))
    for ckpt in [only] if only is not None else checkpoints(run_dir):
        if items := todo(ckpt.name, options.methods):
            tasks.append(Task(run_dir, ckpt, env_dict, items, options))
        else:
            skipped += 1
    return tasks, skipped


def _share_references(tasks: list[Task]) -> list[Task]:
    """One reference task per (env, horizons): a sweep's runs of one env share it."""
    out: list[Task] = []
    first: dict[str, int] = {}
    for t in tasks:
        if t.checkpoint is not None:
            out.append(t)
            continue
        key = json.dumps([t.env, [horizon_label(h) for _, h in t.items]], sort_keys=True, default=str)
        if key in first:
            i = first[key]
            out[i] = dataclasses.replace(out[i], also=(*out[i].also, t.run_dir))
        else:
            first[key] = len(out)
            out.append(t)
    return out


def run_dsmc(
    paths: Sequence[str | Path],
    options: DsmcOptions | None = None,
    *,
    overrides: Mapping[str, Any] | None = None,
    progress: bool = True,
    report: Callable[[str], None] | None = None,
) -> Summary:
    """Evaluate every checkpoint under ``paths`` with ``options`` for every run, or else with
    each run's own ``dsmc`` section and ``overrides`` on top (:func:`options_for`)."""
    fixed = options.validated() if options is not None else None
    call = fixed or DsmcOptions(**{k: v for k, v in (overrides or {}).items() if k in CALL_OPTIONS})
    runs = discover_runs(paths)
    summary = Summary(runs=len(runs))

    def fail(msg: str) -> None:
        summary.failures.append(msg)
        if report is not None:
            report(msg)

    tasks: list[Task] = []
    new_rows: dict[Path, list[dict[str, Any]]] = {}  # each run's checkpoint rows, for its trackers
    for run_dir in runs:
        try:
            run_tasks, skipped = plan(run_dir, fixed or options_for(run_dir, overrides))
        except DbqlError as exc:
            fail(f"{run_dir}: {exc}")
            continue
        tasks += run_tasks
        summary.skipped += skipped
    # References first (the plots' ceilings); checkpoints by run, so a worker reuses its model.
    tasks = sorted(
        _share_references(tasks), key=lambda t: (t.checkpoint is not None, str(t.run_dir), str(t.checkpoint))
    )
    jobs = min(call.jobs or os.cpu_count() or 1, max(1, len(tasks)))
    # fork is cheap, and safe while this process has not loaded torch (the CLI does not);
    # a forked torch/OpenMP thread pool can deadlock, so then spawn, which re-imports torch
    # in each worker (seconds) and only pays off for a longer list of tasks.
    start_method = "fork" if "torch" not in sys.modules else "spawn"
    if start_method == "spawn" and call.jobs is None and len(tasks) < 8:
        jobs = 1

    def handle(result: TaskResult) -> None:
        t = result.task
        label = f"{t.run_dir}/{t.checkpoint.name}" if t.checkpoint else f"{t.run_dir} (optimal reference)"
        if result.error is not None:
            return fail(f"{label}: {result.error}")
        for run_dir in (t.run_dir, *t.also):
            try:
                merge_rows(run_dir, result.rows)
            except (DbqlError, OSError) as exc:
                return fail(f"{run_dir}: cannot write {CSV_NAME}: {exc}")
        summary.rows += len(result.rows) * (1 + len(t.also))
        summary.evaluated += t.checkpoint is not None
        if t.checkpoint is not None:
            new_rows.setdefault(t.run_dir, []).extend(result.rows)

    with _progress(progress, len(tasks)) as advance:
        if jobs <= 1:
            for task in tasks:
                handle(evaluate_task(task))
                advance()
        else:
            ctx = mp.get_context(start_method)
            with cf.ProcessPoolExecutor(max_workers=jobs, mp_context=ctx, initializer=_worker_init) as pool:
                for fut in cf.as_completed([pool.submit(evaluate_task, t) for t in tasks]):
                    handle(fut.result())
                    advance()
    from ..logger import attach  # logger=[tensorboard|mlflow]: the results go to the run's trackers

    attach(new_rows, dsmc=new_rows)
    return summary


@contextlib.contextmanager
def _progress(enabled: bool, total: int) -> Iterator[Callable[[], None]]:
    if not enabled or total == 0:
        yield lambda: None
        return
    from rich.console import Console
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    console = Console(stderr=True)
    columns = (TextColumn("dsmc"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn())
    with Progress(*columns, console=console, disable=not console.is_terminal) as bar:
        task_id = bar.add_task("dsmc", total=total)
        yield lambda: bar.advance(task_id)


def evaluate_checkpoint(
    run_dir: str | Path,
    ckpt_path: str | Path,
    options: DsmcOptions | Mapping[str, Any] | None = None,
    *,
    model: Any | None = None,
) -> list[dict[str, Any]]:
    """``dsmc.every_checkpoint``: evaluate one checkpoint in this process (``options=None``: the
    run's ``dsmc`` section; ``model``: the run's, if at hand), merge its rows and any missing
    reference rows into ``dsmc.csv`` and return the checkpoint's rows (errors: DbqlError)."""
    run_dir, ckpt_path = Path(run_dir), Path(ckpt_path)
    if model is not None and is_run_dir(run_dir):
        _MODELS[_model_key(run_env(run_dir))] = model
    if not isinstance(options, DsmcOptions):
        options = DsmcOptions.from_mapping(run_options(run_dir) if options is None else options)
    if not is_run_dir(run_dir):
        raise DbqlError(f"{run_dir} is not a run directory (no config.yaml and episodes.csv)")
    if not ckpt_path.is_file():
        raise DbqlError(f"checkpoint {ckpt_path} does not exist")
    tasks, _ = plan(run_dir, options.validated(), only=ckpt_path)
    out: list[dict[str, Any]] = []
    for task in tasks:
        result = evaluate_task(task)
        if result.error is not None:
            raise DbqlError(f"{ckpt_path.name if task.checkpoint else 'optimal reference'}: {result.error}")
        merge_rows(run_dir, result.rows)
        if task.checkpoint is not None:
            out += result.rows
    return out
