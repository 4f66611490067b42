"""Double DQN (van Hasselt et al. 2016): DQN whose target picks the next action with the
online network and scores it with the target network,

    y = r + γ · Q_θ'(s', argmax_{a' ∈ A(s')} Q_θ(s', a'))      (y = r if s' is terminal),

which removes the max operator's overestimation. Everything else — acting, buffer, loss,
``agent.mask`` (``false``: the argmax over all actions, as MoGym's DQN) — is :class:`DQN`'s.
The target uses only the learner's ``outputs``, so it runs under both implementations.
"""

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
