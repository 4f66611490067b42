"""Named wall-clock sections (spec §5 "Timers"): means, totals and counts for timers.json."""

from __future__ import annotations

import time
from collections import defaultdict
from typing import Any

#: The sections every agent reports, so that reports can compare them.
SECTIONS = ("episode", "acting", "learning_step", "target", "backprop", "soft_update")


class _Section:
    """``Timers.section``: a plain class, cheaper than a ``contextlib.contextmanager`` generator."""

    __slots__ = ("timers", "name", "started")

    def __init__(self, timers: Timers, name: str) -> None:
        self.timers, self.name = timers, name

    def __enter__(self) -> None:
        self.started = time.perf_counter()

    def __exit__(self, *exc: object) -> None:
        self.timers.add(self.name, time.perf_counter() - self.started)


class Timers:
    """Accumulates seconds per section: ``with timers.section("target"): ...``."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = defaultdict(float)
        self.counts: dict[str, int] = defaultdict(int)

    def add(self, name: str, seconds: float, count: int = 1) -> None:
        """``count`` timed calls of ``name`` that took ``seconds`` in all."""
        self.totals[name] += seconds
        self.counts[name] += count

    def section(self, name: str) -> _Section:
        """A context manager adding its block's wall time to ``name`` (also when it raises)."""
        return _Section(self, name)

    def as_dict(self, cache: dict[str, Any] | None = None) -> dict[str, Any]:
        """The content of timers.json (docs/run-directory.md)."""
        names = [s for s in SECTIONS if s in self.totals] + sorted(set(self.totals) - set(SECTIONS))
        return {
            "means": {k: self.totals[k] / self.counts[k] for k in names if self.counts[k]},
            "totals": {k: self.totals[k] for k in names},
            "counts": {k: self.counts[k] for k in names},
            "cache": cache or {"hits": 0, "misses": 0, "hit_rate": 0.0},
        }

    def state_dict(self) -> dict[str, Any]:
        return {"totals": dict(self.totals), "counts": dict(self.counts)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.totals = defaultdict(float, state["totals"])
        self.counts = defaultdict(int, state["counts"])
