"""Exploration techniques (spec §4), one config group, composable with every agent."""

from __future__ import annotations

from typing import Any

from ..config import ExplorationConfig
from .base import Exploration
from .bonus import ICMExploration, RNDExploration
from .egreedy import EGreedy
from .goexplore import GoExplore
from .noisynet import NoisyNet

#: exploration name (conf/exploration/<name>.yaml) → class
EXPLORATION_CLASSES: dict[str, type[Exploration]] = {
    "egreedy": EGreedy,
    "noisynet": NoisyNet,
    "icm": ICMExploration,
    "rnd": RNDExploration,
    "goexplore_icm": GoExplore,
    "goexplore_rnd": GoExplore,
}
GoExplore.inner_classes.update(icm=ICMExploration, rnd=RNDExploration)


def build_exploration(cfg: ExplorationConfig, *args: Any, **kwargs: Any) -> Exploration:
    """The technique ``cfg.name``; the other arguments are :class:`Exploration`'s (model, rng,
    timers, backprop: how its trained modules, ICM/RND, compute gradients and Adam steps)."""
    return EXPLORATION_CLASSES[cfg.name](cfg, *args, **kwargs)


__all__ = ["EXPLORATION_CLASSES", "Exploration", "build_exploration"]
