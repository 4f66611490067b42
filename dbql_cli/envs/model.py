"""The explicit decision MDP as arrays (spec §2 "Compiled explicit MDP"): states are
indices, each state's available actions a CSR slice of *pairs*, each pair's outcomes a CSR
slice of (next state, probability, reward); and the semantics options that define it."""

from __future__ import annotations

import dataclasses
import enum
import functools
from bisect import bisect_right
from typing import Any, NamedTuple

import numpy as np

from ..errors import DbqlError


class StateLimitExceeded(DbqlError):
    """The model has more decision states than the configured limit."""


class ActionMode(enum.StrEnum):
    EDGE = "edge"  # one action per edge of the controlled automaton (MoGym default)
    LABEL = "label"  # one action per action label of the controlled automaton


class ObservationMode(enum.StrEnum):
    GLOBAL = "global"  # non-transient global variables (MoGym GLOBAL_ONLY)
    LOCAL = "local"  # + the controlled automaton's local variables
    ALL = "all"  # + every automaton's local variables (MoGym OMNISCIENT)


@dataclasses.dataclass(frozen=True)
class Rewards:
    goal: float = 100.0
    bad: float = -20.0
    step: float = 0.0


@dataclasses.dataclass(frozen=True)
class Semantics:
    """Options that change the decision MDP (part of the compile-cache key)."""

    actions: ActionMode = ActionMode.EDGE
    observations: ObservationMode = ObservationMode.GLOBAL
    rewards: Rewards = Rewards()

    def key(self) -> dict[str, Any]:
        return {
            "actions": self.actions.value,
            "observations": self.observations.value,
            "rewards": dataclasses.asdict(self.rewards),
        }


class Successors(NamedTuple):
    """Outcomes of every available action of a batch of states: pair ``i`` is action
    ``pair_action[i]`` of batch position ``pair_state[i]``; outcome ``j`` belongs to pair
    ``out_pair[j]`` and leads to ``out_next[j]``."""

    pair_state: np.ndarray
    pair_action: np.ndarray
    out_pair: np.ndarray
    out_next: np.ndarray
    out_prob: np.ndarray
    out_reward: np.ndarray
    out_terminal: np.ndarray


