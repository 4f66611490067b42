"""Many independent copies of an env stepped at once from arrays (fast evaluation)."""

from __future__ import annotations

import numpy as np

from .model import CompiledModel


class BatchEnv:
    """``n`` episodes on a compiled model, rewarded, terminated and truncated as
    :class:`~dbql_cli.envs.gym_env.DbqlEnv`; finished ones stay finished (no autoreset)."""

    def __init__(self, model: CompiledModel, n: int, max_steps: int = 100, seed: int | None = None) -> None:
        self.model = model
        self.n = int(n)
        self.max_steps = int(max_steps)
        self.rng = np.random.default_rng(seed)
        self.states = np.zeros(self.n, dtype=np.int64)
        self.steps = np.zeros(self.n, dtype=np.int64)
        self.done = np.zeros(self.n, dtype=bool)

    def reset(self, seed: int | None = None) -> np.ndarray:
        if seed is not None:
            self.rng = np.random.default_rng(seed)
        self.states = self.model.sample_initial(self.rng, self.n).astype(np.int64)
        self.steps[:] = 0
        self.done = self.model.terminal[self.states].copy()
        return self.states

    def step(self, actions: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """(states, rewards, terminated, truncated) after one decision of every live copy."""
        live = np.flatnonzero(~self.done)
        rewards = np.zeros(self.n, dtype=np.float32)
        if live.size:
            nxt, rew = self.model.step(self.states[live], np.asarray(actions)[live], self.rng)
            self.states[live] = nxt
            rewards[live] = rew
            self.steps[live] += 1
        terminated = self.model.terminal[self.states] & ~self.done
        truncated = ~self.done & ~terminated & (self.steps >= self.max_steps)
        self.done |= terminated | truncated
        return self.states, rewards, terminated, truncated

    def random_actions(self) -> np.ndarray:
        """A uniformly random available action for every copy (finished copies: 0)."""
        m = self.model
        starts = m.state_ptr[self.states]
        counts = m.state_ptr[self.states + 1] - starts
        pick = starts + (self.rng.random(self.n) * np.maximum(counts, 1)).astype(np.int64)
        return np.where(counts > 0, m.pair_action[np.minimum(pick, m.num_pairs - 1)], 0)
