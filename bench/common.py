"""Pieces shared by the benchmark modules."""

from __future__ import annotations

import dataclasses
import os
import sys
import time
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any


@dataclasses.dataclass
class Timing:
    """Wall time of a training run (or loop) over its episodes and environment steps."""

    episodes: int = 0
    steps: int = 0
    seconds: float = float("nan")

    @property
    def ms_per_episode(self) -> float:
        return 1000.0 * self.seconds / self.episodes if self.episodes else float("nan")

    @property
    def ms_per_step(self) -> float:
        return 1000.0 * self.seconds / self.steps if self.steps else float("nan")


PROJECT_ROOT = Path(__file__).resolve().parents[1]


def project_path(path: str | Path) -> str:
    """``path`` relative to the project (``../old``), as docs/benchmarks.md names it: the
    file is committed, and a machine's absolute paths mean nothing elsewhere."""
    return os.path.relpath(Path(path).expanduser().resolve(), PROJECT_ROOT)


def error_text(exc: BaseException) -> str:
    """One line naming an exception (for a table row of a model that could not be measured)."""
    msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
    return f"{type(exc).__name__}: {msg}"


def measure_models(
    label: str,
    models: Iterable[str],
    measure: Callable[[str], Any],
    failed: Callable[[str, str], Any],
    summary: Callable[[Any], str],
) -> list[Any]:
    """``measure(model)`` for each model; a model that fails (e.g. its file is missing)
    becomes ``failed(model, error)`` instead of hiding the rest. Progress on stderr."""
    results = []
    for name in models:
        t0 = time.perf_counter()
        try:
            result, note = measure(name), None
        except Exception as exc:
            result = failed(name, error_text(exc))
            note = result.error
        results.append(result)
        tail = f" — {note}" if note else summary(result)
        print(f"  {label} {name}: {time.perf_counter() - t0:.1f} s{tail}", file=sys.stderr, flush=True)
    return results
