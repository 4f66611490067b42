"""Sum tree (Schaul et al. 2016, PER) for the Go-Explore archive: sampling proportional to
priority and O(log N) priority updates on preallocated NumPy arrays.

The tree is a complete binary tree over ``size`` leaves (capacity rounded up to a power of
two): node ``i`` has children ``2i`` and ``2i + 1``, the root is node 1, leaf ``j`` is
node ``size + j``. An update rewrites the leaf and *recomputes* (not increments) the sums on
its path, so every inner node is always exactly ``left + right`` of the current leaves:
no floating-point drift over millions of updates, and a tree rebuilt from its leaves (on
resume) is bit-identical to the one that was saved.

:class:`MinTree` is the same shape with ``min`` instead of ``+``; the archive uses it to
find the entry to evict (the lowest-priority leaf of its trie) in O(log N).

The per-step root paths (an update, the eviction's argmin) are numba kernels on the node
array: the same float operations in the same order as the Python loops they replace
(bit-identical trees), without an interpreted step per level.
"""

from __future__ import annotations

from array import array
from typing import Any

import numpy as np
from numba import njit


@njit(cache=True)
def _sum_path(nodes, node, value):
    """Set ``nodes[node]`` and recompute the sums up to the root: parent = left + right,
    with the path's child the running total (the additions nodes[2p] + nodes[2p + 1] make)."""
    nodes[node] = value
    total = value
    while node > 1:
        sibling = nodes[node ^ 1]
        total = total + sibling if node & 1 == 0 else sibling + total
        node >>= 1
        nodes[node] = total


@njit(cache=True)
def _min_path(nodes, node, value):
    """Set ``nodes[node]`` and the minima above it, up to the first that stays."""
    nodes[node] = value
    node >>= 1
    while node:
        left, right = nodes[2 * node], nodes[2 * node + 1]
        smaller = left if left <= right else right
        if nodes[node] == smaller:
            break  # the minimum above is unchanged
        nodes[node] = smaller
        node >>= 1


@njit(cache=True)
def _leftmost_min(nodes, size):
    node = 1
    while node < size:
        node = 2 * node if nodes[2 * node] <= nodes[2 * node + 1] else 2 * node + 1
    return node - size


def _leaf_count(capacity: int) -> int:
    if capacity < 1:
        raise ValueError(f"sum tree capacity must be >= 1, got {capacity}")
    return 1 << max(0, int(capacity - 1).bit_length())


