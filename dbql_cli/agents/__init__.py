"""Agents (spec §3): DQN and the DBQL family (incl. the matrix agent dbql_m), on shared
networks, buffers and targets."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import AgentConfig
from ..timers import Timers
from .base import Agent
from .dbql import DBQLExpected, DBQLSample
from .dqn import DQN
from .nstep_matrix import DBQLMatrix
from .targets import BonusFn

#: agent name (conf/agent/<name>.yaml) → class
AGENT_CLASSES: dict[str, type[Agent]] = {
    "dqn": DQN,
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
    backprop: str = "numpy",
) -> Agent:
    """The agent ``cfg.name`` on ``model`` (its networks drawn from torch's global RNG);
    ``noisy``: NoisyNet layers with ``sigma0``; ``bonus_fn``: intrinsic reward in TD targets;
    ``backprop`` (``train.backprop``): learning steps in NumPy or with torch autograd."""
    return AGENT_CLASSES[cfg.name](
        cfg, model, n, rng, timers=timers, noisy=noisy, sigma0=sigma0, bonus_fn=bonus_fn, backprop=backprop
    )


__all__ = ["AGENT_CLASSES", "Agent", "build_agent"]
