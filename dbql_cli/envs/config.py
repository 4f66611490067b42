"""The ``env`` config group's schema (structured config, validated at start-up)."""

from __future__ import annotations

import dataclasses
from typing import Any

from omegaconf import MISSING


@dataclasses.dataclass
class EnvConfig:
    """A JANI model + reach-avoid property + semantics options (spec §2)."""

    name: str = MISSING
    # Where the model comes from: a JANI file (name on the model search path, or a path)
    # or one of the project's generators ("racetrack", "gridworld").
    file: str | None = None
    generator: str | None = None
    track: str | None = None  # racetrack generator: ASCII track file
    noise: float | None = None  # generators: probability that a move/acceleration fails
    start: str | None = None  # racetrack generator: "start_cells" or "any_road"
    url: str | None = None  # download source of `file` (checked by sha256)
    sha256: str | None = None
    property: str | None = None  # None: the model's only property
    automaton: str | None = None  # controlled automaton; None: the only one
    parameters: dict[str, Any] = dataclasses.field(default_factory=dict)
    actions: str = "edge"  # edge | label
    observations: str = "global"  # global | local | all
    goal_reward: float = 100.0
    bad_reward: float = -20.0
    # Reward of an unavailable action (the state stays, the decision counts toward T).
    # Only agents that choose among all actions (dqn with agent.mask=false) and raw
    # Gymnasium users see it; momba.gym's default (Rewards.invalid_action) is -100.
    invalid_action_reward: float = -100.0
    max_steps: int = 100  # T: decisions per episode before truncation
    backend: str = "auto"  # auto | compiled | onthefly
    state_limit: int = 5_000_000  # auto: compile up to this many decision states
    gym_id: str | None = None


BACKENDS = ("auto", "compiled", "onthefly")
ACTION_MODES = ("edge", "label")
OBSERVATION_MODES = ("global", "local", "all")
