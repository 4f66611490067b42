"""Exploration techniques (spec §4), one config group, composable with every agent."""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import ExplorationConfig
from ..timers import Timers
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


def build_exploration(
    cfg: ExplorationConfig,
    model: Any,
    rng: np.random.Generator,
    timers: Timers | None = None,
    backprop: str = "numba",
) -> Exploration:
    """The technique ``cfg.name``; ``backprop`` (``train.backprop``) is how its trained
    modules (ICM/RND) compute gradients and Adam steps."""
    return EXPLORATION_CLASSES[cfg.name](cfg, model, rng, timers, backprop)


__all__ = ["EXPLORATION_CLASSES", "Exploration", "build_exploration"]
