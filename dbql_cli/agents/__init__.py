"""Agents (spec §3): DQN, Double DQN and the DBQL family, on shared networks, buffers and targets."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import AgentConfig
from ..timers import Timers
from .base import Agent
from .dbql import DBQLExpected, DBQLSample
from .ddqn import DoubleDQN
from .dqn import DQN
from .nstep_matrix import DBQLMatrix
from .targets import BonusFn

#: agent name (conf/agent/<name>.yaml) → class
AGENT_CLASSES: dict[str, type[Agent]] = {
    "dqn": DQN,
    "ddqn": DoubleDQN,
    "dbql_s": DBQLSample,
    "dbql": DBQLExpected,  # = dbql_dp with n = 1
    "dbql_dp": DBQLExpected,
    "dbql_m": DBQLMatrix,
}


def build_agent(
    cfg: AgentConfig,
    model: Any,
    n: int,
    rng: np.random.Generator,
    *,
    timers: Timers | None = None,
    noisy: bool = False,
    sigma0: float = 0.5,
    bonus_fn: BonusFn | None = None,
    backprop: str = "numba",
    net_rng: np.random.Generator | None = None,
) -> Agent:
    """The agent ``cfg.name`` on ``model``: ``rng`` draws its minibatches, ``net_rng`` (default:
    derived from ``rng``) its weights and noise; ``bonus_fn``: intrinsic reward in TD targets."""
    return AGENT_CLASSES[cfg.name](
        cfg, model, n, rng, timers=timers, noisy=noisy, sigma0=sigma0, bonus_fn=bonus_fn, backprop=backprop,
        net_rng=net_rng,
    )  # fmt: skip


__all__ = ["AGENT_CLASSES", "Agent", "build_agent"]
