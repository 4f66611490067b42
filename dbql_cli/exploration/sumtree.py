"""Sum and min trees (as in PER, Schaul et al. 2016) for the Go-Explore archive, on
preallocated arrays: node ``i`` has children ``2i`` and ``2i + 1``, the root is node 1,
leaf ``j`` is node ``size + j`` (``size``: the capacity rounded up to a power of two).

An update rewrites a leaf and *recomputes* (not increments) its path, so every inner node
is exactly left + right (or their minimum) of the current leaves: no drift over millions
of updates, and a tree is a function of its leaves. The root paths are numba kernels that
the archive's compiled steps call directly.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _sum_path(nodes, node, value):
    """Set ``nodes[node]`` and recompute the sums up to the root (parent = left + right)."""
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
            break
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


class _Tree:
    """The shared layout: ``nodes[1]`` is the root, the leaves start at ``nodes[size]``."""

    fill = 0.0

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"tree capacity must be >= 1, got {capacity}")
        self.capacity = int(capacity)
        self.size = 1 << (self.capacity - 1).bit_length()
        self.nodes = np.full(2 * self.size, self.fill)

    @property
    def leaves(self) -> np.ndarray:
        """The leaf values (a view; do not write into it)."""
        return self.nodes[self.size : self.size + self.capacity]

    def _node(self, index: int) -> int:
        if not 0 <= index < self.capacity:
            raise IndexError(f"tree index {index} out of range [0, {self.capacity})")
        return self.size + int(index)


class SumTree(_Tree):
    """Priorities ≥ 0; ``sample`` draws leaf ``j`` with probability ``p_j / total``."""

    def update(self, index: int, value: float) -> None:
        """Set a leaf and recompute its ancestors (O(log N))."""
        if not 0 <= value < np.inf:  # also rejects NaN
            raise ValueError("sum tree priorities must be finite and >= 0")
        _sum_path(self.nodes, self._node(index), float(value))

    @property
    def total(self) -> float:
        return float(self.nodes[1])

    def find(self, mass: float | np.ndarray) -> int | np.ndarray:
        """The leaf whose prefix-sum interval contains ``mass`` ∈ [0, total) (batched)."""
        masses = np.asarray(mass, dtype=np.float64)
        leaves = _find(self.nodes, self.size, masses.reshape(-1))
        return int(leaves[0]) if masses.ndim == 0 else leaves.reshape(masses.shape)

    def sample(self, rng: np.random.Generator, size: int | None = None) -> int | np.ndarray:
        """Leaf index (or ``size`` indices, with replacement) drawn ∝ priority."""
        if self.total <= 0:
            raise ValueError("cannot sample from a sum tree with total priority 0")
        return self.find(rng.random(size) * self.total)


class MinTree(_Tree):
    """Leaf values (``inf`` = not a candidate); ``argmin`` in O(log N)."""

    fill = np.inf

    def update(self, index: int, value: float) -> None:
        _min_path(self.nodes, self._node(index), float(value))

    def argmin(self) -> int:
        """The leftmost leaf holding the minimum (−1 when every leaf is ``inf``)."""
        return int(_leftmost_min(self.nodes, self.size)) if self.nodes[1] < np.inf else -1
