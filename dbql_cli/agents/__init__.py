"""Agents (spec §3): DQN, Double DQN and the DBQL family, on shared networks, buffers and targets."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import AgentConfig
from .base import Agent
from .dbql import DBQLExpected, DBQLSample
from .ddqn import DoubleDQN
from .dqn import DQN
from .nstep_matrix import DBQLMatrix

#: agent name (conf/agent/<name>.yaml) → class
AGENT_CLASSES: dict[str, type[Agent]] = {
    "dqn": DQN,
    "ddqn": DoubleDQN,
    "dbql_s": DBQLSample,
    "dbql": DBQLExpected,  # = dbql_dp with n = 1
    "dbql_dp": DBQLExpected,
    "dbql_m": DBQLMatrix,
}


def build_agent(cfg: AgentConfig, model: Any, n: int, rng: np.random.Generator, **options: Any) -> Agent:
    """The agent ``cfg.name`` on ``model`` (``options``: :class:`Agent`'s keywords): ``rng`` draws its
    minibatches, ``net_rng`` (default: derived from ``rng``) its weights and noise."""
    return AGENT_CLASSES[cfg.name](cfg, model, n, rng, **options)


__all__ = ["AGENT_CLASSES", "Agent", "build_agent"]
