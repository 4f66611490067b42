"""The ``env`` config group's schema (structured config, validated at start-up)."""

from __future__ import annotations

import dataclasses as d
from typing import Any, Optional

from omegaconf import MISSING


@d.dataclass
class EnvConfig:
    """A JANI model + reach-avoid property + semantics options (spec §2)."""

    name: str = MISSING
    # Where the model comes from: a JANI file (name on the model search path, or a path)
    # or one of the project's generators ("racetrack", "gridworld").
    file: Optional[str] = None
    generator: Optional[str] = None
    track: Optional[str] = None  # racetrack generator: ASCII track file
    noise: Optional[float] = None  # generators: probability that a move/acceleration fails
    start: Optional[str] = None  # racetrack generator: "start_cells" or "any_road"
    url: Optional[str] = None  # download source of `file` (checked by sha256)
    sha256: Optional[str] = None
    property: Optional[str] = None  # None: the model's only property
    automaton: Optional[str] = None  # controlled automaton; None: the only one
    parameters: dict[str, Any] = d.field(default_factory=dict)
    actions: str = "edge"  # edge | label
    observations: str = "global"  # global | local | all
    goal_reward: float = 100.0
    bad_reward: float = -20.0
    max_steps: int = 100  # T: decisions per episode before truncation
    backend: str = "auto"  # auto | compiled | onthefly
    state_limit: int = 5_000_000  # auto: compile up to this many decision states
    gym_id: Optional[str] = None


BACKENDS = ("auto", "compiled", "onthefly")
ACTION_MODES = ("edge", "label")
OBSERVATION_MODES = ("global", "local", "all")
