"""``icm``: ε-greedy with the Intrinsic Curiosity Module's bonus in every TD target
(Pathak et al. 2017; the module is :class:`~.curiosity.ICM`, the wiring :mod:`.bonus`)."""

from __future__ import annotations

from .bonus import CuriosityBonus


class ICMExploration(CuriosityBonus):
    name = "icm"
