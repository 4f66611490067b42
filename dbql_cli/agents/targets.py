"""TD targets as pure functions of (states, value function, model) (spec §3).

Every function works on a whole batch at once through ``model.successors(states)`` (a
CSR gather) and NumPy reductions; there is no Python loop over states. Values of states
come from a ``value_fn: int array of states -> float array`` (a target network V_θ'
wrapped by :func:`value_function`), evaluated once per batch on the unique states only.

Conventions (spec §3): a terminal successor contributes its reward only (V(terminal) = 0);
reaching the step limit T is not termination.
"""

from __future__ import annotations

import dataclasses as d
from collections.abc import Callable

import numpy as np
import torch

from ..envs.model import CompiledModel, Successors
from .networks import numpy_forward

ValueFn = Callable[[np.ndarray], np.ndarray]
#: Optional intrinsic reward of transitions (s, a, s') (ICM/RND, spec §4); arrays in, array out.
BonusFn = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]


def value_function(net: torch.nn.Module, model) -> ValueFn:
    """V(s) of a value network on state indices (features are a row lookup; no grad)."""

    dtype = next(net.parameters()).dtype  # float32; float64 in exactness tests

    def value(states: np.ndarray) -> np.ndarray:
        if states.size == 0:
            return np.zeros(0, dtype=np.float64)
        with torch.no_grad():
            x = torch.from_numpy(np.ascontiguousarray(model.observe(states), dtype=np.float32)).to(dtype)
            return net(x).squeeze(-1).double().numpy()

    return value


def numpy_value_function(net: torch.nn.Module, model) -> ValueFn:
    """Like :func:`value_function`, through :func:`~.networks.numpy_forward` (for acting)."""
    forward = numpy_forward(net)

    def value(states: np.ndarray) -> np.ndarray:
        return forward(np.ascontiguousarray(model.observe(states), dtype=np.float32))[:, 0].astype(np.float64)

    return value


# -- reductions over the CSR groups of Successors --------------------------------------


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
    succ: Successors,
    next_values: np.ndarray,
    gamma: float,
    bonus: np.ndarray | None = None,
) -> np.ndarray:
    """Q(s, a) = Σ_{s'} p·[r + γ·V(s')] for every pair of ``succ``; ``next_values`` is V
    per outcome (ignored for terminal outcomes), ``bonus`` an intrinsic reward per outcome."""
    r = succ.out_reward.astype(np.float64)
    if bonus is not None:
        r = r + bonus
    cont = np.where(succ.out_terminal, 0.0, next_values)
    return np.bincount(
        succ.out_pair, weights=succ.out_prob * (r + gamma * cont), minlength=succ.pair_state.size
    )


def _outcome_bonus(bonus_fn: BonusFn | None, states: np.ndarray, succ: Successors) -> np.ndarray | None:
    if bonus_fn is None:
        return None
    s = states[succ.pair_state[succ.out_pair]]
    return np.asarray(bonus_fn(s, succ.pair_action[succ.out_pair], succ.out_next), dtype=np.float64)


# -- greedy action through the transition function (thesis Eq. 2.4) ----------------------


def greedy_actions(states: np.ndarray, value_fn: ValueFn, model, gamma: float) -> np.ndarray:
    """argmax_a Σ p·[r + γ·V(s')] over the available actions of each state (first among
    ties); -1 for states without actions (terminal)."""
    states = np.asarray(states, dtype=np.int64)
    succ = model.successors(states)
    uniq, inv = np.unique(succ.out_next, return_inverse=True)
    q = expected_pair_values(succ, value_fn(uniq)[inv], gamma)
    best = argmax_per_group(q, succ.pair_state, states.size)
    return np.where(best >= 0, succ.pair_action[np.maximum(best, 0)], -1)


#: States whose CSR slices :func:`greedy_action` keeps per cache (a few hundred bytes each).
ACTING_CACHE_STATES = 200_000


