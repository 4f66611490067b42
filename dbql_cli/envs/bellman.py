"""Bellman backups over a model's successor CSR groups (``model.successors(states)``), in
NumPy on whole batches, for the agents' TD targets and the DSMC greedy policy: Q(s, a) =
Σ p·[r + γ·V(s')] with V(terminal) = 0 (spec §3), per-group max and first argmax."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .model import Successors

ValueFn = Callable[[np.ndarray], np.ndarray]


def _group_starts(group: np.ndarray, num_groups: int) -> tuple[np.ndarray, np.ndarray]:
    """(non-empty groups, start of each of them) of a sorted group index array."""
    counts = np.bincount(group, minlength=num_groups)
    has = counts > 0
    return has, np.concatenate([[0], np.cumsum(counts)[:-1]])[has]


def max_per_group(values: np.ndarray, group: np.ndarray, num_groups: int, empty: float = 0.0) -> np.ndarray:
    """max of ``values`` within each group; ``group`` must be sorted (as ``pair_state`` is)."""
    result = np.full(num_groups, empty, dtype=np.float64)
    if values.size:
        has, starts = _group_starts(group, num_groups)
        result[has] = np.maximum.reduceat(values, starts)
    return result


def argmax_per_group(values: np.ndarray, group: np.ndarray, num_groups: int) -> np.ndarray:
    """Position of the first maximum of each group (-1 for empty groups)."""
    best = max_per_group(values, group, num_groups, empty=-np.inf)
    positions = np.arange(values.size)
    # NaN-safe first-index-of-max: positions that are not the max become +inf.
    candidates = np.where(values >= best[group], positions, values.size)
    choice = np.full(num_groups, -1, dtype=np.int64)
    if values.size:
        has, starts = _group_starts(group, num_groups)
        choice[has] = np.minimum.reduceat(candidates, starts)
    return choice


def expected_pair_values(
    succ: Successors, next_values: np.ndarray, gamma: float, bonus: np.ndarray | None = None
) -> np.ndarray:
    """Q(s, a) = Σ_{s'} p·[r + γ·V(s')] for every pair of ``succ``; ``next_values``: V per
    outcome (ignored for terminal ones), ``bonus``: an intrinsic reward per outcome."""
    r = succ.out_reward.astype(np.float64)
    if bonus is not None:
        r = r + bonus
    cont = np.where(succ.out_terminal, 0.0, next_values)
    return np.bincount(
        succ.out_pair, weights=succ.out_prob * (r + gamma * cont), minlength=succ.pair_state.size
    )


def greedy_actions(states: np.ndarray, value_fn: ValueFn, model, gamma: float) -> np.ndarray:
    """argmax_a Σ p·[r + γ·V(s')] over the available actions of each state (first among
    ties); -1 for states without actions (terminal)."""
    states = np.asarray(states, dtype=np.int64)
    succ = model.successors(states)
    if succ.pair_action.size == 0:  # terminal states only
        return np.full(states.size, -1, dtype=np.int64)
    uniq, inv = np.unique(succ.out_next, return_inverse=True)
    q = expected_pair_values(succ, value_fn(uniq)[inv], gamma)
    best = argmax_per_group(q, succ.pair_state, states.size)
    return np.where(best >= 0, succ.pair_action[np.maximum(best, 0)], -1)