class _Tree:
    """Shared layout: ``nodes[1]`` is the root, leaves start at ``nodes[size]``."""

    fill = 0.0

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.size = _leaf_count(self.capacity)
        self.depth = self.size.bit_length() - 1
        # One float64 buffer seen two ways: ``nodes`` (NumPy, for the batched operations)
        # and ``_store`` (an ``array.array``, whose items are read and written as Python
        # floats several times faster than NumPy scalars, for the per-step root paths).
        self._store = array("d", [self.fill]) * (2 * self.size)
        self.nodes = np.frombuffer(self._store, dtype=np.float64)
        self._load_kernels()

    @staticmethod
    def _load_kernels() -> None:
        """Compile (once per machine) or load the root-path kernels now, not in a training step."""
        scratch = np.zeros(4)
        _sum_path(scratch, 3, 0.0)
        _min_path(scratch, 3, 0.0)
        _leftmost_min(scratch, 2)

    @staticmethod
    def _combine(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def __getitem__(self, index: Any) -> Any:
        return self.nodes[self.size + np.asarray(index)]

    @property
    def leaves(self) -> np.ndarray:
        """The leaf values (a view; do not write into it)."""
        return self.nodes[self.size : self.size + self.capacity]

    def update(self, index: int | np.ndarray, value: float | np.ndarray) -> None:
        """Set leaf value(s) and recompute their ancestors (O(k log N) for k leaves)."""
        if type(index) is int:  # the archive's per-step calls: no array round trip
            self._update_one(index, float(value))
            return
        index = np.asarray(index, dtype=np.int64)
        if index.ndim == 0:
            self._update_one(int(index), float(value))
            return
        if index.size == 0:
            return
        if index.min() < 0 or index.max() >= self.capacity:
            raise IndexError(f"sum tree index out of range [0, {self.capacity})")
        # Last write wins for repeated indices (NumPy fancy assignment semantics).
        self.nodes[self.size + index] = np.broadcast_to(np.asarray(value, dtype=np.float64), index.shape)
        node = np.unique(self.size + index)
        for _ in range(self.depth):  # all leaves are at the same depth
            node = np.unique(node // 2)
            self.nodes[node] = self._combine(self.nodes[2 * node], self.nodes[2 * node + 1])

    def _update_one(self, index: int, value: float) -> None:
        raise NotImplementedError

    def rebuild(self) -> None:
        """Recompute every inner node from the leaves (bottom-up, level by level)."""
        lo = self.size
        while lo > 1:
            parents = np.arange(lo // 2, lo)
            self.nodes[parents] = self._combine(self.nodes[2 * parents], self.nodes[2 * parents + 1])
            lo //= 2

    def state_dict(self) -> dict[str, Any]:
        return {"capacity": self.capacity, "leaves": self.leaves.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["capacity"]) != self.capacity:
            raise ValueError(f"sum tree capacity {state['capacity']} != {self.capacity}")
        self.nodes[:] = self.fill
        self.nodes[self.size : self.size + self.capacity] = np.asarray(state["leaves"], dtype=np.float64)
        self.rebuild()

    @property
    def nbytes(self) -> int:
        return int(self.nodes.nbytes)


class SumTree(_Tree):
    """Priorities ≥ 0; ``sample`` draws leaf ``j`` with probability ``p_j / total``."""

    fill = 0.0

    @staticmethod
    def _combine(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        return left + right

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def update(self, index: int | np.ndarray, value: float | np.ndarray) -> None:
        if isinstance(value, float):
            if not 0.0 <= value < np.inf:  # also rejects NaN
                raise ValueError(f"sum tree priorities must be finite and >= 0, got {value}")
        elif np.any(np.asarray(value) < 0) or not np.all(np.isfinite(value)):
            raise ValueError("sum tree priorities must be finite and >= 0")
        super().update(index, value)

    def _update_one(self, index: int, value: float) -> None:
        # The archive's hot path (several updates per environment step): plain Python
        # floats along one root path, no NumPy ufunc calls.
        if not 0 <= index < self.capacity:
            raise IndexError(f"sum tree index {index} out of range [0, {self.capacity})")
        _sum_path(self.nodes, self.size + index, value)

    def find(self, mass: float | np.ndarray) -> int | np.ndarray:
        """The leaf whose prefix-sum interval contains ``mass`` ∈ [0, total) (batched)."""
        if isinstance(mass, float):
            return self._find_one(mass)
        mass = np.asarray(mass, dtype=np.float64)
        scalar = mass.ndim == 0
        mass = np.atleast_1d(mass).copy()
        nodes = self.nodes
        node = np.ones(mass.shape, dtype=np.int64)
        for _ in range(self.depth):
            left = 2 * node
            left_sum = nodes[left]
            # Go right only when the mass lies beyond the left subtree and the right subtree
            # has mass (rounding at the boundary must never select a zero-priority leaf).
            right = (mass >= left_sum) & (nodes[left + 1] > 0)
            mass = np.where(right, mass - left_sum, mass)
            node = np.where(right, left + 1, left)
        leaf = node - self.size
        return int(leaf[0]) if scalar else leaf

    def _find_one(self, mass: float) -> int:
        """:meth:`find` of one mass (a return's sample): the same steps on Python floats."""
        nodes, node = self._store, 1
        for _ in range(self.depth):
            left = 2 * node
            left_sum = nodes[left]
            if mass >= left_sum and nodes[left + 1] > 0:
                mass, node = mass - left_sum, left + 1
            else:
                node = left
        return node - self.size

    def sample(self, rng: np.random.Generator, size: int | None = None) -> int | np.ndarray:
        """Leaf index (or ``size`` indices, with replacement) drawn ∝ priority."""
        total = self.total
        if total <= 0:
            raise ValueError("cannot sample from a sum tree with total priority 0")
        return self.find(rng.random(size) * total)


class MinTree(_Tree):
    """Leaf values (``inf`` = not a candidate); ``argmin`` in O(log N)."""

    fill = np.inf

    @staticmethod
    def _combine(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        return np.minimum(left, right)

    def _update_one(self, index: int, value: float) -> None:
        if not 0 <= index < self.capacity:
            raise IndexError(f"min tree index {index} out of range [0, {self.capacity})")
        _min_path(self.nodes, self.size + index, value)

    @property
    def min(self) -> float:
        return float(self.nodes[1])

    def argmin(self) -> int:
        """The leftmost leaf holding the minimum (−1 when every leaf is ``inf``)."""
        if not np.isfinite(self._store[1]):
            return -1
        return int(_leftmost_min(self.nodes, self.size))
