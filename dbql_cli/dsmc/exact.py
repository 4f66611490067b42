"""Exact evaluation of a deterministic policy on a compiled model (spec §6 "Exact").

The policy induces a Markov chain; :func:`dbql_cli.envs.optimal.policy_values` computes
its values (bounded: H sparse matrix–vector products; unbounded: a graph pre-pass for
the states that cannot reach a reward, then one sparse solve). This module only turns a
policy into one action per state — one batched call for all decision states — and reads
off the values of the initial distribution.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from ..envs.model import CompiledModel
from ..envs.optimal import initial_value, policy_values
from ..errors import DbqlError


def policy_actions(
    model: CompiledModel, policy: np.ndarray | Callable[[np.ndarray], np.ndarray]
) -> np.ndarray:
    """One action per state (-1 for terminal states), from an array or a batched function.

    A function is called once, on all non-terminal states.
    """
    if not callable(policy):
        actions = np.asarray(policy, dtype=np.int64)
        if actions.shape != (model.num_states,):
            raise DbqlError(f"policy has {actions.shape[0]} actions; the model has {model.num_states} states")
        return actions
    actions = np.full(model.num_states, -1, dtype=np.int64)
    decision = np.flatnonzero(~model.terminal)
    if decision.size:
        got = np.asarray(policy(decision), dtype=np.int64).reshape(-1)
        if got.shape != decision.shape:
            raise DbqlError(f"policy returned {got.shape[0]} actions for {decision.shape[0]} states")
        actions[decision] = got
    return actions


def check_inputs(model: CompiledModel, horizon: int | None, method: str) -> None:
    """``method`` (exact evaluation, SMC) needs a compiled model and a horizon ≥ 1 (or None)."""
    if getattr(model, "backend", "compiled") != "compiled":
        raise DbqlError(f"{method} needs a compiled model (the env uses the on-the-fly backend)")
    if horizon is not None and horizon < 1:
        raise DbqlError(f"horizon must be >= 1, got {horizon}")


@dataclasses.dataclass(frozen=True)
class ExactResult:
    grp: float
    ret: float
    horizon: int | None
    seconds: float


def exact(model: CompiledModel, actions: np.ndarray, horizon: int | None) -> ExactResult:
    """GRP and expected return of the policy ``actions`` within ``horizon`` (None: unbounded)."""
    started = time.perf_counter()
    check_inputs(model, horizon, "exact evaluation")
    try:
        grp = initial_value(model, policy_values(model, actions, "goal", horizon))
        ret = initial_value(model, policy_values(model, actions, "return", horizon))
    except ValueError as exc:  # an unavailable action
        raise DbqlError(f"cannot evaluate the policy: {exc}") from None
    return ExactResult(grp, ret, horizon, time.perf_counter() - started)
