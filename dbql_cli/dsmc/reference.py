"""The references of every policy's numbers: the optimal (ceiling) and the uniform random
(floor) GRP / expected return within a horizon (spec §6; issue 11).

The optimal values come from value iteration on the compiled MDP
(:mod:`dbql_cli.envs.optimal`). The random policy picks uniformly among the *available*
actions of each state (as an agent that masks unavailable actions and knows nothing);
it turns the MDP into a Markov chain whose values are exact: H averaged Bellman backups
(bounded), or one sparse solve after the same graph pre-pass as a policy's (unbounded).
Both are cached
in ``<cache>/reference/<model fingerprint>.json``: the fingerprint hashes the model's
arrays, so the cache is valid for exactly the model it was computed on (whatever config
produced it), and firewire's unbounded optimum (seconds) is computed once per machine.
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import time
from collections.abc import Callable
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
    pair_values,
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


def _cache_path(model: CompiledModel):
    return cache_dir() / "reference" / f"{fingerprint(model)}.json"


def _read(path) -> dict[str, Any]:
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
    """``{"grp", "return", "seconds"}`` of ``values`` from the initial distribution,
    cached under ``key`` in the model's reference file."""
    path = _cache_path(model) if use_cache else None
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
    """Exact value of every state under the uniform random policy over available actions."""
    r = entry_values(model, objective)
    counts = np.diff(model.state_ptr).astype(np.float64)  # available actions per state
    weight = np.where(counts[model.pair_state] > 0, 1.0 / np.maximum(counts[model.pair_state], 1), 0.0)
    if horizon is not None:
        v = np.zeros(model.num_states)
        for _ in range(horizon):
            q = pair_values(model, r, v)
            v = np.bincount(model.pair_state, weights=weight * q, minlength=model.num_states)
        return v
    # The chain: P(s, s') = Σ_a w(s, a)·p(s' | s, a), solved as a policy's chain is.
    probs = weight[model.out_pair] * model.out_prob
    rows, cols = model.pair_state[model.out_pair], model.out_next.astype(np.int64)
    return chain_values(model, rows, cols, probs, r, None)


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
