"""Exact evaluation of a deterministic policy on a compiled model (spec §6 "Exact"): one
action per state from one batched call, then the values of its Markov chain
(:func:`dbql_cli.envs.optimal.policy_values`) from the initial distribution."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np

from ..envs.model import CompiledModel
from ..envs.optimal import initial_value, policy_values
from ..errors import DbqlError

#: One action per state, or a batched function of state indices.
Policy = np.ndarray | Callable[[np.ndarray], np.ndarray]


def policy_actions(model: CompiledModel, policy: Policy) -> np.ndarray:
    """One action per state (-1 for terminal states): an array, or a batched function called
    once on all non-terminal states."""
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
