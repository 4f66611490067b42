"""Hydra composition of ``dbql run`` configs outside the command line, its errors as one-line
:class:`DbqlError`s (:func:`explain`); imports neither the training code nor torch.
"""

from __future__ import annotations

import copy
import dataclasses
import re
from pathlib import Path
from typing import Any

from hydra.errors import HydraException, MissingConfigException, OverrideParseException
from omegaconf import DictConfig, OmegaConf, open_dict
from omegaconf.errors import ConfigAttributeError, ConfigKeyError, OmegaConfBaseException, ValidationError

from . import config as schema
from .envs import registry
from .errors import DbqlError
from .paths import CONF_DIR

#: Written into the sweep directory by Hydra's sweepers (and by tuning's callback).
MULTIRUN_FILE = "multirun.yaml"

schema.register()
#: Sections whose keys an unknown key's error lists (other sections: the top-level keys).
_HINTED = ("agent", "exploration", "train", "env", "experiment")


def to_config(cfg: DictConfig) -> schema.Config:
    """The validated objects of a composed config (ranges checked in ``__post_init__``)."""
    try:
        obj = OmegaConf.to_object(cfg)
    except OmegaConfBaseException as exc:
        raise DbqlError(explain(exc)) from None
    assert isinstance(obj, schema.Config)
    added = _added_key(cfg, obj)
    if added is not None:
        raise DbqlError(_unknown_key(*added))
    registry.validate(obj.env)  # the env group's own checks (names of modes, ranges)
    return obj


def _added_key(node: DictConfig, obj: Any, prefix: str = "") -> tuple[str, type] | None:
    """(key, its section's schema) of a key that ``++key=…`` force-added to a structured
    section: OmegaConf keeps it as a plain attribute, so a typo would pass unseen."""
    names = {f.name for f in dataclasses.fields(obj)}
    for key in node:
        if key not in names:
            return f"{prefix}{key}", type(obj)
        child, child_node = getattr(obj, str(key)), node._get_node(key)
        if dataclasses.is_dataclass(child) and isinstance(child_node, DictConfig):
            found = _added_key(child_node, child, f"{prefix}{key}.")
            if found is not None:
                return found
    return None


def _unknown_key(key: str, chosen: type | None = None) -> str:
    """The one line for an unknown key: the keys of its section (of the chosen option's
    schema, for agent and exploration)."""
    head = key.rpartition(".")[0]
    classes = schema.SECTIONS[head] if head in _HINTED else [schema.Config]
    known = sorted({f.name for cls in classes for f in dataclasses.fields(cls)})
    where = f"keys of {head}" if head else "top-level keys"
    if head in ("agent", "exploration") and dataclasses.is_dataclass(chosen):
        known = sorted(f.name for f in dataclasses.fields(chosen))
        where = f"keys of {head}={_option_name(chosen, head)}"
    return f"unknown config key {key!r}; {where}: {', '.join(known)}"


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


def job_config(hydra_cfg: DictConfig) -> DictConfig:
    """``compose_dict(overrides)`` from its ``hydra_config=True`` composition, without composing again."""
    cfg = copy.deepcopy(hydra_cfg)
    with open_dict(cfg):
        del cfg["hydra"]
    return cfg


def compose_config(overrides: list[str]) -> tuple[schema.Config, DictConfig]:
    """The validated config of ``dbql run <overrides>`` (and its DictConfig), outside Hydra's jobs."""
    cfg = compose_dict(overrides)
    return to_config(cfg), cfg


def override_key(override: str) -> str:
    """``+agent.lr=0.1`` → ``agent.lr``."""
    return override.split("=", 1)[0].lstrip("+~")


def merge_overrides(saved: list[str], extra: list[str]) -> list[str]:
    """Saved overrides with those of the same key replaced by ``extra`` (later wins)."""
    keys = {override_key(o) for o in extra}
    return [o for o in saved if override_key(o) not in keys] + extra


def quoted(path: Path | str) -> str:
    """``path`` as a quoted value of a Hydra override."""
    return "'" + str(path).replace("\\", "\\\\").replace("'", "\\'") + "'"


def relaunch(
    sweep_dir: Path, saved: DictConfig, extra: list[str], drop: tuple[str, ...], *tail: str
) -> list[str]:
    """``dbql run -m`` arguments that relaunch the multirun recorded in ``saved`` (its
    ``multirun.yaml``) into ``sweep_dir``: its overrides but those starting with ``drop``,
    ``extra`` on top (:func:`merge_overrides`), then ``tail``."""
    hydra, task = (
        [o for o in map(str, saved.hydra.overrides[k]) if not o.startswith(drop)] for k in ("hydra", "task")
    )
    return ["-m", *hydra, *merge_overrides(task, extra), f"hydra.sweep.dir={quoted(sweep_dir)}", *tail]


def _option_name(cls: type, group: str) -> str:
    options = schema.AGENTS if group == "agent" else schema.EXPLORATIONS
    return next((name for name, c in options.items() if c is cls), cls.__name__)


def explain(exc: BaseException) -> str:
    """One line for Hydra's and OmegaConf's errors: what is wrong, and what is allowed."""
    if isinstance(exc, MissingConfigException) and exc.missing_cfg_file:
        group, _, option = exc.missing_cfg_file.rpartition("/")
        known = exc.options  # None for an option of a list (logger=[csv,x]): the group's files
        known = known if known is not None else [p.stem for p in (CONF_DIR / group).glob("*.yaml")]
        options = sorted(o for o in known if not o.startswith("schema"))
        if options:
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
        # the selected option's schema, e.g. NoisyNetConfig
        return _unknown_key(key, getattr(cause, "object_type", None))
    if isinstance(exc, OverrideParseException):
        return f"cannot parse the command line: {str(exc).strip().splitlines()[0]}"
    lines = [line.strip() for line in str(exc).strip().splitlines() if line.strip()]
    return lines[0] if lines else type(exc).__name__