@dataclasses.dataclass
class CompiledModel:
    """A decision MDP enumerated into NumPy arrays."""

    features: np.ndarray  # float32 [S, F]
    terminal: np.ndarray  # bool [S]
    goal: np.ndarray  # bool [S]
    entry_reward: np.ndarray  # float32 [S]: reward for entering the state
    state_ptr: np.ndarray  # int64 [S+1]: pairs of state s are state_ptr[s]:state_ptr[s+1]
    pair_action: np.ndarray  # int32 [P]
    pair_ptr: np.ndarray  # int64 [P+1]: outcomes of pair p are pair_ptr[p]:pair_ptr[p+1]
    out_next: np.ndarray  # int32 [O]
    out_prob: np.ndarray  # float64 [O]
    init_states: np.ndarray  # int32 [I]
    init_probs: np.ndarray  # float64 [I]
    feature_low: np.ndarray  # float32 [F]
    feature_high: np.ndarray  # float32 [F]
    num_actions: int
    feature_names: list[str]
    action_names: list[str]
    meta: dict[str, Any] = dataclasses.field(default_factory=dict)

    def __post_init__(self) -> None:
        self.num_states, self.num_features = self.features.shape
        self.num_pairs, self.num_outcomes = self.pair_action.shape[0], self.out_next.shape[0]
        S, A = self.num_states, self.num_actions
        pair_state = np.repeat(np.arange(S, dtype=np.int32), np.diff(self.state_ptr))
        self.pair_state = pair_state
        self.out_pair = np.repeat(np.arange(self.num_pairs, dtype=np.int64), np.diff(self.pair_ptr))
        self.out_reward = self.entry_reward[self.out_next]
        # Dense (state, action) → pair lookup for O(1) stepping; -1 = not available.
        self.pair_index = np.full((S, A), -1, dtype=np.int32)
        self.pair_index[pair_state, self.pair_action] = np.arange(self.num_pairs, dtype=np.int32)
        self.action_mask = self.pair_index >= 0
        # Sampling an outcome of pair p with u ∈ [0, 1): searchsorted(p + u) in this array.
        within = np.cumsum(self.out_prob) - np.repeat(
            np.concatenate([[0.0], np.cumsum(self.out_prob)])[self.pair_ptr[:-1]], np.diff(self.pair_ptr)
        )
        self._cum = self.out_pair.astype(np.float64) + np.minimum(within, 1.0)
        if self.num_outcomes:
            self._cum[self.pair_ptr[1:] - 1] = np.arange(self.num_pairs) + 1.0  # exact ends
        self._init_cum = np.cumsum(self.init_probs)
        self._init_cum[-1] = 1.0

    backend = "compiled"

    def observe(self, states: np.ndarray) -> np.ndarray:
        return self.features[states]

    def masks(self, states: np.ndarray) -> np.ndarray:
        return self.action_mask[states]

    def is_terminal(self, states: np.ndarray) -> np.ndarray:
        return self.terminal[states]

    def is_goal(self, states: np.ndarray) -> np.ndarray:
        return self.goal[states]

    @property
    def outcome_cum(self) -> np.ndarray:
        """float64 [O]: outcome j of pair p is sampled for p + u ∈ [cum[j-1], cum[j])."""
        return self._cum

    def sample_initial(self, rng: np.random.Generator, size: int | None = None) -> np.ndarray:
        u = rng.random(size if size is not None else 1)
        return self.init_states[np.searchsorted(self._init_cum, u, side="right")]

    def sample_pairs(self, pairs: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Sample one outcome index for each pair (vectorized)."""
        u = rng.random(pairs.shape[0])
        idx = np.searchsorted(self._cum, pairs + u, side="right")
        return np.minimum(idx, self.pair_ptr[pairs + 1] - 1)

    def step(
        self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        """Next states and rewards for available (state, action) pairs."""
        pairs = self.pair_index[states, actions]
        if np.any(pairs < 0):
            raise ValueError("step() called with an unavailable action")
        out = self.sample_pairs(pairs, rng)
        return self.out_next[out], self.out_reward[out]

    # One state at a time (the Gymnasium env): the same results and random draws as the
    # batched methods (``rng.random()`` is ``rng.random(1)[0]``), on Python lists.

    @functools.cached_property
    def scalar(self) -> ScalarTables:
        return ScalarTables(self)

    def sample_initial_one(self, rng: np.random.Generator) -> int:
        """``int(sample_initial(rng, 1)[0])``."""
        t = self.scalar
        return t.init_states[bisect_right(t.init_cum, rng.random())]

    def step_one(self, state: int, action: int, rng: np.random.Generator) -> tuple[int, float]:
        """(next state, reward) of one available (state, action) pair; as :meth:`step`."""
        p = int(self.pair_index[state, action])
        if p < 0:
            raise ValueError("step() called with an unavailable action")
        t = self.scalar
        u = rng.random()
        lo, hi = t.pair_ptr[p], t.pair_ptr[p + 1]
        # searchsorted(_cum, p + u, side="right") restricted to the pair's own slice:
        # entries before it are <= p and its last entry is exactly p + 1.
        o = lo if hi - lo == 1 else min(bisect_right(t.cum, p + u, lo, hi), hi - 1)
        return t.out_next[o], t.out_reward[o]

    def successors(self, states: np.ndarray) -> Successors:
        """All outcomes of all available actions of ``states`` (one batched gather)."""
        states = np.asarray(states, dtype=np.int64)
        starts, ends = self.state_ptr[states], self.state_ptr[states + 1]
        counts = ends - starts
        pair_state = np.repeat(np.arange(states.shape[0], dtype=np.int64), counts)
        pairs = concat_ranges(starts, counts)
        o_starts = self.pair_ptr[pairs]
        o_counts = self.pair_ptr[pairs + 1] - o_starts  # not np.diff of all P + 1 pointers
        out_pair = np.repeat(np.arange(pairs.shape[0], dtype=np.int64), o_counts)
        outs = concat_ranges(o_starts, o_counts)
        nxt = self.out_next[outs]
        return Successors(
            pair_state=pair_state,
            pair_action=self.pair_action[pairs],
            out_pair=out_pair,
            out_next=nxt,
            out_prob=self.out_prob[outs],
            out_reward=self.out_reward[outs],
            out_terminal=self.terminal[nxt],
        )

    def transitions(self, state: int) -> dict[int, list[tuple[int, float, float, bool]]]:
        """T(s) as a dict: action → [(next state, probability, reward, terminal)]."""
        t, state = self.scalar, int(state)
        outcomes, ptr, action = t.outcomes, t.pair_ptr, t.pair_action
        return {
            action[p]: outcomes[ptr[p] : ptr[p + 1]]
            for p in range(t.state_ptr[state], t.state_ptr[state + 1])
        }

    def arrays(self) -> dict[str, np.ndarray]:
        return {name: getattr(self, name) for name in ARRAY_FIELDS}

    def info(self) -> dict[str, Any]:
        return {
            "decision_states": self.num_states,
            "actions": self.num_actions,
            "features": self.num_features,
            "terminal_states": int(self.terminal.sum()),
            "goal_states": int(self.goal.sum()),
            "state_action_pairs": self.num_pairs,
            "outcomes": self.num_outcomes,
            "initial_states": int(self.init_states.shape[0]),
        }


#: The arrays that define a model (what the compile cache stores); the rest is derived.
ARRAY_FIELDS = tuple(f.name for f in dataclasses.fields(CompiledModel) if f.type == "np.ndarray")


class ScalarTables:
    """Python-list views of a model's arrays for per-element lookups (built once)."""

    NAMES = "state_ptr pair_ptr pair_action out_next out_reward terminal goal init_states".split()

    def __init__(self, m: CompiledModel) -> None:
        self._m = m
        for name in self.NAMES:
            setattr(self, name, getattr(m, name).tolist())
        self.cum: list[float] = m._cum.tolist()
        self.init_cum: list[float] = m._init_cum.tolist()

    @functools.cached_property
    def outcomes(self) -> list[tuple[int, float, float, bool]]:
        """T(s) entries (next state, probability, reward, terminal) per outcome: T(s) is then
        a few list slices."""
        m = self._m
        return list(zip(self.out_next, m.out_prob.tolist(), self.out_reward, m.terminal[m.out_next].tolist()))


def concat_ranges(starts: np.ndarray, counts: np.ndarray) -> np.ndarray:
    """Concatenation of ``arange(s, s + c)`` for each (s, c), without a Python loop."""
    total = int(counts.sum())
    if total == 0:
        return np.zeros(0, dtype=np.int64)
    # The exclusive prefix sum as cumsum - counts: no [0, ...] concatenation per batch.
    offsets = np.repeat(starts - (np.cumsum(counts) - counts), counts)
    return np.arange(total, dtype=np.int64) + offsets
