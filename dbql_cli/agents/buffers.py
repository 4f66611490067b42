"""Replay buffers: preallocated NumPy arrays, circular, sampled uniformly with replacement.

On the compiled backend states are stored as integer indices (features are a row lookup
in ``model.features``), so a 10^6-entry buffer costs a few MB.
"""

from __future__ import annotations

from collections import deque
from typing import Any

import numpy as np


class ReplayBuffer:
    """A circular buffer of named scalar fields, e.g. ``{"state": np.int64}``."""

    def __init__(self, capacity: int, fields: dict[str, Any]) -> None:
        self.capacity = int(capacity)
        # np.zeros is lazily backed by the OS: untouched pages of a large buffer cost nothing.
        self.data = {name: np.zeros(self.capacity, dtype=dtype) for name, dtype in fields.items()}
        self.pos = 0
        self.size = 0

    def __len__(self) -> int:
        return self.size

    def add(self, **values: Any) -> None:
        i = self.pos
        for name, array in self.data.items():
            array[i] = values[name]
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = rng.integers(0, self.size, size=batch_size)
        return {name: array[idx] for name, array in self.data.items()}

    # Resume snapshots keep only the filled part.
    def state_dict(self) -> dict[str, Any]:
        return {
            "pos": self.pos,
            "size": self.size,
            "data": {k: v[: self.size].copy() for k, v in self.data.items()},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.pos, self.size = int(state["pos"]), int(state["size"])
        for name, values in state["data"].items():
            self.data[name][: self.size] = np.asarray(values)


class NStepWindow:
    """The FIFO cache of the Rainbow n-step buffer ("NBuffer", spec §3 item 4).

    Push the transitions of one episode; each start state s_t becomes a window
    (s_t, R_t^n, s_{t+k}, discount) with R_t^n = Σ_{j<k} γ^j r_{t+j+1} over k ≤ n steps and
    discount = γ^k·(1 − terminated): full windows while the episode runs, and at its end
    the remaining partial ones. Windows never cross episodes; a time-limit cut is not
    termination (the window bootstraps).
    """

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.gamma = int(n), float(gamma)
        self.pending: deque[tuple[int, float]] = deque()  # (s_t, r_{t+1}) not yet emitted

    def push(
        self, state: int, reward: float, next_state: int, terminated: bool
    ) -> list[tuple[int, float, int, float]]:
        """Add (s_t, r_{t+1}, s_{t+1}); return the windows that are complete now."""
        self.pending.append((int(state), float(reward)))
        if terminated:
            return self._flush(next_state, terminated=True)
        if len(self.pending) == self.n:
            window = self._window(next_state, 0.0)
            self.pending.popleft()
            return [window]
        return []

    def end_episode(self, last_state: int) -> list[tuple[int, float, int, float]]:
        """Windows still open when the episode is cut by the step limit (bootstrapped)."""
        return self._flush(last_state, terminated=False)

    def _window(self, last_state: int, terminated: float) -> tuple[int, float, int, float]:
        ret = 0.0
        for j, (_, r) in enumerate(self.pending):
            ret += self.gamma**j * r
        k = len(self.pending)
        return self.pending[0][0], ret, int(last_state), self.gamma**k * (1.0 - terminated)

    def _flush(self, last_state: int, terminated: bool) -> list[tuple[int, float, int, float]]:
        windows = []
        while self.pending:
            windows.append(self._window(last_state, float(terminated)))
            self.pending.popleft()
        return windows

    def state_dict(self) -> dict[str, Any]:
        return {"pending": list(self.pending)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.pending = deque((int(s), float(r)) for s, r in state["pending"])
