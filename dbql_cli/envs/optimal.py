"""Exact analysis of a compiled decision MDP: optimal values and policy values.

Objectives (both undiscounted, rewards on entering a state, terminal states absorbing):
``"goal"`` — goal-reaching probability (GRP); ``"return"`` — expected return
(+100 goal / −20 bad by default). A horizon H counts decisions; ``None`` is unbounded.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph
from scipy.sparse.linalg import spsolve

from .model import CompiledModel, concat_ranges

ObjectiveName = Literal["goal", "return"]


def entry_values(model: CompiledModel, objective: ObjectiveName) -> np.ndarray:
    """Reward for entering each state under the objective."""
    if objective == "goal":
        return model.goal.astype(np.float64)
    if objective == "return":
        return model.entry_reward.astype(np.float64)
    raise ValueError(f"unknown objective {objective!r}; allowed: goal, return")


def pair_values(model: CompiledModel, r: np.ndarray, v: np.ndarray) -> np.ndarray:
    """Q(s,a) for every pair: Σ p·[r(s') + V(s')], with V(s') = 0 for terminal s'."""
    cont = np.where(model.terminal, 0.0, v)
    per_out = model.out_prob * (r[model.out_next] + cont[model.out_next])
    return np.bincount(model.out_pair, weights=per_out, minlength=model.num_pairs)


def _per_state(model: CompiledModel, reduce: np.ufunc, values: np.ndarray, empty: float) -> np.ndarray:
    """``reduce`` (np.maximum, np.minimum) over each state's pairs, ``empty`` for states without;
    bellman's per-group reductions with the model's own state pointers (no bincount)."""
    out = np.full(model.num_states, empty, dtype=values.dtype)
    has = model.state_ptr[:-1] < model.state_ptr[1:]
    if values.size:
        out[has] = reduce.reduceat(values, model.state_ptr[:-1][has])
    return out


def _max_per_state(model: CompiledModel, q: np.ndarray) -> np.ndarray:
    return _per_state(model, np.maximum, q, 0.0)


def greedy_pairs(model: CompiledModel, q: np.ndarray) -> np.ndarray:
    """Index of the best pair of each state (first among ties); -1 for terminal states."""
    best = _max_per_state(model, q)[model.pair_state]
    is_best = q >= best - 1e-12 * np.maximum(1.0, np.abs(best))
    return _per_state(model, np.minimum, np.where(is_best, np.arange(model.num_pairs), model.num_pairs), -1)


def optimal_values(
    model: CompiledModel,
    objective: ObjectiveName = "goal",
    horizon: int | None = None,
    *,
    tol: float = 1e-12,
    max_iterations: int = 1_000_000,
) -> np.ndarray:
    """Optimal value of every state: H Bellman backups, or (unbounded) value iteration
    followed by policy iteration with exact sparse solves, so results are exact."""
    r = entry_values(model, objective)
    v = np.zeros(model.num_states)
    if horizon is not None:
        for _ in range(horizon):
            v = _max_per_state(model, pair_values(model, r, v))
        return v
    return optimal_pairs(model, r, tol=tol, max_iterations=max_iterations)[1]


def optimal_pairs(
    model: CompiledModel, r: np.ndarray, *, tol: float = 1e-12, max_iterations: int = 1_000_000
) -> tuple[np.ndarray, np.ndarray]:
    """(pair of every state, its exact values) of an optimal stationary policy for the
    unbounded objective with entry rewards ``r``: value iteration, then policy iteration from
    the greedy policy (which may pick a value-maximizing action that loops forever; switching
    while a strictly better one exists removes such loops and ends at a Bellman fixpoint)."""
    v = np.zeros(model.num_states)
    for _ in range(max_iterations):
        new = _max_per_state(model, pair_values(model, r, v))
        delta = np.max(np.abs(new - v)) if new.size else 0.0
        v = new
        if delta < 1e-9:
            break
    pairs = greedy_pairs(model, pair_values(model, r, v))
    for _ in range(1000):
        v = chain_values(model, *chain_of_pairs(model, pairs), r, None)
        q = pair_values(model, r, v)
        best = _max_per_state(model, q)
        current = np.where(pairs >= 0, q[np.maximum(pairs, 0)], 0.0)
        improve = best > current + tol * np.maximum(1.0, np.abs(best))
        if not improve.any():
            break
        pairs = np.where(improve, greedy_pairs(model, q), pairs)
    return pairs, v


def policy_pairs(model: CompiledModel, actions: np.ndarray) -> np.ndarray:
    """Pair index of a deterministic policy given as one action per state (-1 = none)."""
    actions = np.asarray(actions)
    pairs = np.where(actions >= 0, model.pair_index[np.arange(model.num_states), np.maximum(actions, 0)], -1)
    bad = (pairs < 0) & ~model.terminal
    if bad.any():
        raise ValueError(f"policy picks an unavailable action in {int(bad.sum())} non-terminal states")
    return np.where(model.terminal, -1, pairs)


def policy_values(
    model: CompiledModel, actions: np.ndarray, objective: ObjectiveName = "goal", horizon: int | None = None
) -> np.ndarray:
    """Exact value of every state under a deterministic policy (one action per state)."""
    rows, cols, probs = chain_of_pairs(model, policy_pairs(model, actions))
    return chain_values(model, rows, cols, probs, entry_values(model, objective), horizon)


def chain_of_pairs(model: CompiledModel, pairs: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The Markov chain of one pair per state (-1: none): its transitions rows → cols, probabilities."""
    active = np.flatnonzero(pairs >= 0)
    counts = np.diff(model.pair_ptr)[pairs[active]]
    outs = concat_ranges(model.pair_ptr[pairs[active]], counts)
    return np.repeat(active, counts), model.out_next[outs].astype(np.int64), model.out_prob[outs]


def reaching(num_states: int, rows: np.ndarray, cols: np.ndarray, targets: np.ndarray) -> np.ndarray:
    """Which states reach one of ``targets`` along the edges rows → cols (or are one):
    a breadth-first search from a super-source over the reversed edges."""
    source = num_states
    rev = sp.csr_matrix(
        (
            np.ones(rows.size + targets.size),
            (np.concatenate([cols, np.full(targets.size, source)]), np.concatenate([rows, targets])),
        ),
        shape=(num_states + 1, num_states + 1),
    )
    found = np.zeros(num_states + 1, dtype=bool)
    found[csgraph.breadth_first_order(rev, source, directed=True, return_predecessors=False)] = True
    return found[:num_states]


def chain_values(
    model: CompiledModel,
    rows: np.ndarray,
    cols: np.ndarray,
    probs: np.ndarray,
    r: np.ndarray,
    horizon: int | None,
) -> np.ndarray:
    """Exact value of every state of a policy's Markov chain, given as transitions ``rows →
    cols`` with ``probs`` (a deterministic policy's outcomes, or a stochastic one's weighted
    ones); ``r`` is the reward of entering a state, terminal states end the chain.
    Bounded: ``horizon`` steps; unbounded: a sparse solve after a graph pre-pass."""
    S = model.num_states
    b = np.bincount(rows, weights=probs * r[cols], minlength=S)
    cont = ~model.terminal[cols]
    a = sp.csr_matrix((probs[cont], (rows[cont], cols[cont])), shape=(S, S))
    if horizon is not None:
        v = np.zeros(S)
        for _ in range(horizon):
            v = b + a @ v
        return v
    # Only states that can reach a rewarding step have a non-zero value; on them I − A is
    # non-singular (every such state leaks to termination).
    live = np.flatnonzero(reaching(S, rows, cols, np.flatnonzero(b != 0)))
    v = np.zeros(S)
    if live.size:
        sub = a[live][:, live]
        v[live] = spsolve((sp.identity(live.size, format="csc") - sub).tocsc(), b[live])
    return v


def initial_value(model: CompiledModel, values: np.ndarray) -> float:
    """Value of the episode start (initial distribution over decision states)."""
    return float(np.dot(model.init_probs, values[model.init_states]))


def optimal_value(
    model: CompiledModel, objective: ObjectiveName = "goal", horizon: int | None = None
) -> float:
    return initial_value(model, optimal_values(model, objective, horizon))
