"""``dbql run``: the Hydra app (config root ``conf/``) around :class:`dbql_cli.train.Trainer`;
:func:`main` handles ``--resume``, ``--dry-run`` and preset files and plans the jobs
(:mod:`.sweeps`) before Hydra starts, and makes Hydra's errors one-line :class:`DbqlError`s.
"""

from __future__ import annotations

import contextlib
import copy
import json
import logging
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from . import config as schema
from . import jobs, sweeps, tuning
from .atomic import atomic_write_text
from .compose import compose_dict, explain, merge_overrides, quoted, to_config
from .errors import DbqlError
from .paths import CONF_DIR, is_run_dir

log = logging.getLogger("dbql.run")


#: A single run's user error, raised by :func:`main` after Hydra returns (through Hydra it
#: would get Hydra's "Error executing job" line).
_single_run_error: list[DbqlError] = []


@hydra.main(config_path=str(CONF_DIR), config_name="config", version_base="1.3")
def task(cfg: DictConfig) -> float:
    """One training run; returns ``train.objective`` (NaN if undefined) for sweepers."""
    if HydraConfig.get().mode == RunMode.MULTIRUN:
        return train_job(cfg)  # errors stop the sweep, with Hydra naming the failed job
    try:
        return train_job(cfg)
    except DbqlError as exc:
        _single_run_error.append(exc)
        return float("nan")


def train_job(cfg: DictConfig) -> float:
    """The job's run, or with ``train.seeds`` one run per seed in ``seed<k>/`` (their mean)."""
    obj = to_config(cfg)
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    progress = obj.train.progress
    if progress == "auto" and hc.mode == RunMode.MULTIRUN:
        progress = "log"  # parallel jobs: periodic log lines, no live line
    if not obj.train.seeds:
        return train_run(cfg, obj, run_dir, progress)
    objectives = []
    for seed in obj.train.seeds:
        one = copy.deepcopy(cfg)
        one.seed, one.train.seeds = seed, None
        objectives.append(train_run(one, to_config(one), run_dir / f"seed{seed}", progress))
    mean = float(np.mean(objectives))  # NaN if any seed has no objective
    result = {"seeds": list(obj.train.seeds), "objectives": objectives, "objective": mean}
    atomic_write_text(run_dir / SEEDS_FILE, json.dumps(result, indent=2) + "\n")
    log.info("seeds %s: objectives %s, mean %.4g", obj.train.seeds, objectives, mean)
    return mean


#: A ``train.seeds`` job's per-seed objectives and their mean (in the job directory).
SEEDS_FILE = "objective.json"


def train_run(cfg: DictConfig, obj: schema.Config, run_dir: Path, progress: str) -> float:
    """Train one run into ``run_dir``; returns its objective (NaN if undefined)."""
    done = jobs.complete_objective(run_dir, obj)
    if done is not None:
        log.info("%s is complete; skipped", run_dir)
        return done
    return jobs.objective_of(jobs.train(cfg, obj, run_dir, progress))


def resume_overrides(run_dir: Path, extra: list[str]) -> list[str]:
    """Overrides that continue the run in ``run_dir``: its own, then ``extra``, then resume."""
    if not run_dir.is_dir():
        raise DbqlError(f"cannot resume {run_dir}: no such directory")
    if not is_run_dir(run_dir):
        raise DbqlError(
            f"cannot resume {run_dir}: not a run directory (it needs config.yaml and episodes.csv)"
        )
    saved_file = run_dir / ".hydra" / "overrides.yaml"
    if not saved_file.is_file():
        raise DbqlError(f"cannot resume {run_dir}: .hydra/overrides.yaml is missing")
    try:
        saved = [str(o) for o in OmegaConf.load(saved_file)]
    except Exception as exc:
        raise DbqlError(f"cannot resume {run_dir}: unreadable .hydra/overrides.yaml ({exc})") from None
    saved = [o for o in saved if not o.startswith(("hydra.run.dir=", "train.resume="))]
    if any(o in ("-m", "--multirun") for o in extra):
        raise DbqlError("--resume continues one run; it cannot be combined with -m")
    return merge_overrides(saved, extra) + [f"hydra.run.dir={quoted(run_dir)}", "train.resume=true"]


def agent_file_overrides(args: list[str]) -> list[str]:
    """``agent=PATH.yaml`` (or ``exploration=``, e.g. a tuned preset) → ``agent=<its name>`` with
    the parent of its group directory (``agent/``) on Hydra's search path."""
    out, searchpath = [], []
    for a in args:
        key, _, value = a.partition("=")
        if key in ("agent", "exploration") and value.endswith((".yaml", ".yml")):
            path = Path(value).expanduser().resolve()
            if not path.is_file():
                raise DbqlError(f"{key}={value}: no such file")
            if path.parent.name != key:
                raise DbqlError(f"{key}={value}: a {key} preset file must lie in a directory named {key}/")
            if f"file://{path.parent.parent}" not in searchpath:
                searchpath.append(f"file://{path.parent.parent}")
            a = f"{key}={path.stem}"
        out.append(a)
    if searchpath:
        if any(a.startswith("hydra.searchpath=") for a in out):
            raise DbqlError("agent=PATH.yaml cannot be combined with hydra.searchpath=")
        out.append(f"hydra.searchpath=[{','.join(searchpath)}]")
    return out


