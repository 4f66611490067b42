"""DQN (spec §3 agent 1): the baseline.

Q_θ(s, ·) over all actions; action selection and the target mask out unavailable actions:

    y = r + γ · max_{a' ∈ A(s')} Q_θ'(s', a')      (y = r if s' is terminal)
    loss = (y − Q_θ(s, a))²

With ``agent.mask=false`` (MoGym's DQN, docs/baselines.md) every max, and ε-greedy's
random draw, runs over all |A| actions; an unavailable action is a decision with reward
``env.invalid_action_reward`` that leaves the state unchanged (the training loop's
``Stepper``), so it enters the replay buffer as (s, a, r_invalid, s, not done).
"""

from __future__ import annotations

import numpy as np
import torch

from ..config import BY_HAND
from . import compiled
from .base import Agent, Regression
from .buffers import ReplayBuffer
from .networks import numpy_forward
from .targets import dqn_targets


class DQN(Agent):
    name = "dqn"
    kind = "q"

    def make_buffer(self) -> ReplayBuffer:
        fields = {
            "state": np.int64,
            "action": np.int64,
            "reward": np.float32,
            "next_state": np.int64,
            "done": np.bool_,
        }
        return ReplayBuffer(self.cfg.buffer_capacity, fields)

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.masked = bool(getattr(self.cfg, "mask", True))
        # The checkpoint's network entry says how to act with it (agents/policy.py).
        self.spec = {**self.spec, "masked": self.masked}
        self.q_acting = self.online_forward  # Q_θ(s, ·), one state at a time
        self._q_target = numpy_forward(self.target) if self.backprop in BY_HAND else None
        # train.backprop=numba on a compiled model: the target as one kernel (compiled.q_targets)
        self._compiled_target = None
        if self._features is not None:
            self._compiled_target = compiled.plain_mlp(self.target, outputs=None)
        if self._compiled_target is not None:  # compile or load it now
            self._compiled_q_targets(np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))
        # ... and the acting rule as one kernel (compiled.q_greedy_action)
        acting = compiled.plain_mlp(self.online, outputs=None) if self._features is not None else None
        self._compiled_acting = None if acting is None else (lambda: acting)  # as ValueAgent's
        if self._compiled_acting is not None:
            self.compute_greedy_action(0)

    def action_mask(self, state: int) -> np.ndarray:
        if self.masked:
            return super().action_mask(state)
        return np.ones(self.model.num_actions, dtype=bool)

    def compute_greedy_action(self, state: int) -> int:
        if self._compiled_acting is not None:
            return compiled.q_greedy_action(
                state, self._features, self.model.action_mask, self.masked, *self._compiled_acting()
            )
        s = np.asarray([state])
        q = self.q_acting(np.ascontiguousarray(self.model.observe(s), dtype=np.float32))[0]
        if not self.masked:
            return int(np.argmax(q))
        return int(np.argmax(np.where(self.model.masks(s)[0], q, -np.inf)))

    def remember(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> None:
        self.buffer.add(state=state, action=action, reward=reward, next_state=next_state, done=terminated)

    def compiled_acting(self):
        if self._compiled_acting is None or not self._acting_rules_are(_ACTING):
            return None
        return False, self.masked, self._compiled_acting

    def compiled_buffer_fields(self) -> tuple[str, ...] | None:
        if type(self).remember is not _REMEMBER:
            return None
        return ("state", "action", "reward", "next_state", "done")

    def _target_q(self, states: np.ndarray) -> np.ndarray:
        if self._q_target is not None:
            x = np.ascontiguousarray(self.model.observe(np.asarray(states)), dtype=np.float32)
            return self._q_target(x).astype(np.float64)
        with torch.no_grad():
            return self.target(self.observe(states)).double().numpy()

    def _compiled_q_targets(
        self, rewards: np.ndarray, next_states: np.ndarray, done: np.ndarray
    ) -> np.ndarray:
        return compiled.q_targets(
            rewards, next_states, done, self._features, self.model.action_mask, self.masked,
            *self._compiled_target, self.gamma,
        )  # fmt: skip

    def regressions(self) -> list[Regression]:
        batch = self.buffer.sample(self.cfg.batch_size, self.rng)
        with self.timers.section("target"):
            rewards = batch["reward"].astype(np.float64)
            if self.bonus_fn is not None:
                rewards = rewards + self.bonus_fn(batch["state"], batch["action"], batch["next_state"])
            if self._compiled_target is not None:
                td_target = self._compiled_q_targets(rewards, batch["next_state"], batch["done"])
            else:
                td_target = dqn_targets(
                    rewards,
                    batch["next_state"],
                    batch["done"],
                    self._target_q,
                    self.model,
                    self.gamma,
                    masked=self.masked,
                )
        return [Regression(batch["state"], td_target, batch["action"])]


#: the acting rule compiled_acting stands for, as imported (a later patch keeps the Python loop)
_ACTING = (Agent.greedy_action, DQN.compute_greedy_action)
_REMEMBER = DQN.remember  # the one-slot transition the compiled loop writes
