"""``noisynet``: exploration by factorized Gaussian noisy layers (Fortunato et al. 2018).

The agent builds its online and target networks from
factorized noisy layers (:mod:`dbql_cli.nn.networks`) (``noisy = True``, σ0 from
``exploration.sigma0``); there is no ε (the logged ε is 0). A decision takes the greedy
action of the online network with its current noise sample: all successors a DBQL agent
scores in the decision (or all Q-values of DQN) share the sample. Every learning step draws
new, independent noise for the online and the target network (in ``Agent.learn``).

``exploration.resample`` says when acting gets new noise:

- ``learning_step`` (default): acting keeps the online sample of the last learning step
  until the next one, as the thesis describes NoisyNet ("held constant in between
  learning", l. 348) and as the NoisyNet paper's DQN and Rainbow implementations do (a new
  sample every replay period). Between two learning steps the greedy action of a state is
  then fixed, so the agent's greedy-action cache serves revisits.
- ``decision``: a fresh online sample before every decision (``agent.resample_noise()``).

Checkpoints, greedy evaluation and ``dbql dsmc`` use the mean weights μ.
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
