"""On-the-fly backend for models too large to enumerate: the decision MDP explored through
the momba engine as needed, with the interface of :class:`CompiledModel` that the env and
the agents use. States get indices as they are discovered and are expanded once."""

from __future__ import annotations

import numpy as np

from .compile import ModelBuilder
from .model import CompiledModel, Successors
from .semantics import MombaSemantics


class LazyModel:
    """Duck-typed :class:`CompiledModel` that expands states on first use."""

    backend = "onthefly"

    def __init__(self, sem: MombaSemantics) -> None:
        self._b = ModelBuilder(sem)
        init, probs = self._b.initial()
        self.init_states = np.asarray(init, dtype=np.int64)
        self.init_probs = np.asarray(probs, dtype=np.float64)
        self._init_cum = np.cumsum(self.init_probs)
        self._init_cum[-1] = 1.0
        self._expanded: dict[int, dict[int, tuple[np.ndarray, np.ndarray]]] = {}
        self.num_actions = sem.num_actions
        self.feature_names = list(sem.feature_names)
        self.action_names = list(sem.action_names)
        self.feature_low = np.asarray(sem.feature_low, dtype=np.float32)
        self.feature_high = np.asarray(sem.feature_high, dtype=np.float32)
        r = sem.semantics.rewards
        self._rewards = (r.goal, r.bad, r.step)
        self.meta: dict = {}

    @property
    def num_features(self) -> int:
        return len(self.feature_names)

    @property
    def num_states(self) -> int:
        """Decision states discovered so far."""
        return len(self._b.raw)

    def _pairs(self, s: int) -> dict[int, tuple[np.ndarray, np.ndarray]]:
        """action → (next states, probabilities) of state ``s``, expanded on first use."""
        pairs = self._expanded.get(s)
        if pairs is None:
            pairs = self._expanded[s] = {
                a: (np.asarray(nxt, dtype=np.int64), np.asarray(p, dtype=np.float64))
                for a, nxt, p in self._b.expand(s)
            }
        return pairs

    def _reward(self, s: int) -> float:
        goal, bad, step = self._rewards
        return goal if self._b.goal[s] else bad if self._b.terminal[s] else step

    def observe(self, states: np.ndarray) -> np.ndarray:
        return np.asarray([self._b.features[s] for s in np.atleast_1d(states)], dtype=np.float32)

    def masks(self, states: np.ndarray) -> np.ndarray:
        mask = np.zeros((np.size(states), self.num_actions), dtype=bool)
        for i, s in enumerate(np.atleast_1d(states)):
            mask[i, list(self._pairs(int(s)))] = True
        return mask

    def is_terminal(self, states: np.ndarray) -> np.ndarray:
        return np.asarray([self._b.terminal[s] for s in np.atleast_1d(states)], dtype=bool)

    def is_goal(self, states: np.ndarray) -> np.ndarray:
        return np.asarray([self._b.goal[s] for s in np.atleast_1d(states)], dtype=bool)

    sample_initial = CompiledModel.sample_initial  # on init_states and _init_cum, as there

    def step(
        self, states: np.ndarray, actions: np.ndarray, rng: np.random.Generator
    ) -> tuple[np.ndarray, np.ndarray]:
        states, actions = np.atleast_1d(states), np.atleast_1d(actions)
        u = rng.random(states.shape[0])
        nxt = np.empty(states.shape[0], dtype=np.int64)
        for i, (s, a) in enumerate(zip(states, actions)):
            pair = self._pairs(int(s)).get(int(a))
            if pair is None:
                raise ValueError("step() called with an unavailable action")
            succ, prob = pair
            nxt[i] = succ[min(int(np.searchsorted(np.cumsum(prob), u[i], side="right")), len(succ) - 1)]
        return nxt, np.asarray([self._reward(int(n)) for n in nxt], dtype=np.float32)

    def successors(self, states: np.ndarray) -> Successors:
        pairs = [
            (i, a, *out)
            for i, s in enumerate(np.atleast_1d(states))
            for a, out in self._pairs(int(s)).items()
        ]
        out_next = np.concatenate([p[2] for p in pairs] or [np.zeros(0, np.int64)])
        return Successors(
            pair_state=np.asarray([p[0] for p in pairs], dtype=np.int64),
            pair_action=np.asarray([p[1] for p in pairs], dtype=np.int64),
            out_pair=np.repeat(np.arange(len(pairs), dtype=np.int64), [p[2].size for p in pairs]),
            out_next=out_next,
            out_prob=np.concatenate([p[3] for p in pairs] or [np.zeros(0)]),
            out_reward=np.asarray([self._reward(int(n)) for n in out_next], dtype=np.float32),
            out_terminal=self.is_terminal(out_next),
        )

    def transitions(self, state: int) -> dict[int, list[tuple[int, float, float, bool]]]:
        return {
            a: [
                (int(n), float(p), self._reward(int(n)), bool(self._b.terminal[n]))
                for n, p in zip(succ, prob)
            ]
            for a, (succ, prob) in self._pairs(int(state)).items()
        }
