"""``dbql run``: the Hydra app (config root ``conf/``) around :class:`dbql_cli.train.Trainer`.

Hydra composes the config from ``conf/`` and the command line (``env=… agent=… n=3``,
``-m`` sweeps, ``hydra/launcher=joblib``, ``hydra/sweeper=optuna``); the task validates it
into :class:`dbql_cli.config.Config`, trains, and returns the objective for sweepers.
Hydra's multi-line errors become one-line :class:`DbqlError`s (see :func:`explain`).
"""

from __future__ import annotations

import copy
import dataclasses
import json
import logging
import os
import re
import sys
from pathlib import Path

import hydra
import numpy as np
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException, ValidationError

from . import config as schema
from .atomic import atomic_write_text
from .envs import registry
from .envs.config import EnvConfig
from .errors import DbqlError
from .paths import CONF_DIR
from .train import SNAPSHOT, Trainer, is_run_dir

log = logging.getLogger("dbql.run")
schema.register()


def to_config(cfg: DictConfig) -> schema.Config:
    """The validated objects of a composed config (ranges checked in ``__post_init__``)."""
    try:
        obj = OmegaConf.to_object(cfg)
    except OmegaConfBaseException as exc:
        raise DbqlError(explain(exc)) from None
    assert isinstance(obj, schema.Config)
    registry.validate(obj.env)  # the env group's own checks (names of modes, ranges)
    return obj


#: A single run's user error, raised again by :func:`main` after Hydra returns (raising it
#: through Hydra would add Hydra's "Error executing job" line to our one-line message).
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
    done = complete_objective(run_dir, obj)
    if done is not None:
        log.info("%s is complete; skipped", run_dir)
        return done
    trainer = Trainer(
        obj,
        run_dir,
        env_dict=OmegaConf.to_container(cfg.env, resolve=True),
        config_text=OmegaConf.to_yaml(cfg, resolve=True),
        progress=progress,
    )
    objective = trainer.run()["objective"]
    return float("nan") if objective is None else float(objective)


def complete_objective(run_dir: Path, obj: schema.Config) -> float | None:
    """With ``train.resume``: the objective of a run in ``run_dir`` that already finished
    the same budgets (so a resumed multirun skips it), else None (train or continue it)."""
    if not obj.train.resume or not (run_dir / "summary.json").is_file():
        return None
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        saved = OmegaConf.load(run_dir / "config.yaml").train
    except Exception:  # unreadable: the Trainer's resume reports it
        return None
    if summary.get("status") != "complete":
        return None
    if any(saved.get(key) != getattr(obj.train, key) for key in ("episodes", "steps", "seconds")):
        return None  # a larger budget: continue the run
    objective = summary.get("objective")
    return float("nan") if objective is None else float(objective)


# -- the command line -----------------------------------------------------------------------


def _override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("+~")


def _merge_overrides(saved: list[str], extra: list[str]) -> list[str]:
    """Saved overrides with those of the same key replaced by ``extra`` (later wins)."""
    keys = {_override_key(o) for o in extra}
    return [o for o in saved if _override_key(o) not in keys] + extra


def resume_overrides(run_dir: Path, extra: list[str]) -> list[str]:
    """Overrides that continue the run in ``run_dir``: its own + ``extra`` (e.g. a larger
    ``train.episodes``) + the run dir + ``train.resume=true``."""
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
    quoted = str(run_dir).replace("\\", "\\\\").replace("'", "\\'")
    return _merge_overrides(saved, extra) + [f"hydra.run.dir='{quoted}'", "train.resume=true"]


def agent_file_overrides(args: list[str]) -> list[str]:
    """``agent=PATH.yaml`` (e.g. the tuned preset that ``thesis_tuning`` writes; also
    ``exploration=``) → that file's directory on Hydra's search path and ``agent=<its
    name>``. The file must lie in a directory named after its group (``agent/``)."""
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
    """For ``train.resume=true`` without a run dir: the newest run of the same
    env/agent/exploration/n/seed (the run-dir layout is predictable from the overrides)."""
    pattern = Path(str(compose_dict(overrides, hydra_config=True).hydra.run.dir))
    candidates = sorted(p.parent.parent for p in pattern.parent.glob(f"*/{SNAPSHOT}"))
    return candidates[-1] if candidates else None


