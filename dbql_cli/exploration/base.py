"""The exploration protocol (spec §4): per episode ``start_episode`` → (``select_action`` →
``observe``)* → ``end_episode``; a technique asks for ``agent.greedy_action`` and may give
the agent a TD-target bonus (``bonus_fn``) or ask for noisy networks (``noisy``)."""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np

from ..config import ExplorationConfig
from ..timers import Timers


class CompiledPlan(NamedTuple):
    """A technique's part of the compiled loop (:meth:`Exploration.compiled_plan`)."""

    epsilon: float
    draw_epsilon: bool  # ε-greedy (one uniform draw per decision) or greedy (no draw)
    #: (steps already pending, (states, actions, next_states)) of a curiosity update's batch
    pending: tuple[int, tuple[np.ndarray, np.ndarray, np.ndarray]] | None = None
    #: (actions, next states, rewards) arrays the exploring steps are logged into (Go-Explore)
    log: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None


#: the methods whose behaviour a :meth:`Exploration.compiled_plan` reproduces in the kernel
LOOP_RULES = ("select_action", "observe", "random_action")


class Exploration:
    """Base class: greedy actions, no intrinsic reward, no state. ``compiled_rules``: the
    :data:`LOOP_RULES` the :meth:`compiled_plan` reproduces (an undeclared override does not)."""

    name = "greedy"
    compiled_rules: tuple[str, ...] = ()
    #: agents build NoisyNet layers instead of plain linear ones
    noisy = False
    #: σ0 of those layers (``exploration.sigma0`` of noisynet)
    sigma0 = 0.5

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "compiled_rules" not in cls.__dict__ and any(rule in cls.__dict__ for rule in LOOP_RULES):
            cls.compiled_rules = ()  # an undeclared override: the kernel would bypass it

    def __init__(
        self,
        cfg: ExplorationConfig,
        model: Any,
        rng: np.random.Generator,
        timers: Timers | None = None,
        backprop: str = "numba",
    ) -> None:
        self.cfg, self.model, self.rng = cfg, model, rng
        self.backprop = backprop  # train.backprop: how trained modules (ICM/RND) take their steps
        self.timers = timers or Timers()
        self._available: dict[int, np.ndarray] = {}  # state → its available actions

    @property
    def epsilon(self) -> float:
        """The ε logged per episode (0 for techniques without one)."""
        return 0.0

    @property
    def bonus_fn(self):
        """Intrinsic reward of transitions (s, a, s') for TD targets, or None."""
        return None

    def start_episode(self, state: int) -> None:
        pass

    def select_action(self, agent: Any, state: int) -> int:
        return agent.greedy_action(state)

    def observe(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> float:
        """See a transition (e.g. train a curiosity module); return its intrinsic reward."""
        return 0.0

    def end_episode(self) -> None:
        pass

    def compiled_plan(self) -> CompiledPlan | None:
        """How the next decisions run in the compiled loop (compiled_steps.py), or None (Python)."""
        return None

    def _loop_rules_declared(self) -> bool:
        """Does the kernel reproduce every loop rule (declared, none replaced per instance)?"""
        own = vars(self)
        return set(LOOP_RULES) <= set(self.compiled_rules) and not any(rule in own for rule in LOOP_RULES)

    def compiled_steps_done(self, pending: int, logged: int, update: bool) -> None:
        """After compiled decisions: the batch holds ``pending`` steps (full if ``update``), the
        log ``logged``."""

    def episode_intrinsic(self) -> float:
        """Intrinsic reward of the episode just ended that :meth:`observe` did not return."""
        return 0.0

    def episode_stats(self) -> tuple[bool, int, bool]:
        """(returned, return length, derailed) of the episode just run (Go-Explore's columns)."""
        return False, 0, False

    def stats(self) -> dict[str, Any]:
        """Technique statistics for summary.json (e.g. Go-Explore's archive)."""
        return {}

    def random_action(self, state: int, agent: Any = None) -> int:
        """A uniformly random action among ``agent.action_mask(state)``; the draw indexes
        ``flatnonzero(mask)``, kept per state (hot path)."""
        choices = self._available.get(state)
        if choices is None:
            mask = agent.action_mask(state) if agent is not None else self.model.masks(np.asarray([state]))[0]
            choices = self._available[state] = np.flatnonzero(mask)
        return int(choices[self.rng.integers(choices.size)])

    def state_dict(self) -> dict[str, Any]:
        return {}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        pass
