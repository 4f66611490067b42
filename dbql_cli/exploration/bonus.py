"""``icm`` and ``rnd``: ε-greedy plus a curiosity module's bonus (spec §4;
docs/internals.md "icm and rnd"): the agent gets ``bonus_fn = module.intrinsic`` for its TD
targets; every ``update_every`` observed transitions make one Adam step on them, in order.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np

from .base import LOOP_RULES, CompiledPlan
from .curiosity import CuriosityModule, build_curiosity
from .egreedy import EGreedy

#: the fields of a pending step, in ``_columns`` order (and their names in the snapshot)
_PENDING = ("states", "actions", "next_states")


class CuriosityBonus(EGreedy):
    """Base of ``icm``/``rnd``; subclasses set ``name`` (= the curiosity kind)."""

    compiled_rules = LOOP_RULES

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # The module's weights come from a generator seeded by the exploration stream.
        generator = np.random.default_rng(int(self.rng.integers(2**63)))
        self.module: CuriosityModule = build_curiosity(
            self.name, self.cfg, self.model, generator, self.backprop
        )
        size = int(self.cfg.update_every)
        # The steps since the last update: (states, actions, next_states), a tuple so that
        # the per-step hot path unpacks it without lookups.
        self._columns = tuple(np.zeros(size, dtype=np.int64) for _ in _PENDING)
        self._count = 0
        self._intrinsic_one = self.module.intrinsic_one
        # The logged intrinsic reward (``intrinsic_reward`` column) of the pending steps is
        # computed in one batch at the module's next update (its forward pass) and at the
        # episode's end, with the module those steps saw: one call per step's values up to
        # float32 rounding. Only the log is affected (targets use ``bonus_fn``). Off with
        # train.backprop=torch (one reward per step, the reference).
        self.defer = self.backprop != "torch"
        # Called with the rewards of the steps just scored (in order, each step once) at
        # both points: Go-Explore hands them to its archive (goexplore.py).
        self.on_scored: Callable[[np.ndarray], None] | None = None
        self._scored = 0  # pending steps whose reward is in _episode_intrinsic
        self._episode_intrinsic = 0.0

    @property
    def bonus_fn(self):
        return self.module.intrinsic

    def observe(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> float:
        """The step's intrinsic reward (before the module learns from it; 0 here when it
        is logged in batches, see ``defer``); every ``update_every`` steps one update on
        the steps since the last one."""
        r_i = 0.0 if self.defer else self._intrinsic_one(state, action, next_state)
        i = self._count
        states, actions, next_states = self._columns
        states[i], actions[i], next_states[i] = state, action, next_state
        self._count = i + 1
        if self._count == states.size:
            self._update()
        return r_i

    def _update(self) -> None:
        """One module update on the full pending batch."""
        with self.timers.section("curiosity_update"):
            rewards = self.module.update(*self._columns)
        if self.defer:  # the pending steps' rewards, from the update's forward pass
            self._scored_rewards(rewards[self._scored :])
        self._count = self._scored = 0

    def compiled_plan(self) -> CompiledPlan | None:
        if not self.defer or not self._loop_rules_declared():
            return None  # a reward per step from Python, or another rule
        return CompiledPlan(self._epsilon, True, (self._count, self._columns))

    def compiled_steps_done(self, pending: int, logged: int, update: bool) -> None:
        self._count = pending
        if update:
            self._update()

    def _score_pending(self) -> None:
        """Add the intrinsic rewards of the pending steps not yet logged (one batch)."""
        lo, hi = self._scored, self._count
        if hi > lo:
            states, actions, next_states = self._columns
            rewards = self.module.intrinsic(states[lo:hi], actions[lo:hi], next_states[lo:hi])
            self._scored = hi
            self._scored_rewards(rewards)

    def _scored_rewards(self, rewards: np.ndarray) -> None:
        self._episode_intrinsic += float(rewards.sum())
        if self.on_scored is not None:
            self.on_scored(rewards)

    def start_episode(self, state: int) -> None:
        super().start_episode(state)
        self._episode_intrinsic = 0.0

    def end_episode(self) -> None:
        if self.defer:
            self._score_pending()
        super().end_episode()

    def episode_intrinsic(self) -> float:
        return self._episode_intrinsic

    def state_dict(self) -> dict[str, Any]:
        return {
            **super().state_dict(),
            "module": self.module.state_dict(),
            "pending": {k: v[: self._count].copy() for k, v in zip(_PENDING, self._columns)},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        self.module.load_state_dict(state["module"])
        pending = state["pending"]
        self._count = len(pending["states"])
        for k, column in zip(_PENDING, self._columns):
            column[: self._count] = pending[k]
        # Snapshots are taken between episodes, after end_episode logged every pending step.
        self._scored, self._episode_intrinsic = self._count, 0.0


class ICMExploration(CuriosityBonus):
    """``icm``: the Intrinsic Curiosity Module's bonus (Pathak et al. 2017; :class:`~.curiosity.ICM`)."""

    name = "icm"


class RNDExploration(CuriosityBonus):
    """``rnd``: Random Network Distillation's bonus (Burda et al. 2019; :class:`~.curiosity.RND`)."""

    name = "rnd"
