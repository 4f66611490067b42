"""``dbql run``: the Hydra app (config root ``conf/``) around :class:`dbql_cli.train.Trainer`.

Hydra composes the config from ``conf/`` and the command line (``env=… agent=… n=3``,
``-m`` sweeps, ``hydra/launcher=joblib``, ``hydra/sweeper=optuna``); the task validates it
into :class:`dbql_cli.config.Config`, trains, and returns the objective for sweepers.
Hydra's multi-line errors become one-line :class:`DbqlError`s (see :func:`explain`).
"""

from __future__ import annotations

import dataclasses as d
import logging
import os
import re
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException, ValidationError

from . import config as schema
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
    obj = to_config(cfg)
    hc = HydraConfig.get()
    run_dir = Path(hc.runtime.output_dir)
    progress = obj.train.progress
    if progress == "auto" and hc.mode == RunMode.MULTIRUN:
        progress = "log"  # parallel jobs: periodic log lines, no live line
    trainer = Trainer(
        obj,
        run_dir,
        env_dict=OmegaConf.to_container(cfg.env, resolve=True),
        config_text=OmegaConf.to_yaml(cfg, resolve=True),
        progress=progress,
    )
    summary = trainer.run()
    objective = summary["objective"]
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


def latest_resumable(overrides: list[str]) -> Path | None:
    """For ``train.resume=true`` without a run dir: the newest run of the same
    env/agent/exploration/n/seed (the run-dir layout is predictable from the overrides)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose("config", overrides=overrides, return_hydra_config=True)
            pattern = Path(str(cfg.hydra.run.dir))
    except (HydraException, OmegaConfBaseException) as exc:
        raise DbqlError(explain(exc)) from None
    finally:
        GlobalHydra.instance().clear()
    candidates = sorted(p.parent.parent for p in pattern.parent.glob(f"*/{SNAPSHOT}"))
    return candidates[-1] if candidates else None


def main(argv: list[str]) -> int:
    """``dbql run [--resume RUN_DIR] [Hydra overrides and flags]``."""
    args = list(argv)
    if "--resume" in args:
        i = args.index("--resume")
        if i + 1 >= len(args) or args[i + 1].startswith("-") or "=" in args[i + 1]:
            raise DbqlError("--resume needs a run directory: dbql run --resume RUN_DIR [overrides]")
        run_dir = Path(args[i + 1])
        args = resume_overrides(run_dir, args[:i] + args[i + 2 :])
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
    if not any(a.startswith("-") for a in args):
        compose_config(args)  # a single run: reject bad input before Hydra makes the run dir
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
        "": [schema.Config],
    }
    return sorted({f.name for cls in classes.get(head, []) for f in d.fields(cls)})


def explain(exc: BaseException) -> str:
    """One line for Hydra's and OmegaConf's errors: what is wrong, and what is allowed."""
    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file and exc.options is not None:
        group, _, option = exc.missing_cfg_file.rpartition("/")
        options = sorted(o for o in exc.options if not o.startswith("schema"))
        return f"unknown {group} {option!r}; allowed: {', '.join(options)}"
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
        known = _group_keys(head if head in ("agent", "exploration", "train", "env") else "")
        where = f"keys of {head}" if head else "top-level keys"
        return f"unknown config key {key!r}; {where}: {', '.join(known)}"
    if isinstance(exc, OverrideParseException):
        return f"cannot parse the command line: {str(exc).strip().splitlines()[0]}"
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__


def compose_config(overrides: list[str]) -> tuple[schema.Config, DictConfig]:
    """The validated config of ``dbql run <overrides>`` without running Hydra's job
    machinery (for tests, benchmarks and notebooks)."""
    from hydra import compose, initialize_config_dir
    from hydra.core.global_hydra import GlobalHydra

    GlobalHydra.instance().clear()
    try:
        with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
            cfg = compose("config", overrides=overrides)
    except (HydraException, OmegaConfBaseException) as exc:
        raise DbqlError(explain(exc)) from None
    finally:
        GlobalHydra.instance().clear()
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
