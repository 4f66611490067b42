"""DQN (spec §3 agent 1): Q_θ(s, ·) regressed on y = r + γ·max_{a' ∈ A(s')} Q_θ'(s', a') (r if
s' is terminal). With ``agent.mask=false`` (MoGym's DQN, docs/baselines.md) the maxes run
over all |A| actions, an unavailable one costing ``env.invalid_action_reward``."""

from __future__ import annotations

import numpy as np

from ..nn import kernels
from .base import LOOP_RULES, Agent, CompiledActing, Regression
from .buffers import ReplayBuffer
from .targets import dqn_targets


class DQN(Agent):
    name = "dqn"
    kind = "q"
    compiled_rules = LOOP_RULES

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.masked = bool(getattr(self.cfg, "mask", True))
        # the checkpoint's network entry says how to act with it (dsmc/policy.py)
        self.spec = {**self.spec, "masked": self.masked}
        if self.kernel_features is not None:  # compile or load the kernels now
            self.compute_greedy_action(0)
            self.target_values(np.zeros(0), np.zeros(0, dtype=np.int64), np.zeros(0, dtype=bool))

    def make_buffer(self) -> ReplayBuffer:
        fields = dict(state=np.int64, action=np.int64, reward=np.float32, next_state=np.int64, done=np.bool_)
        return ReplayBuffer(self.cfg.buffer_capacity, fields)

    def action_mask(self, state: int) -> np.ndarray:
        if self.masked:
            return super().action_mask(state)
        return np.ones(self.model.num_actions, dtype=bool)

    def q_values(self, states: np.ndarray, which: str = "online") -> np.ndarray:
        """Q(s, ·) of a batch of states (float64)."""
        return self.learner.outputs(self.features_of(states), which).astype(np.float64)

    def compute_greedy_action(self, state: int) -> int:
        if self.kernel_features is not None:
            weights = self.learner.kernel_weights("online")
            return kernels.q_greedy_action(
                state, self.kernel_features, self.model.action_mask, self.masked, *weights
            )
        q = self.q_values(np.asarray([state]))[0]
        return int(np.argmax(np.where(self.action_mask(state), q, -np.inf)))

    def remember(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> None:
        self.buffer.add(state=state, action=action, reward=reward, next_state=next_state, done=terminated)

    def implementations(self) -> dict[str, str]:
        kernel = "numba" if self.kernel_features is not None else "reference"
        return {**super().implementations(), "acting": kernel, "target": kernel}

    def compiled_acting(self) -> CompiledActing | None:
        if self.kernel_features is None or not self._loop_rules_declared():
            return None
        weights = lambda: self.learner.kernel_weights("online")  # noqa: E731
        return CompiledActing(False, self.masked, weights, self.kernel_features, self.gamma)

    def compiled_buffer_fields(self) -> tuple[str, ...] | None:
        return ("state", "action", "reward", "next_state", "done")

    def target_values(self, rewards: np.ndarray, next_states: np.ndarray, done: np.ndarray) -> np.ndarray:
        """y = r + γ·max_{a'} Q_θ'(s', a') (available a' when masked; r after termination)."""
        if self.kernel_features is not None:
            return kernels.q_targets(
                rewards, next_states, done, self.kernel_features, self.model.action_mask, self.masked,
                *self.learner.kernel_weights("target"), self.gamma,
            )  # fmt: skip
        q_target = lambda s: self.q_values(s, "target")  # noqa: E731
        return dqn_targets(rewards, next_states, done, q_target, self.model, self.gamma, masked=self.masked)

    def regressions(self) -> list[Regression]:
        batch = self.buffer.sample(self.cfg.batch_size, self.rng)
        with self.timers.section("target"):
            rewards = batch["reward"].astype(np.float64)
            if self.bonus_fn is not None:
                rewards = rewards + self.bonus_fn(batch["state"], batch["action"], batch["next_state"])
            td_target = self.target_values(rewards, batch["next_state"], batch["done"])
        return [Regression(batch["state"], td_target, batch["action"])]
