"""ε-greedy with per-episode decay (thesis §9.1): ε ← max(end, ε · decay) after each episode."""

from __future__ import annotations

from typing import Any

from .base import LOOP_RULES, CompiledPlan, Exploration


class EGreedy(Exploration):
    name = "egreedy"
    compiled_rules = LOOP_RULES

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._epsilon = float(self.cfg.start)

    @property
    def epsilon(self) -> float:
        return self._epsilon

    def select_action(self, agent: Any, state: int) -> int:
        if self.rng.random() < self._epsilon:
            return self.random_action(state, agent)
        return agent.greedy_action(state)

    def compiled_plan(self) -> CompiledPlan | None:
        if not self._loop_rules_declared():
            return None
        return CompiledPlan(self._epsilon, True)

    def end_episode(self) -> None:
        self._epsilon = max(float(self.cfg.end), self._epsilon * float(self.cfg.decay))

    def state_dict(self) -> dict[str, Any]:
        return {"epsilon": self._epsilon}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._epsilon = float(state["epsilon"])
