"""``rnd``: ε-greedy with Random Network Distillation's bonus in every TD target
(Burda et al. 2019; the module is :class:`~.curiosity.RND`, the wiring :mod:`.bonus`)."""

from __future__ import annotations

from .bonus import CuriosityBonus


class RNDExploration(CuriosityBonus):
    name = "rnd"
