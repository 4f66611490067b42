"""Double DQN (van Hasselt et al. 2016): the online network picks the next action, the target
network scores it, y = r + γ·Q_θ'(s', argmax_{a' ∈ A(s')} Q_θ(s', a')) (r if s' is terminal),
against the max's overestimation. Everything else (acting, buffer, ``agent.mask``) is DQN's."""

from __future__ import annotations

import numpy as np

from .dqn import DQN


class DoubleDQN(DQN):
    name = "ddqn"

    def target_values(self, rewards: np.ndarray, next_states: np.ndarray, done: np.ndarray) -> np.ndarray:
        next_states = np.asarray(next_states, dtype=np.int64)
        online, target = self.q_values(next_states, "online"), self.q_values(next_states, "target")
        if self.masked:
            mask = self.model.masks(next_states)
            online = np.where(mask, online, -np.inf)
            live = mask.any(axis=1)  # a state without actions has no continuation
        else:
            live = np.ones(next_states.size, dtype=bool)
        choice = online.argmax(axis=1)
        best = target[np.arange(next_states.size), choice]
        live &= ~np.asarray(done, dtype=bool)
        return np.asarray(rewards, dtype=np.float64) + self.gamma * np.where(live, best, 0.0)

    def implementations(self) -> dict[str, str]:
        return {**super().implementations(), "target": "reference"}
