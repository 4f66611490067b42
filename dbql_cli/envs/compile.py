"""Enumerate a decision MDP (MoGym semantics) into a :class:`CompiledModel`."""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from .model import CompiledModel, StateLimitExceeded
from .semantics import MombaSemantics, StateKey


class ModelBuilder:
    """Indexes decision states and records their arrays as they are expanded (for the full
    compilation and, state by state, for the on-the-fly backend)."""

    def __init__(self, sem: MombaSemantics) -> None:
        self.sem = sem
        self.index: dict[StateKey, int] = {}
        self.raw: list[Any] = []  # engine state per index (dropped once expanded)
        self.features: list[list[float]] = []
        self.terminal: list[bool] = []
        self.goal: list[bool] = []
        self.memo: dict = {}  # closures of intermediate states

    def add(self, key: StateKey, raw: Any) -> int:
        idx = self.index.get(key)
        if idx is None:
            idx = len(self.raw)
            self.index[key] = idx
            self.raw.append(raw)
            self.features.append(self.sem.features(raw))
            goal = self.sem.is_goal(raw)
            self.goal.append(goal)
            self.terminal.append(goal or self.sem.is_terminal(raw))
        return idx

    def initial(self) -> tuple[list[int], list[float]]:
        dist = self.sem.initial_distribution(self.memo)
        return [self.add(k, r) for k, _, r in dist], [p for _, p, _ in dist]

    def expand(self, idx: int) -> list[tuple[int, list[int], list[float]]]:
        """(action, next indices, probabilities) for each available action of state idx."""
        raw = self.raw[idx]
        self.raw[idx] = None
        if self.terminal[idx]:
            return []
        return [
            (action, [self.add(k, r) for k, _, r in outs], [p for _, p, _ in outs])
            for action, outs in self.sem.decision_transitions(raw, self.memo)
        ]

    def entry_rewards(self) -> np.ndarray:
        r = self.sem.semantics.rewards
        goal, terminal = np.asarray(self.goal, bool), np.asarray(self.terminal, bool)
        return np.where(goal, r.goal, np.where(terminal, r.bad, r.step)).astype(np.float32)


def compile_model(sem: MombaSemantics, *, state_limit: int | None = None) -> CompiledModel:
    """Breadth-first enumeration of all reachable decision states."""
    return compile_with_index(sem, state_limit=state_limit)[0]


def compile_with_index(
    sem: MombaSemantics, *, state_limit: int | None = None
) -> tuple[CompiledModel, dict[StateKey, int]]:
    """:func:`compile_model` plus the map from engine state keys to state indices."""
    started = time.perf_counter()
    b = ModelBuilder(sem)
    init_states, init_probs = b.initial()
    state_ptr, pair_ptr, pair_action, out_next, out_prob = [0], [0], [], [], []  # CSR, as in CompiledModel
    s = 0
    while s < len(b.raw):
        for action, nxt, prob in b.expand(s):
            pair_action.append(action)
            out_next.extend(nxt)
            out_prob.extend(prob)
            pair_ptr.append(len(out_next))
        state_ptr.append(len(pair_action))
        s += 1
        if state_limit is not None and len(b.raw) > state_limit:
            raise StateLimitExceeded(
                f"the model has more than {state_limit:,} decision states "
                "(raise env.state_limit or use env.backend=onthefly)"
            )
    model = CompiledModel(
        features=np.asarray(b.features, dtype=np.float32).reshape(len(b.raw), sem.num_features),
        terminal=np.asarray(b.terminal, dtype=bool),
        goal=np.asarray(b.goal, dtype=bool),
        entry_reward=b.entry_rewards(),
        state_ptr=np.asarray(state_ptr, dtype=np.int64),
        pair_action=np.asarray(pair_action, dtype=np.int32),
        pair_ptr=np.asarray(pair_ptr, dtype=np.int64),
        out_next=np.asarray(out_next, dtype=np.int32),
        out_prob=np.asarray(out_prob, dtype=np.float64),
        init_states=np.asarray(init_states, dtype=np.int32),
        init_probs=np.asarray(init_probs, dtype=np.float64),
        feature_low=np.asarray(sem.feature_low, dtype=np.float32),
        feature_high=np.asarray(sem.feature_high, dtype=np.float32),
        num_actions=sem.num_actions,
        feature_names=list(sem.feature_names),
        action_names=list(sem.action_names),
    )
    model.meta["compile_seconds"] = time.perf_counter() - started
    return model, b.index
