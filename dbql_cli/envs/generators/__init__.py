"""The project's own JANI model generators: name → ``generate(options) -> JANI text``."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from typing import Any

from . import chain, gridworld, racetrack

Generator = Callable[[Mapping[str, Any]], str]

GENERATORS: dict[str, Generator] = {
    "racetrack": racetrack.generate,
    "gridworld": gridworld.generate,
    "chain": chain.generate,
}

__all__ = ["GENERATORS", "Generator", "chain", "gridworld", "racetrack"]
