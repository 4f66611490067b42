"""``noisynet``: exploration by factorized Gaussian noisy layers (Fortunato et al. 2018).

The agent builds its online and target networks from
:class:`~dbql_cli.agents.networks.NoisyLinear` layers (``noisy = True``, σ0 from
``exploration.sigma0``); there is no ε (the logged ε is 0). Each decision first draws a
fresh noise sample for the online network (``agent.resample_noise()``) and then takes the
greedy action of that one noisy network: all successors a DBQL agent scores in the
decision (or all Q-values of DQN) share the sample. Learning steps draw their own noise
for the online and the target network (in ``Agent.learn``). Checkpoints, greedy
evaluation and ``dbql dsmc`` use the mean weights μ.
"""

from __future__ import annotations

from typing import Any

from .base import Exploration


class NoisyNet(Exploration):
    name = "noisynet"
    noisy = True

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.sigma0 = float(self.cfg.sigma0)

    def select_action(self, agent: Any, state: int) -> int:
        agent.resample_noise()
        return agent.greedy_action(state)
