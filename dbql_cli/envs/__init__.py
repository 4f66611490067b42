"""Environments: JANI models → decision MDPs (compiled or on the fly) → Gymnasium envs."""

from __future__ import annotations

from typing import Any

import gymnasium as gym

from .gym_env import DbqlEnv
from .model import CompiledModel

__all__ = ["CompiledModel", "DbqlEnv", "make_env", "register_envs"]


def make_env(name: str = "racetrack", *, render_mode: str | None = None, **overrides: Any) -> DbqlEnv:
    """A Gymnasium env for a registered env name (or a JANI file path); ``overrides`` are
    ``EnvConfig`` keys, e.g. ``gym.make("dbql/Elevators-v0", invalid_action_reward=-20)``."""
    from .registry import build, env_config

    cfg = env_config(name, **overrides)
    built = build(cfg)
    return DbqlEnv(
        built.model,
        cfg.max_steps,
        invalid_action_reward=cfg.invalid_action_reward,
        render_mode=render_mode,
        name=cfg.name,
    )


def register_envs() -> None:
    """Register every env of ``conf/env`` as ``dbql/<Name>-v0`` with Gymnasium."""
    from omegaconf import OmegaConf

    from .registry import ENV_CONF_DIR, env_names

    for name in env_names():
        gym_id = OmegaConf.load(ENV_CONF_DIR / f"{name}.yaml").get("gym_id")
        if gym_id and gym_id not in gym.registry:
            gym.register(id=gym_id, entry_point="dbql_cli.envs:make_env", kwargs={"name": name})


register_envs()
