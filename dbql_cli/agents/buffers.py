"""Replay buffers: preallocated NumPy arrays, circular, sampled uniformly with replacement;
states are stored as indices (a row lookup in ``model.features``)."""

from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable
from typing import Any

import numpy as np

from .. import pcg64
from .targets import CacheStats, Paths


class ReplayBuffer:
    """A circular buffer of named fields: ``{"state": np.int64}``, or ``(dtype, shape)`` per entry."""

    def __init__(self, capacity: int, fields: dict[str, Any]) -> None:
        self.capacity = int(capacity)
        # np.zeros is lazily backed by the OS: untouched pages of a large buffer cost nothing
        self.data = {
            name: np.zeros((self.capacity, *spec[1]), dtype=spec[0])
            if isinstance(spec, tuple)
            else np.zeros(self.capacity, dtype=spec)
            for name, spec in fields.items()
        }
        self.pos = 0
        self.size = 0
        self._stream_rng: np.random.Generator | None = None  # the generator of _stream
        self._stream: pcg64.Stream | None = None

    def __len__(self) -> int:
        return self.size

    def fields(self, names: tuple[str, ...]) -> list[np.ndarray]:
        """The arrays of the named fields (the compiled loop writes slots into them)."""
        return [self.data[name] for name in names]

    def cursor(self) -> tuple[int, int]:
        """(next slot, filled size)."""
        return self.pos, self.size

    def set_cursor(self, pos: int, size: int) -> None:
        """After slots were written into :meth:`fields` from outside (the compiled loop)."""
        self.pos, self.size = int(pos), int(size)

    def add_one(self, value: Any) -> None:
        """:meth:`add` of a one-field buffer, without a keyword dict (hot path)."""
        (array,) = self.data.values()
        i = self.pos
        array[i] = value
        self.pos = i + 1 if i + 1 < self.capacity else 0
        if self.size < self.capacity:
            self.size += 1

    def add(self, **values: Any) -> None:
        i = self.pos
        for name, array in self.data.items():
            array[i] = values[name]
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def sample_one(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """:meth:`sample` of a one-field buffer: that field's array (the same draws)."""
        (array,) = self.data.values()
        return array[self.indices(batch_size, rng)]

    def sample(self, batch_size: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
        idx = self.indices(batch_size, rng)
        return {name: array[idx] for name, array in self.data.items()}

    def indices(self, batch_size: int, rng: np.random.Generator) -> np.ndarray:
        """``rng.integers(0, size, size=batch_size)``, in a kernel for a PCG64 (the same numbers)."""
        if rng is not self._stream_rng:
            self._stream_rng, self._stream = rng, pcg64.stream(rng)
        if self._stream is None or not 0 < self.size <= 2**32:
            return rng.integers(0, self.size, size=batch_size)
        out = np.empty(batch_size, dtype=np.int64)
        pcg64.integers_fill(self._stream.meta, self._stream.words, self.size, out)
        return out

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


class PathCache(CacheStats):
    """The matrix agent's per-state path matrices, built by ``build`` and kept while they fit
    into ``limit_bytes`` (else rebuilt when sampled, ``uncached``: the bound changes speed
    only); nothing is evicted, and snapshots keep only the counters."""

    def __init__(self, limit_bytes: int, build: Callable[[np.ndarray], Paths]) -> None:
        self.limit_bytes = int(limit_bytes)
        self.build = build
        self.entries: dict[int, tuple[np.ndarray, ...]] = {}
        self.bytes = 0
        self.hits = self.misses = self.uncached = self.builds = 0

    def __len__(self) -> int:
        return len(self.entries)

    def get(self, states: np.ndarray, prefetch: Callable[[], Iterable[int]] | None = None) -> Paths:
        """The paths of every state of the batch, in batch order. A build also builds the states
        ``prefetch()`` names while the cache has room (one enumeration, not one per step)."""
        entries = self.entries
        keys = np.asarray(states, dtype=np.int64).tolist()
        missing = {s for s in keys if s not in entries}
        misses = sum(s in missing for s in keys)
        self.hits += len(keys) - misses
        self.misses += misses
        fresh: dict[int, tuple[np.ndarray, ...]] = {}
        if missing:
            if prefetch and self.bytes < self.limit_bytes:
                missing |= {s for s in prefetch() if s not in entries}
            missing = sorted(missing)
            self.builds += 1
            built = self.build(np.asarray(missing, dtype=np.int64))
            fields = [f for f in built[1:] if f is not None]
            for i, s in enumerate(missing):
                lo, hi = built.ptr[i], built.ptr[i + 1]
                entry = tuple(f[lo:hi].copy() for f in fields)
                size = sum(a.nbytes for a in entry)
                if self.bytes + size <= self.limit_bytes:
                    entries[s] = entry
                    self.bytes += size
                else:
                    fresh[s] = entry  # not cached: rebuilt when sampled again
                    self.uncached += 1
        parts = [entries[s] if s in entries else fresh[s] for s in keys]
        lengths = np.fromiter((p[0].size for p in parts), dtype=np.int64, count=len(parts))
        ptr = np.concatenate([[0], np.cumsum(lengths)]).astype(np.int64)
        if not parts:
            return Paths(ptr, np.zeros(0), np.zeros(0), np.zeros(0, dtype=np.int64))
        return Paths(ptr, *(np.concatenate(column) for column in zip(*parts)))

    def as_dict(self) -> dict[str, float]:
        """timers.json's ``cache`` entry (docs/run-directory.md)."""
        return {
            "hits": self.hits,
            "misses": self.misses,
            "hit_rate": self.hit_rate,
            "entries": len(self.entries),
            "paths": int(sum(e[0].size for e in self.entries.values())),
            "bytes": self.bytes,
            "limit_bytes": self.limit_bytes,
            "uncached": self.uncached,
            "builds": self.builds,
        }

    def counters(self) -> dict[str, int]:
        return {"hits": self.hits, "misses": self.misses, "uncached": self.uncached, "builds": self.builds}

    def load_counters(self, state: dict[str, int]) -> None:
        self.hits, self.misses = int(state["hits"]), int(state["misses"])
        self.uncached = int(state.get("uncached", 0))
        self.builds = int(state.get("builds", 0))


class Window(tuple):
    """An n-step window: the tuple ``(s_t, R_t^n, s_{t+k}, γ^k·(1 − terminated))`` carrying its
    raw ``steps`` (states, actions, rewards, next_states) for a learning-time bonus."""

    steps: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]

    def __new__(cls, summary: tuple[int, float, int, float], steps: tuple) -> Window:
        window = super().__new__(cls, summary)
        window.steps = steps
        return window


class NStepWindow:
    """The FIFO cache of the Rainbow n-step buffer ("NBuffer", spec §3 item 4): each s_t of an
    episode becomes a :class:`Window` over k ≤ n steps, never crossing episodes; a time-limit
    cut is not termination (the window bootstraps)."""

    def __init__(self, n: int, gamma: float) -> None:
        self.n, self.gamma = int(n), float(gamma)
        self.pending: deque[tuple[int, int, float, int]] = deque()  # (s_t, a_t, r_{t+1}, s_{t+1})

    def push(
        self, state: int, reward: float, next_state: int, terminated: bool, action: int = -1
    ) -> list[Window]:
        """Add (s_t, a_t, r_{t+1}, s_{t+1}); return the windows that are complete now."""
        self.pending.append((int(state), int(action), float(reward), int(next_state)))
        if terminated:
            return self._flush(next_state, terminated=True)
        if len(self.pending) == self.n:
            window = self._window(next_state, 0.0)
            self.pending.popleft()
            return [window]
        return []

    def end_episode(self, last_state: int) -> list[Window]:
        """Windows still open when the episode is cut by the step limit (bootstrapped)."""
        return self._flush(last_state, terminated=False)

    def _window(self, last_state: int, terminated: float) -> Window:
        ret = 0.0
        for j, (_, _, r, _) in enumerate(self.pending):
            ret += self.gamma**j * r
        k = len(self.pending)
        states, actions, rewards, nexts = (np.asarray(c) for c in zip(*self.pending))
        summary = (self.pending[0][0], ret, int(last_state), self.gamma**k * (1.0 - terminated))
        return Window(summary, (states, actions, rewards.astype(np.float64), nexts))

    def _flush(self, last_state: int, terminated: bool) -> list[Window]:
        windows = []
        while self.pending:
            windows.append(self._window(last_state, float(terminated)))
            self.pending.popleft()
        return windows

    def state_dict(self) -> dict[str, Any]:
        return {"pending": list(self.pending)}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.pending = deque((int(s), int(a), float(r), int(s2)) for s, a, r, s2 in state["pending"])


class NStepBuffer(ReplayBuffer):
    """The NBuffer's replay part: a window's k ≤ n raw steps (padded to n), k, its last state
    and discount. R_t^n = Σ_{j<k} γ^j·(r_{t+j+1} + b(s, a, s')) is summed at sampling, so an
    intrinsic bonus b is the current module's; without one it is :class:`NStepWindow`'s sum."""

    def __init__(self, capacity: int, n: int, gamma: float) -> None:
        self.n = int(n)
        self.discounts = [float(gamma) ** j for j in range(self.n)]
        super().__init__(
            capacity,
            {
                "state": np.int64,
                "last_state": np.int64,
                "discount": np.float64,
                "k": np.int64,
                "step_state": (np.int64, (self.n,)),
                "step_action": (np.int64, (self.n,)),
                "step_reward": (np.float64, (self.n,)),
                "step_next": (np.int64, (self.n,)),
            },
        )

    def add_window(self, window: Window) -> None:
        s, _, last, discount = window
        k, i = window.steps[0].size, self.pos
        d = self.data
        d["state"][i], d["last_state"][i], d["discount"][i], d["k"][i] = s, last, discount, k
        for name, values in zip(("step_state", "step_action", "step_reward", "step_next"), window.steps):
            d[name][i, :k] = values
            d[name][i, k:] = 0  # a reused slot must not keep an older window's steps
        self.pos = (i + 1) % self.capacity
        self.size = min(self.size + 1, self.capacity)

    def returns(
        self, batch: dict[str, np.ndarray], bonus_fn: Any = None, extrinsic: bool = True
    ) -> np.ndarray:
        """R_t^n of a sampled batch, with ``bonus_fn(s, a, s')`` added to every real step;
        ``extrinsic=False``: of the bonus alone."""
        rewards = batch["step_reward"] if extrinsic else np.zeros_like(batch["step_reward"])
        if bonus_fn is not None:
            valid = np.arange(self.n) < batch["k"][:, None]  # padding gets no bonus
            rewards = rewards.copy()
            rewards[valid] += np.asarray(
                bonus_fn(batch["step_state"][valid], batch["step_action"][valid], batch["step_next"][valid]),
                dtype=np.float64,
            )
        ret = np.zeros(rewards.shape[0], dtype=np.float64)
        for j, g in enumerate(self.discounts):  # left to right, as NStepWindow sums
            ret = ret + g * rewards[:, j]
        return ret
