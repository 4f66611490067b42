"""``noisynet``: factorized Gaussian noisy layers (Fortunato et al. 2018) instead of ε; what
``exploration.resample`` resamples when: docs/internals.md ("noisynet").
"""

from __future__ import annotations

from typing import Any

from .base import LOOP_RULES, CompiledPlan, Exploration


class NoisyNet(Exploration):
    name = "noisynet"
    noisy = True
    compiled_rules = LOOP_RULES

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.sigma0 = float(self.cfg.sigma0)
        self.per_decision = self.cfg.resample == "decision"

    def select_action(self, agent: Any, state: int) -> int:
        if self.per_decision:
            agent.resample_noise()
        return agent.greedy_action(state)

    def compiled_plan(self) -> CompiledPlan | None:
        if self.per_decision or not self._loop_rules_declared():
            return None
        return CompiledPlan(0.0, False)  # the held sample's greedy action, no draw
