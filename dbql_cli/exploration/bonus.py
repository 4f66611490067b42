"""ε-greedy plus a curiosity bonus (the shared part of ``icm`` and ``rnd``, spec §4).

Acting is :class:`~.egreedy.EGreedy`'s. The technique owns a curiosity module
(:mod:`.curiosity`) and hands the agent ``bonus_fn = module.intrinsic``: the agent adds
the intrinsic reward of every transition that enters a TD target *when it computes the
target*, with the module as it is then (the sampled transition for ``dqn``/``dbql_s``,
each (s, a, s') of the expectation for ``dbql``/``dbql_dp``, each step of an n-step
window). Intrinsic reward never enters the logged return; :meth:`observe` returns the
observed step's reward for the ``intrinsic_reward`` column.

Training: the observed transitions are collected in order, and every ``update_every``
of them (default 20 = the agents' ``learn_every``) make one Adam step, so each
transition trains the module exactly once, in the order it was experienced, as in the
papers' on-policy rollouts. That costs one small forward/backward per ``update_every``
steps and needs no replay of its own.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch

from .curiosity import CuriosityModule, build_curiosity
from .egreedy import EGreedy

#: the fields of a pending step, in ``_columns`` order (and their names in the snapshot)
_PENDING = ("states", "actions", "next_states")


class CuriosityBonus(EGreedy):
    """Base of ``icm``/``rnd``; subclasses set ``name`` (= the curiosity kind)."""

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        # The module's weights come from the exploration stream, not torch's global RNG.
        generator = torch.Generator().manual_seed(int(self.rng.integers(2**63)))
        self.module: CuriosityModule = build_curiosity(
            self.name, self.cfg, self.model, generator, self.backprop
        )
        size = int(self.cfg.update_every)
        # The steps since the last update: (states, actions, next_states), a tuple so that
        # the per-step hot path unpacks it without lookups.
        self._columns = tuple(np.zeros(size, dtype=np.int64) for _ in _PENDING)
        self._count = 0
        self._intrinsic_one = self.module.intrinsic_one

    @property
    def bonus_fn(self):
        return self.module.intrinsic

    def observe(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> float:
        """The step's intrinsic reward (before the module learns from it); every
        ``update_every`` steps one update on the steps since the last one."""
        r_i = self._intrinsic_one(state, action, next_state)
        i = self._count
        states, actions, next_states = self._columns
        states[i], actions[i], next_states[i] = state, action, next_state
        self._count = i + 1
        if self._count == states.size:
            with self.timers.section("curiosity_update"):
                self.module.update(states, actions, next_states)
            self._count = 0
        return r_i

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
