"""The reference TD targets (spec §3), batched through ``model.successors``, V once per batch
on the unique states; a terminal successor contributes its reward only (V(terminal) = 0),
and reaching the step limit T is not termination.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable
from typing import NamedTuple

import numpy as np

from ..envs.bellman import ValueFn, expected_pair_values, max_per_group
from ..envs.model import Successors

#: Optional intrinsic reward of transitions (s, a, s') (ICM/RND, spec §4); arrays in, array out.
BonusFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def _outcome_bonus(bonus_fn: BonusFn | None, states: np.ndarray, succ: Successors) -> np.ndarray | None:
    if bonus_fn is None:
        return None
    s = states[succ.pair_state[succ.out_pair]]
    return np.asarray(bonus_fn(s, succ.pair_action[succ.out_pair], succ.out_next), dtype=np.float64)


@dataclasses.dataclass
class CacheStats:
    """Usage of the DP value cache as a memoizing recursion on (state, depth) would count it."""

    hits: int = 0
    misses: int = 0

    @property
    def hit_rate(self) -> float:
        total = self.hits + self.misses
        return self.hits / total if total else 0.0

    def as_dict(self) -> dict[str, float]:
        return {"hits": self.hits, "misses": self.misses, "hit_rate": self.hit_rate}


def dp_targets(
    states: np.ndarray,
    value_fn: ValueFn,
    model,
    gamma: float,
    n: int,
    *,
    bonus_fn: BonusFn | None = None,
    stats: CacheStats | None = None,
    extrinsic: bool = True,
) -> np.ndarray:
    """Exact n-step expected target (thesis Alg. 3 with the spec's **fix** R + γ·V):
    DP(s, k) = max_a Σ_{s'} T(s,a)(s')·[r + γ·DP(s', k−1)], DP(s', 0) = V(s'), terminal s'
    contributing r (``extrinsic=False``: r is the bonus alone). Level by level: one
    ``successors`` call per depth on its unique states, V once on the unique leaves, then the
    backup; each (state, depth) is computed once."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    states = np.asarray(states, dtype=np.int64)
    frontier, root_inv = np.unique(states, return_inverse=True)
    lookups, misses = states.size, frontier.size
    levels: list[tuple[np.ndarray, Successors, np.ndarray, np.ndarray | None]] = []
    for _ in range(n):
        succ = model.successors(frontier)
        if not extrinsic:
            succ = succ._replace(out_reward=np.zeros(succ.out_reward.size))
        live = ~succ.out_terminal
        nxt, child_inv = np.unique(succ.out_next[live], return_inverse=True)
        inv = np.zeros(succ.out_next.size, dtype=np.int64)
        inv[live] = child_inv
        levels.append((frontier, succ, inv, _outcome_bonus(bonus_fn, frontier, succ)))
        lookups += int(live.sum())
        misses += nxt.size
        frontier = nxt
    values = value_fn(frontier)  # V_θ' at the depth-n leaves, one forward pass
    for parents, succ, inv, bonus in reversed(levels):
        q = expected_pair_values(succ, values[inv] if values.size else np.zeros(inv.size), gamma, bonus)
        values = max_per_group(q, succ.pair_state, parents.size)
    if stats is not None:
        stats.hits += lookups - misses
        stats.misses += misses
    return values[root_inv]


# -- the matrix agent's paths (spec §3.6, thesis Alg. 4) -----------------------------------


class Paths(NamedTuple):
    """All paths of length ≤ n of a batch of roots, by root (CSR ``ptr``): R̂ (``ret``), C
    (``coef``, 0 after a terminal), the leaf; with ``steps`` also each step's transition and
    reward weight (−1 / 0 after a terminal), for a bonus computed at learning time."""

    ptr: np.ndarray  # int64 [B+1]
    ret: np.ndarray  # float64 [P]
    coef: np.ndarray  # float64 [P]
    leaf: np.ndarray  # int64 [P]
    step_state: np.ndarray | None = None  # int64 [P, n]
    step_action: np.ndarray | None = None  # int64 [P, n]
    step_next: np.ndarray | None = None  # int64 [P, n]
    step_weight: np.ndarray | None = None  # float64 [P, n]

    @property
    def root(self) -> np.ndarray:
        """Position in the batch of every path's root state."""
        return np.repeat(np.arange(self.ptr.size - 1, dtype=np.int64), np.diff(self.ptr))


def enumerate_paths(
    states: np.ndarray,
    model,
    gamma: float,
    n: int,
    *,
    weighted: bool = True,
    steps: bool = False,
    prune: bool = False,
) -> Paths:
    """Every path of ``n`` decisions from each of ``states`` (ending early in a terminal):
    R̂ = Σ_k γ^k·(Π_{j≤k} p_j)·r_k and C = γ^n·Π_j p_j, or with ``weighted=False`` Σ_k γ^k·r_k
    and γ^n (C = 0 after a terminal); a root's paths do not depend on the batch. ``prune``
    keeps only paths that can be the max for any V (per root and end state, with the same
    probability if weighted, the largest R̂; one terminal-ended path), near the DP tree's size."""
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    if prune and steps:
        raise ValueError("prune=True drops paths whose per-step transitions steps=True asks for")
    states = np.asarray(states, dtype=np.int64)
    root = np.flatnonzero(~np.asarray(model.is_terminal(states), dtype=bool))  # terminal: no paths
    end = states[root]
    prob = np.ones(root.size)
    ret = np.zeros(root.size)
    step_cols: list[list[np.ndarray]] = [[], [], [], []]  # per-step state, action, next, weight
    done: list[tuple[np.ndarray, ...]] = []  # paths ended in a terminal: (root, ret, leaf, *steps)
    num_states = int(getattr(model, "num_states", 0)) or int(end.max(initial=0)) + 1
    for k in range(n):
        succ = model.successors(end)
        parent = succ.pair_state[succ.out_pair]
        p = prob[parent] * succ.out_prob
        weight = gamma**k * (p if weighted else np.ones(p.size))
        if steps:
            step_cols = [[col[parent] for col in cols] for cols in step_cols]
            step_cols[0].append(end[parent])
            step_cols[1].append(succ.pair_action[succ.out_pair].astype(np.int64))
            step_cols[2].append(succ.out_next.astype(np.int64))
            step_cols[3].append(weight)
        root, ret, prob = root[parent], ret[parent] + weight * succ.out_reward, p
        end = succ.out_next.astype(np.int64)
        term = succ.out_terminal
        if term.any():
            cols = [np.stack(c, axis=1)[term] for c in step_cols] if steps else []
            done.append((root[term], ret[term], end[term], *cols))
            live = ~term
            root, ret, prob, end = root[live], ret[live], prob[live], end[live]
            step_cols = [[col[live] for col in cols] for cols in step_cols]
        if prune and root.size:
            keep = _best_per_key(root * num_states + end, ret, prob if weighted else None)
            root, ret, prob, end = root[keep], ret[keep], prob[keep], end[keep]
    coef = gamma**n * (prob if weighted else np.ones(prob.size))
    parts = [(root, ret, coef, end)] + [(r, v, np.zeros(r.size), lf) for r, v, lf, *_ in done]
    all_root, all_ret, all_coef, all_leaf = (np.concatenate(c) for c in zip(*parts))
    if prune and done:  # one terminal-ended path per root
        ended = all_coef == 0.0
        best = np.flatnonzero(ended)[_best_per_key(all_root[ended], all_ret[ended])]
        keep = np.concatenate([np.flatnonzero(~ended), best])
        all_root, all_ret, all_coef, all_leaf = all_root[keep], all_ret[keep], all_coef[keep], all_leaf[keep]
    order = np.argsort(all_root, kind="stable")
    ptr = np.concatenate([[0], np.cumsum(np.bincount(all_root, minlength=states.size))]).astype(np.int64)
    paths = Paths(ptr, all_ret[order], all_coef[order], all_leaf[order])
    if not steps:
        return paths
    stacked = []
    for c, cols in enumerate(step_cols):  # ended paths padded with −1 (transitions), 0 (weights)
        ended = [_pad(d[3 + c], n, 0.0 if c == 3 else -1) for d in done]
        stacked.append(np.concatenate([np.stack(cols, axis=1), *ended])[order])
    return Paths(*paths[:4], *stacked)


def _pad(columns: np.ndarray, n: int, fill: float) -> np.ndarray:
    """Per-step columns of paths that ended after k < n steps, padded to n."""
    out = np.full((columns.shape[0], n), fill, dtype=columns.dtype)
    out[:, : columns.shape[1]] = columns
    return out


def _best_per_key(key: np.ndarray, ret: np.ndarray, prob: np.ndarray | None = None) -> np.ndarray:
    """Indices of the first largest ``ret`` per distinct ``key`` (and exact ``prob``), in order."""
    order = np.lexsort((-ret, key) if prob is None else (-ret, prob, key))
    k = key[order]
    first = np.empty(order.size, dtype=bool)
    first[:1] = True
    first[1:] = k[1:] != k[:-1]
    if prob is not None:
        p = prob[order]
        first[1:] |= p[1:] != p[:-1]
    return np.sort(order[first])


def path_bonus(paths: Paths, bonus_fn: BonusFn) -> np.ndarray:
    """Σ_k w_k·bonus(s_k, a_k, s_{k+1}) per path, the bonus once per distinct transition."""
    assert paths.step_state is not None, "paths enumerated without steps"
    valid = paths.step_state >= 0
    s, a, s2 = paths.step_state[valid], paths.step_action[valid], paths.step_next[valid]
    key = np.stack([s, a, s2], axis=1)
    uniq, inv = np.unique(key, axis=0, return_inverse=True)
    bonus = np.zeros(paths.step_state.shape)
    if uniq.size:
        values = np.asarray(bonus_fn(uniq[:, 0], uniq[:, 1], uniq[:, 2]), dtype=np.float64)
        bonus[valid] = values[inv.reshape(-1)]
    return (paths.step_weight * bonus).sum(axis=1)


def matrix_targets(paths: Paths, value_fn: ValueFn, *, bonus: np.ndarray | None = None) -> np.ndarray:
    """y = max_i (R̂_i + C_i·V_θ'(S_i)) per root (spec §3.6), ``bonus`` added to R̂ per path; a
    root without paths (a terminal state) gets 0."""
    ret = paths.ret if bonus is None else paths.ret + bonus
    live = paths.coef > 0
    values = np.zeros(ret.size)
    if live.any():
        uniq, inv = np.unique(paths.leaf[live], return_inverse=True)
        values[live] = value_fn(uniq)[inv]
    return max_per_group(ret + paths.coef * values, paths.root, paths.ptr.size - 1)


def sample_targets(
    rewards: np.ndarray,
    next_states: np.ndarray,
    done: np.ndarray,
    value_fn: ValueFn,
    discount: float | np.ndarray,
) -> np.ndarray:
    """DBQL_S target y = r + γ^k·V(s') with V := 0 after termination (spec §3 **fix**: the
    thesis's Alg. 1 line 17 subtracts V_θ(s), the TD error); ``discount``: γ, or γ^k per sample."""
    next_states = np.asarray(next_states, dtype=np.int64)
    live = ~np.asarray(done, dtype=bool)
    v = np.zeros(next_states.size, dtype=np.float64)
    if live.any():
        uniq, inv = np.unique(next_states[live], return_inverse=True)
        v[live] = value_fn(uniq)[inv]
    return np.asarray(rewards, dtype=np.float64) + discount * v


def dqn_targets(
    rewards: np.ndarray,
    next_states: np.ndarray,
    done: np.ndarray,
    q_fn: Callable[[np.ndarray], np.ndarray],
    model,
    gamma: float,
    *,
    masked: bool = True,
) -> np.ndarray:
    """DQN target y = r + γ·max_{a' available in s'} Q_θ'(s', a'), r after termination;
    ``masked=False``: the max over all actions."""
    next_states = np.asarray(next_states, dtype=np.int64)
    q = q_fn(next_states)
    if masked:
        q = np.where(model.masks(next_states), q, -np.inf)
    best = q.max(axis=1, initial=-np.inf)
    live = ~np.asarray(done, dtype=bool) & (best > -np.inf)  # no available action: as terminal
    return np.asarray(rewards, dtype=np.float64) + gamma * np.where(live, best, 0.0)