def _acting_slices(state: int, model: CompiledModel) -> tuple | None:
    """(successors, terminal mask, probabilities, rewards, pair offsets, actions) of a state."""
    p0, p1 = model.state_ptr[state], model.state_ptr[state + 1]
    if p0 == p1:
        return None
    o0, o1 = model.pair_ptr[p0], model.pair_ptr[p1]
    nxt = model.out_next[o0:o1]
    return (
        nxt,
        model.terminal[nxt],
        model.out_prob[o0:o1],
        model.out_reward[o0:o1],
        model.pair_ptr[p0:p1] - o0,
        model.pair_action[p0:p1],
    )


def greedy_action(state: int, value_fn: ValueFn, model, gamma: float, cache: dict | None = None) -> int:
    """:func:`greedy_actions` of one state; on a compiled model straight from its CSR
    arrays (a state's outcomes are one contiguous slice), for the per-step acting path.
    ``cache`` (a dict owned by the caller) keeps each state's slices for the next visit."""
    if not isinstance(model, CompiledModel):
        return int(greedy_actions(np.asarray([state]), value_fn, model, gamma)[0])
    if cache is not None and state in cache:
        slices = cache[state]
    else:
        slices = _acting_slices(state, model)
        if cache is not None and len(cache) < ACTING_CACHE_STATES:
            cache[state] = slices
    if slices is None:
        return -1
    nxt, terminal, prob, reward, offsets, actions = slices
    cont = np.where(terminal, 0.0, value_fn(nxt))
    q = np.add.reduceat(prob * (reward + gamma * cont), offsets)
    return int(actions[int(np.argmax(q))])


# -- targets -----------------------------------------------------------------------------


@d.dataclass
class CacheStats:
    """Usage of the DP value cache, with the semantics of a memoizing recursion keyed by
    (state, depth): every child a computed node asks for is a lookup; a lookup of an
    already computed (state, depth) is a hit."""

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
) -> np.ndarray:
    """Exact n-step expected target (thesis Alg. 3 with the spec's **fix** R + γ·V):

        DP(s, 1) = max_a Σ_{s'} T(s,a)(s')·[r + γ·V(s')]
        DP(s, k) = max_a Σ_{s'} T(s,a)(s')·[r + γ·DP(s', k−1)],  terminal s' contributing r.

    Computed level by level instead of recursively: expand the unique non-terminal states
    of depth k−1 in one ``successors`` call (the frontier of depth k is ``np.unique`` of
    their outcomes), evaluate V once on the unique depth-n leaves, then back the values
    up with ``bincount`` (expectation) and ``maximum.reduceat`` (max over actions).
    The unique-ing is the value cache: each (state, depth) is computed once per call.
    ``n = 1`` is the 1-step DBQL target.
    """
    if n < 1:
        raise ValueError(f"n must be >= 1, got {n}")
    states = np.asarray(states, dtype=np.int64)
    frontier, root_inv = np.unique(states, return_inverse=True)
    lookups, misses = states.size, frontier.size
    levels: list[tuple[np.ndarray, Successors, np.ndarray, np.ndarray | None]] = []
    for _ in range(n):
        succ = model.successors(frontier)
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


def sample_targets(
    rewards: np.ndarray,
    next_states: np.ndarray,
    done: np.ndarray,
    value_fn: ValueFn,
    discount: float | np.ndarray,
) -> np.ndarray:
    """DBQL_S target y = r + γ^k·V(s') with V := 0 after termination (spec §3 **fix**:
    the thesis's Alg. 1 line 17 subtracts V_θ(s), which is the TD error, not the target).
    ``discount`` is γ (1-step) or γ^k per sample (n-step windows)."""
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
) -> np.ndarray:
    """DQN target y = r + γ·max_{a' available in s'} Q_θ'(s', a'), r only after termination."""
    next_states = np.asarray(next_states, dtype=np.int64)
    q = q_fn(next_states)
    mask = model.masks(next_states)
    best = np.where(mask, q, -np.inf).max(axis=1, initial=-np.inf)
    live = ~np.asarray(done, dtype=bool) & np.isfinite(best)
    return np.asarray(rewards, dtype=np.float64) + gamma * np.where(live, best, 0.0)
