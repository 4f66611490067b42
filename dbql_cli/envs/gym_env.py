"""Gymnasium 1.x environment over a decision MDP (either backend)."""

from __future__ import annotations

from bisect import bisect_right
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from .model import CompiledModel, Successors


class DbqlEnv(gym.Env):
    """One episode: decisions from the initial distribution until a terminal state
    (``terminated``) or ``max_steps`` decisions (``truncated``). As in momba.gym, an
    unavailable action (see ``info["action_mask"]``) leaves the state unchanged with reward
    ``invalid_action_reward`` (momba's default -100) and counts as a decision. The transition
    function: :meth:`transitions` (one state) and :meth:`successors` (a batch).
    """

    metadata = {"render_modes": ["ansi"]}

    def __init__(
        self,
        model: Any,
        max_steps: int = 100,
        *,
        invalid_action_reward: float = -100.0,
        render_mode: str | None = None,
        name: str = "dbql",
    ) -> None:
        self.model = model
        self.max_steps = int(max_steps)
        self.invalid_action_reward = float(invalid_action_reward)
        self.render_mode = render_mode
        self.name = name
        self.action_space = spaces.Discrete(model.num_actions)
        low = np.where(np.isfinite(model.feature_low), model.feature_low, -np.inf).astype(np.float32)
        high = np.where(np.isfinite(model.feature_high), model.feature_high, np.inf).astype(np.float32)
        self.observation_space = spaces.Box(low=low, high=high, dtype=np.float32)
        self.state = -1
        self.steps = 0
        # Compiled models: Python lists and array rows, no temporary arrays (the same results
        # and random draws as the generic path).
        self._compiled = isinstance(model, CompiledModel)
        if self._compiled:
            tb = self._tables = model.scalar
            self._lists = (tb.terminal, tb.goal, tb.pair_ptr, tb.cum, tb.out_next, tb.out_reward)
            self._features = np.asarray(model.features, dtype=np.float32)
            self._mask = model.action_mask
            self._pair_index = model.pair_index

    def _info(self) -> dict[str, Any]:
        s = self.state
        if self._compiled:
            return {"action_mask": self._mask[s].copy(), "state": s, "is_goal": self._tables.goal[s]}
        one = np.asarray([s])
        mask, goal = self.model.masks(one)[0].copy(), bool(self.model.is_goal(one)[0])
        return {"action_mask": mask, "state": s, "is_goal": goal}

    def _obs(self) -> np.ndarray:
        if self._compiled:
            return self._features[self.state].copy()
        return np.asarray(self.model.observe(np.asarray([self.state]))[0], dtype=np.float32)

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        if self._compiled:
            self.state = self.model.sample_initial_one(self.np_random)
        else:
            self.state = int(self.model.sample_initial(self.np_random, 1)[0])
        self.steps = 0
        return self._obs(), self._info()

    def step(self, action: int):
        if not self._compiled:
            return self._step_generic(action)
        # _step_generic with CompiledModel.step_one inlined: every agent's hot path (docs/benchmarks.md).
        s = self.state
        if s < 0:
            raise RuntimeError("call reset() before step()")
        terminal, goal, pair_ptr, cum, out_next, out_reward = self._lists
        if terminal[s]:
            return self._obs(), 0.0, True, False, self._info()
        self.steps += 1
        p = self._pair_index.item(s, int(action))
        if p < 0:
            info = self._info() | {"invalid_action": True}
            return self._obs(), self.invalid_action_reward, False, self.steps >= self.max_steps, info
        rng = self._np_random if self._np_random is not None else self.np_random
        u = rng.random()
        lo, hi = pair_ptr[p], pair_ptr[p + 1]
        o = lo if hi - lo == 1 else min(bisect_right(cum, p + u, lo, hi), hi - 1)
        self.state = s = out_next[o]
        terminated = terminal[s]
        truncated = not terminated and self.steps >= self.max_steps
        info = {"action_mask": self._mask[s].copy(), "state": s, "is_goal": goal[s]}
        return self._features[s].copy(), out_reward[o], terminated, truncated, info

    def _step_generic(self, action: int):
        if self.state < 0:
            raise RuntimeError("call reset() before step()")
        s = np.asarray([self.state])
        if self.model.is_terminal(s)[0]:
            return self._obs(), 0.0, True, False, self._info()
        self.steps += 1
        if not self.model.masks(s)[0][int(action)]:
            reward = self.invalid_action_reward
            info = self._info() | {"invalid_action": True}
        else:
            nxt, rew = self.model.step(s, np.asarray([int(action)]), self.np_random)
            self.state, reward = int(nxt[0]), float(rew[0])
            info = self._info()
        terminated = bool(self.model.is_terminal(np.asarray([self.state]))[0])
        truncated = not terminated and self.steps >= self.max_steps
        return self._obs(), reward, terminated, truncated, info

    @property
    def action_mask(self) -> np.ndarray:
        return self.model.masks(np.asarray([self.state]))[0]

    def transitions(self, state: int | None = None) -> dict[int, list[tuple[int, float, float, bool]]]:
        """T(s): action → [(next state, probability, reward, terminal)] (default: current)."""
        return self.model.transitions(self.state if state is None else int(state))

    def successors(self, states: np.ndarray) -> Successors:
        return self.model.successors(np.asarray(states))

    def render(self) -> str | None:
        if self.render_mode == "ansi":
            names = self.model.feature_names
            return " ".join(f"{n}={v:g}" for n, v in zip(names, self._obs()))
        return None