def latest_resumable(overrides: list[str]) -> Path | None:
    """For ``train.resume=true`` without a run dir: the newest run of the same configuration."""
    from .train import SNAPSHOT

    pattern = Path(str(compose_dict(overrides, hydra_config=True).hydra.run.dir))
    candidates = sorted(p.parent.parent for p in pattern.parent.glob(f"*/{SNAPSHOT}"))
    return candidates[-1] if candidates else None


def resume_multirun(sweep_dir: Path, extra: list[str]) -> list[str]:
    """``dbql run -m`` arguments that continue the grid or Optuna multirun in ``sweep_dir``."""
    saved = sweeps.load_multirun(sweep_dir)
    if tuning.is_study(saved):
        return tuning.resume_overrides(sweep_dir, saved, extra)
    return sweeps.resume_overrides(sweep_dir, saved, extra)


@contextlib.contextmanager
def hydra_reuses(plan: sweeps.Plan) -> Iterator[None]:
    """Within this block Hydra reuses the plan's composition: ``Hydra.get_mode`` is the plan's
    ``hydra.mode``, and a single run's config (the plan's overrides and the ``hydra.mode=RUN``
    Hydra adds) is the plan's, once (tests/test_sweeps_compose.py checks both against Hydra's)."""
    from hydra._internal.config_loader_impl import ConfigLoaderImpl
    from hydra._internal.hydra import Hydra

    get_mode, load = Hydra.get_mode, ConfigLoaderImpl.load_configuration
    expected = plan.hydra_overrides + (["hydra.mode=RUN"] if plan.hydra_mode is None else [])
    reusable = [] if plan.multirun else [plan.hydra_config]

    def load_configuration(self: Any, config_name: str, overrides: list, run_mode: Any, **kw: Any) -> Any:
        if not (reusable and run_mode == RunMode.RUN and overrides == expected):
            return load(self, config_name, overrides, run_mode, **kw)
        cfg = reusable.pop()
        if plan.hydra_mode is None:  # the hydra.mode=RUN Hydra adds, applied as Hydra does
            cfg.hydra.mode = RunMode.RUN
            cfg.hydra.overrides.hydra.append("hydra.mode=RUN")
        return cfg

    Hydra.get_mode = lambda self, config_name, overrides: plan.hydra_mode  # type: ignore[method-assign]
    ConfigLoaderImpl.load_configuration = load_configuration  # type: ignore[method-assign]
    try:
        yield
    finally:
        Hydra.get_mode, ConfigLoaderImpl.load_configuration = get_mode, load  # type: ignore[method-assign]


def main(argv: list[str]) -> int:
    """``dbql run [--resume RUN_DIR|MULTIRUN_DIR] [--dry-run] [Hydra overrides and flags]``."""
    dry_run = "--dry-run" in argv
    args = [a for a in argv if a != "--dry-run"]
    if "--resume" in args:
        i = args.index("--resume")
        if i + 1 >= len(args) or args[i + 1].startswith("-") or "=" in args[i + 1]:
            raise DbqlError("--resume needs a run directory: dbql run --resume RUN_DIR [overrides]")
        run_dir = Path(args[i + 1])
        rest = args[:i] + args[i + 2 :]
        if sweeps.is_multirun_dir(run_dir):
            args = resume_multirun(run_dir, [a for a in rest if a not in ("-m", "--multirun")])
        else:
            args = resume_overrides(run_dir, rest)
    elif "train.resume=true" in [a.lower() for a in args] and not any(
        a.startswith("hydra.run.dir=") or a in ("-m", "--multirun") for a in args
    ):
        found = latest_resumable([a for a in args if not a.startswith("-")])
        if found is not None:
            args = resume_overrides(found, args)
        else:
            log.warning(
                "train.resume=true: no earlier run of this configuration to resume; starting a new one"
            )
    args = agent_file_overrides(args)
    flags = {a for a in args if a.startswith("-")}
    known_mode: contextlib.AbstractContextManager = contextlib.nullcontext()
    if flags <= {"-m", "--multirun"}:
        # compose every job first: bad input fails before Hydra makes a run dir or starts a job
        plan = sweeps.plan([a for a in args if not a.startswith("-")], multirun=bool(flags))
        if dry_run:
            print(sweeps.describe(plan))
            return 0
        sweeps.check_implementations(plan)
        known_mode = hydra_reuses(plan)
    elif dry_run:
        raise DbqlError("--dry-run cannot be combined with Hydra's flags (" + ", ".join(sorted(flags)) + ")")
    # Hydra re-raises instead of printing multi-line reports; we turn them into one line.
    os.environ["HYDRA_FULL_ERROR"] = "1"
    saved_argv, sys.argv = sys.argv, ["dbql run", *args]
    _single_run_error.clear()
    try:
        with known_mode:
            task()
        if _single_run_error:
            raise _single_run_error[0]
    except DbqlError:
        raise
    except (HydraException, OmegaConfBaseException) as exc:
        raise DbqlError(explain(exc)) from None
    finally:
        sys.argv = saved_argv
    return 0
