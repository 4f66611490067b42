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

The root paths (an update, a search, the eviction's argmin) are numba kernels on the node
array; the archive's compiled steps call them directly.
"""

from __future__ import annotations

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


@njit(cache=True)
def _find(nodes, size, masses):
    """The leaf of each mass: go right only when the mass lies beyond the left subtree and
    the right subtree has mass (rounding at the boundary must never select a zero leaf)."""
    leaves = np.empty(masses.size, dtype=np.int64)
    for i in range(masses.size):
        mass, node = masses[i], 1
        while node < size:
            left = 2 * node
            if mass >= nodes[left] and nodes[left + 1] > 0:
                mass, node = mass - nodes[left], left + 1
            else:
                node = left
        leaves[i] = node - size
    return leaves


def _leaf_count(capacity: int) -> int:
    if capacity < 1:
        raise ValueError(f"sum tree capacity must be >= 1, got {capacity}")
    return 1 << max(0, int(capacity - 1).bit_length())


class _Tree:
    """Shared layout: ``nodes[1]`` is the root, leaves start at ``nodes[size]``."""

    fill = 0.0
    _path = staticmethod(_sum_path)

    def __init__(self, capacity: int) -> None:
        self.capacity = int(capacity)
        self.size = _leaf_count(self.capacity)
        self.nodes = np.full(2 * self.size, self.fill, dtype=np.float64)
        # Compile (once per machine) or load the kernels now, not in a training step.
        scratch = np.zeros(4)
        _sum_path(scratch, 3, 0.0)
        _min_path(scratch, 3, 0.0)
        _leftmost_min(scratch, 2)
        _find(scratch, 2, np.zeros(1))

    @staticmethod
    def _combine(left: np.ndarray, right: np.ndarray) -> np.ndarray:
        return left + right

    def __getitem__(self, index: Any) -> Any:
        return self.nodes[self.size + np.asarray(index)]

    @property
    def leaves(self) -> np.ndarray:
        """The leaf values (a view; do not write into it)."""
        return self.nodes[self.size : self.size + self.capacity]

    def _check(self, values: np.ndarray) -> None:
        pass

    def update(self, index: int | np.ndarray, value: float | np.ndarray) -> None:
        """Set leaf value(s) and recompute their ancestors (O(k log N) for k leaves; for
        repeated indices the last write wins)."""
        index = np.atleast_1d(np.asarray(index, dtype=np.int64))
        values = np.broadcast_to(np.asarray(value, dtype=np.float64), index.shape)
        if index.size and (index.min() < 0 or index.max() >= self.capacity):
            raise IndexError(f"{type(self).__name__} index out of range [0, {self.capacity})")
        self._check(values)
        for i, v in zip(index.tolist(), values.tolist()):
            self._path(self.nodes, self.size + i, v)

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

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def _check(self, values: np.ndarray) -> None:
        if not np.all((values >= 0) & (values < np.inf)):  # also rejects NaN
            raise ValueError("sum tree priorities must be finite and >= 0")

    def find(self, mass: float | np.ndarray) -> int | np.ndarray:
        """The leaf whose prefix-sum interval contains ``mass`` ∈ [0, total) (batched)."""
        masses = np.asarray(mass, dtype=np.float64)
        leaves = _find(self.nodes, self.size, masses.reshape(-1))
        return int(leaves[0]) if masses.ndim == 0 else leaves.reshape(masses.shape)

    def sample(self, rng: np.random.Generator, size: int | None = None) -> int | np.ndarray:
        """Leaf index (or ``size`` indices, with replacement) drawn ∝ priority."""
        total = self.total
        if total <= 0:
            raise ValueError("cannot sample from a sum tree with total priority 0")
        return self.find(rng.random(size) * total)


class MinTree(_Tree):
    """Leaf values (``inf`` = not a candidate); ``argmin`` in O(log N)."""

    fill = np.inf
    _path = staticmethod(_min_path)
    _combine = staticmethod(np.minimum)

    def argmin(self) -> int:
        """The leftmost leaf holding the minimum (−1 when every leaf is ``inf``)."""
        if not np.isfinite(self.nodes[1]):
            return -1
        return int(_leftmost_min(self.nodes, self.size))
