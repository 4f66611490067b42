"""The references of every policy's numbers within a horizon (spec §6; issue 11): the optimal
GRP / expected return (value iteration, the ceiling) and those of the uniform random policy
over the available actions (exact on its Markov chain, the floor). Both are cached in
``<cache>/reference/<hash of the model's arrays>.json``: valid for exactly that model,
whatever config produced it, so firewire's unbounded optimum is computed once per machine.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_write_text
from ..envs.model import CompiledModel
from ..envs.optimal import (
    ObjectiveName,
    chain_values,
    entry_values,
    initial_value,
    optimal_pairs,
    optimal_values,
)
from ..paths import cache_dir
from .smc import horizon_label

_FINGERPRINT_FIELDS = (
    "terminal", "goal", "entry_reward", "state_ptr", "pair_action", "pair_ptr", "out_next", "out_prob",
    "init_states", "init_probs",
)  # fmt: skip


def fingerprint(model: CompiledModel) -> str:
    """A content hash of everything the optimal values depend on."""
    h = hashlib.sha256()
    for name in _FINGERPRINT_FIELDS:
        a = np.ascontiguousarray(getattr(model, name))
        h.update(f"{name}:{a.dtype.str}:{a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()[:32]


def _read(path: Path) -> dict[str, Any]:
    with contextlib.suppress(OSError, ValueError):
        data = json.loads(path.read_text(encoding="utf-8"))
        if isinstance(data, dict):
            return data
    return {}


def _cached_reference(
    model: CompiledModel,
    key: str,
    values: Callable[[CompiledModel, ObjectiveName, int | None], np.ndarray],
    horizon: int | None,
    use_cache: bool,
) -> dict[str, float]:
    """``{"grp", "return", "seconds"}`` of ``values`` from the initial distribution, cached
    under ``key`` in the model's reference file."""
    path = cache_dir() / "reference" / f"{fingerprint(model)}.json" if use_cache else None
    if path is not None:
        hit = _read(path).get(key)
        if isinstance(hit, dict) and {"grp", "return", "seconds"} <= hit.keys():
            return {k: float(hit[k]) for k in ("grp", "return", "seconds")}
    started = time.perf_counter()
    result = {
        "grp": initial_value(model, values(model, "goal", horizon)),
        "return": initial_value(model, values(model, "return", horizon)),
    }
    result["seconds"] = time.perf_counter() - started
    if path is not None:
        # Read again right before writing: another process may have added horizons.
        data = _read(path)
        data[key] = result
        with contextlib.suppress(OSError):
            atomic_write_text(path, json.dumps(data, indent=1, sort_keys=True))
    return result


def optimal_reference(
    model: CompiledModel, horizon: int | None, *, use_cache: bool = True
) -> dict[str, float]:
    """``{"grp", "return", "seconds"}``: optimal values from the initial distribution."""
    return _cached_reference(model, horizon_label(horizon), optimal_values, horizon, use_cache)


def random_values(model: CompiledModel, objective: ObjectiveName, horizon: int | None) -> np.ndarray:
    """Exact value of every state under the uniform random policy over available actions:
    the chain P(s, s') = Σ_a p(s' | s, a) / |A(s)|, solved as a policy's chain is."""
    weight = 1.0 / np.diff(model.state_ptr)[model.pair_state]  # every pair's state has a pair
    rows, cols = model.pair_state[model.out_pair], model.out_next.astype(np.int64)
    probs = weight[model.out_pair] * model.out_prob
    return chain_values(model, rows, cols, probs, entry_values(model, objective), horizon)


def random_reference(
    model: CompiledModel, horizon: int | None, *, use_cache: bool = True
) -> dict[str, float]:
    """``{"grp", "return", "seconds"}`` of the uniform random policy from the initial distribution."""
    return _cached_reference(model, "random:" + horizon_label(horizon), random_values, horizon, use_cache)


def optimal_policy(model: CompiledModel, objective: ObjectiveName = "goal") -> np.ndarray:
    """An optimal stationary policy (one action per state, -1 terminal) for the unbounded
    objective (:func:`~dbql_cli.envs.optimal.optimal_pairs`). For returns (mixed signs)
    the tests check the result against the optimal value."""
    pairs, _ = optimal_pairs(model, entry_values(model, objective))
    return np.where(pairs >= 0, model.pair_action[np.maximum(pairs, 0)], -1)