def main(argv: list[str]) -> int:
    """``dbql run [--resume RUN_DIR|MULTIRUN_DIR] [--dry-run] [Hydra overrides and flags]``."""
    from . import sweeps

    args = list(argv)
    dry_run = "--dry-run" in args
    args = [a for a in args if a != "--dry-run"]
    if "--resume" in args:
        i = args.index("--resume")
        if i + 1 >= len(args) or args[i + 1].startswith("-") or "=" in args[i + 1]:
            raise DbqlError("--resume needs a run directory: dbql run --resume RUN_DIR [overrides]")
        run_dir = Path(args[i + 1])
        rest = args[:i] + args[i + 2 :]
        if sweeps.is_multirun_dir(run_dir):
            args = sweeps.resume_overrides(run_dir, [a for a in rest if a not in ("-m", "--multirun")])
        else:
            args = resume_overrides(run_dir, rest)
    elif "train.resume=true" in [a.lower() for a in args] and not any(
        a.startswith("hydra.run.dir=") for a in args
    ):
        if not any(a in ("-m", "--multirun") for a in args):
            found = latest_resumable([a for a in args if not a.startswith("-")])
            if found is not None:
                args = resume_overrides(found, args)
            else:
                log.warning(
                    "train.resume=true: no earlier run of this configuration to resume; starting a new one"
                )
    args = agent_file_overrides(args)
    flags = {a for a in args if a.startswith("-")}
    if flags <= {"-m", "--multirun"}:
        # Reject bad input before Hydra makes a run dir; for a multirun, compose every job
        # first, so that a missing agent or technique fails before the first job starts.
        plan = sweeps.plan([a for a in args if not a.startswith("-")], multirun=bool(flags))
        if dry_run:
            print(sweeps.describe(plan))
            return 0
    elif dry_run:
        raise DbqlError("--dry-run cannot be combined with Hydra's flags (" + ", ".join(sorted(flags)) + ")")
    # Hydra re-raises instead of printing multi-line reports; we turn them into one line.
    os.environ["HYDRA_FULL_ERROR"] = "1"
    saved_argv = sys.argv
    sys.argv = ["dbql run", *args]
    _single_run_error.clear()
    try:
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


# -- error messages -------------------------------------------------------------------------


def _group_keys(head: str) -> list[str]:
    classes: dict[str, list[type]] = {
        "agent": list(schema.AGENTS.values()),
        "exploration": list(schema.EXPLORATIONS.values()),
        "train": [schema.TrainConfig],
        "env": [EnvConfig],
        "experiment": [schema.ExperimentConfig],
        "": [schema.Config],
    }
    return sorted({f.name for cls in classes.get(head, []) for f in dataclasses.fields(cls)})


def _option_name(cls: type, group: str) -> str:
    options = schema.AGENTS if group == "agent" else schema.EXPLORATIONS
    return next((name for name, c in options.items() if c is cls), cls.__name__)


def explain(exc: BaseException) -> str:
    """One line for Hydra's and OmegaConf's errors: what is wrong, and what is allowed."""
    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file and exc.options is not None:
        group, _, option = exc.missing_cfg_file.rpartition("/")
        options = sorted(o for o in exc.options if not o.startswith("schema"))
        return f"unknown {group} {option!r}; allowed: {', '.join(options)}"
    inner: BaseException | None = exc
    while inner is not None:  # raised by our resolvers (e.g. experiment.scale), wrapped by OmegaConf
        if isinstance(inner, DbqlError):
            return str(inner)
        inner = inner.__cause__ or inner.__context__
    cause = exc.__cause__ if exc.__cause__ is not None else exc
    if isinstance(cause, ValidationError) and getattr(cause, "full_key", None):
        allowed = schema.allowed_values(str(cause.full_key))
        value = cause.value if hasattr(cause, "value") else None
        hint = f"; allowed: {allowed}" if allowed else ""
        return f"invalid value {cause.full_key}={value!r}{hint}"
    if isinstance(cause, (ConfigAttributeError, ConfigKeyError)):
        match = re.search(r"Could not override '([^']+)'", str(exc))
        key = match.group(1) if match else str(getattr(cause, "full_key", "") or "")
        head = key.rpartition(".")[0]
        known = _group_keys(head if head in ("agent", "exploration", "train", "env", "experiment") else "")
        where = f"keys of {head}" if head else "top-level keys"
        chosen = getattr(cause, "object_type", None)  # the selected option's schema, e.g. NoisyNetConfig
        if head in ("agent", "exploration") and dataclasses.is_dataclass(chosen):
            known = sorted(f.name for f in dataclasses.fields(chosen))
            where = f"keys of {head}={_option_name(chosen, head)}"
        return f"unknown config key {key!r}; {where}: {', '.join(known)}"
    if isinstance(exc, OverrideParseException):
        return f"cannot parse the command line: {str(exc).strip().splitlines()[0]}"
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def compose_dict(overrides: list[str], *, hydra_config: bool = False) -> DictConfig:
    """Hydra's composition of ``dbql run <overrides>`` (with the ``hydra`` node if asked),
    outside Hydra's job machinery; its errors become one-line :class:`DbqlError`s."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            return compose("config", overrides=overrides, return_hydra_config=hydra_config)
    except (HydraException, OmegaConfBaseException) as exc:
        raise DbqlError(explain(exc)) from None
    finally:
        GlobalHydra.instance().clear()


def compose_config(overrides: list[str]) -> tuple[schema.Config, DictConfig]:
    """The validated config of ``dbql run <overrides>`` without running Hydra's job
    machinery (for tests, benchmarks and notebooks)."""
    cfg = compose_dict(overrides)
    return to_config(cfg), cfg


def train_in_process(overrides: list[str], run_dir: Path | str, progress: str = "none") -> dict:
    """Train ``dbql run <overrides>`` into ``run_dir`` in this process; return summary.json."""
    obj, cfg = compose_config(overrides)
    trainer = Trainer(
        obj,
        Path(run_dir),
        env_dict=OmegaConf.to_container(cfg.env, resolve=True),
        config_text=OmegaConf.to_yaml(cfg, resolve=True),
        progress=progress,
    )
    return trainer.run()
