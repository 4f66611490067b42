"""The Stochastic Go-Explore archive (thesis Alg. 5; spec §4): trajectories as trie nodes in
preallocated arrays, sampled ∝ priority from a sum tree; priorities, ``return_to_terminal``
and eviction of the lowest-priority leaf as docs/goexplore.md describes them ("The archive").

The steps run as numba kernels over the arrays. The index from (parent, s0, action, state)
to node is an open-addressing hash table of node numbers (linear probing, backward-shift
deletion: no tombstones, so probes stay short through millions of evictions); a slot's key
is read from the node it points to.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from .sumtree import MinTree, SumTree, _leftmost_min, _min_path, _sum_path

PRIORITY_FLOOR = 1e-6
#: what a step does to the archive (see archive_steps); END: an ADD that entered a terminal state
ADD, FOLLOW, REFRESH, END = 0, 1, 2, 3
DROPPED = -2  # the episode's node once its trajectory outgrew the archive
#: the rows of Archive.ints and Archive.floats
PARENT, ACTION, STATE, START, DEPTH, REPLAYS, CHILDREN, EXCLUDED = range(8)
RET, BEST, INTRINSIC = range(3)
_SIZE, _EVICTIONS, _DROPPED = range(3)  # Archive.counts

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xC2B2AE3D27D4EB4F)
_M3 = np.uint64(0x165667B19E3779F9)
_M4 = np.uint64(0xBF58476D1CE4E5B9)


@njit(cache=True)
def _home(ints, parent, start, action, state, mask):
    """Home slot of a key; a depth-1 node (no parent) hashes capacity + s0 as its parent."""
    head = parent if parent >= 0 else ints.shape[1] + start
    x = np.uint64(head) * _M1 ^ np.uint64(action) * _M2 ^ np.uint64(state) * _M3
    x ^= x >> np.uint64(31)
    x *= _M4
    x ^= x >> np.uint64(29)
    return np.int64(x & np.uint64(mask))


@njit(cache=True)
def _lookup(table, ints, parent, start, action, state):
    """(node, slot): the node keyed (parent, s0, action, state), or −1 and the empty slot
    where it would go."""
    mask = table.size - 1
    h = _home(ints, parent, start, action, state, mask)
    for _ in range(table.size):
        node = table[h]
        if node < 0:
            return -1, h
        if (
            ints[PARENT, node] == parent
            and ints[ACTION, node] == action
            and ints[STATE, node] == state
            and (parent >= 0 or ints[START, node] == start)
        ):
            return node, h
        h = (h + 1) & mask
    raise RuntimeError("archive index full: entries were not removed from it")


@njit(cache=True)
def _unindex(table, h, ints):
    """Empty slot ``h`` and shift back the entries of its probe run that may move into it."""
    mask = table.size - 1
    table[h] = -1
    j = h
    while True:
        j = (j + 1) & mask
        node = table[j]
        if node < 0:
            return
        home = _home(ints, ints[PARENT, node], ints[START, node], ints[ACTION, node], ints[STATE, node], mask)
        # the entry may fill the hole unless its home lies cyclically in (h, j]
        if (h < home <= j) if h <= j else (home > h or home <= j):
            continue
        table[h] = node
        table[j] = -1
        h = j


@njit(cache=True)
def priority_of(intrinsic, best, replays, return_weight, replay_penalty, floor):
    """max(floor, r_i + w·max(B, 0) − penalty·replays), in the float operations (and the
    ties) of Python's ``max``."""
    value = intrinsic + return_weight * (0.0 if 0.0 > best else best) - replay_penalty * replays
    return value if value > floor else floor


@njit(cache=True)
def _sync(node, ints, floats, sums, mins, weights):
    """Write the node's priority into the sum tree, and into the min tree if it is a leaf."""
    p = (
        0.0
        if ints[EXCLUDED, node]
        else priority_of(floats[INTRINSIC, node], floats[BEST, node], ints[REPLAYS, node], *weights)
    )
    if not p < np.inf:
        raise ValueError("archive priorities must be finite")
    _sum_path(sums, sums.size // 2 + node, p)
    _min_path(mins, mins.size // 2 + node, p if ints[CHILDREN, node] == 0 else np.inf)


@njit(cache=True)
def archive_steps(
    ops, values, next_states, rewards, intrinsics, start, node,
    ints, floats, sums, mins, table, counts, weights, return_to_terminal,
):  # fmt: skip
    """Apply a batch of an episode's steps, in order, from the episode's node ``node``;
    returns the node of its trajectory after them. Step i with intrinsic value
    ``intrinsics[i]`` is one of

    - ADD: the trajectory so far + (·, ``values[i]`` (action), ``next_states[i]``) with
      reward ``rewards[i]``: an existing node gets the new intrinsic value, a new one is
      allocated (evicting the lowest-priority leaf when full); END: the same into a
      terminal state (without ``return_to_terminal`` of priority 0: never sampled, evicted first);
    - FOLLOW: a replayed step; the trajectory's node is now ``values[i]``;
    - REFRESH: the replay's last step: as FOLLOW, and ``values[i]`` gets the new value.
    """
    capacity = ints.shape[1]
    for i in range(ops.size):
        op, r_i = ops[i], intrinsics[i]
        if op == FOLLOW or op == REFRESH:
            node = values[i]
            if op == REFRESH:
                floats[INTRINSIC, node] = r_i
                _sync(node, ints, floats, sums, mins, weights)
            continue
        if node == DROPPED:
            counts[_DROPPED] += 1
            continue
        parent, action, state = node, values[i], next_states[i]
        ret, depth = rewards[i] + 0.0, 1
        if parent >= 0:
            ret, depth = ret + floats[RET, parent], 1 + ints[DEPTH, parent]
        if not return_to_terminal:
            up = parent  # the return reached through each prefix
            while up >= 0 and floats[BEST, up] < ret:
                floats[BEST, up] = ret
                _sync(up, ints, floats, sums, mins, weights)
                up = ints[PARENT, up]
        found, h = _lookup(table, ints, parent, start, action, state)
        if found >= 0:  # the trajectory is stored: refresh its node
            node = found
            floats[INTRINSIC, node] = r_i
            _sync(node, ints, floats, sums, mins, weights)
            continue
        if parent >= 0:  # count the child first: the parent is then no leaf, never the victim
            ints[CHILDREN, parent] += 1
            _sync(parent, ints, floats, sums, mins, weights)
        if counts[_SIZE] < capacity:
            node = counts[_SIZE]
            counts[_SIZE] += 1
        else:
            node = _leftmost_min(mins, mins.size // 2) if mins[1] < np.inf else -1
            if node < 0:  # every node is on this episode's path: store no more of it
                if parent >= 0:
                    ints[CHILDREN, parent] -= 1
                    _sync(parent, ints, floats, sums, mins, weights)
                node = DROPPED
                counts[_DROPPED] += 1
                continue
            _, slot = _lookup(
                table, ints, ints[PARENT, node], ints[START, node], ints[ACTION, node], ints[STATE, node]
            )
            _unindex(table, slot, ints)
            up = ints[PARENT, node]
            if up >= 0:
                ints[CHILDREN, up] -= 1
                if ints[CHILDREN, up] == 0:
                    _sync(up, ints, floats, sums, mins, weights)
            counts[_EVICTIONS] += 1
            _, h = _lookup(table, ints, parent, start, action, state)  # the index changed
        # The slot's values (and its leaves in both trees) are overwritten.
        ints[PARENT, node], ints[ACTION, node], ints[STATE, node] = parent, action, state
        ints[START, node], ints[DEPTH, node], ints[REPLAYS, node], ints[CHILDREN, node] = start, depth, 0, 0
        ints[EXCLUDED, node] = op == END and not return_to_terminal
        floats[RET, node], floats[BEST, node], floats[INTRINSIC, node] = ret, ret, r_i
        table[h] = node
        _sync(node, ints, floats, sums, mins, weights)
    return node


@njit(cache=True)
def _restore(ints, floats, sums, mins, table, weights, size):
    """The trees and the index of nodes [0, size): functions of the node arrays."""
    sums[:], mins[:], table[:] = 0.0, np.inf, -1
    for node in range(size):
        _sync(node, ints, floats, sums, mins, weights)
        _, h = _lookup(
            table, ints, ints[PARENT, node], ints[START, node], ints[ACTION, node], ints[STATE, node]
        )
        table[h] = node


class Archive:
    """Trajectories as trie nodes in a sum tree (see the module docstring)."""

    INTS = ("parent", "action", "state", "start", "depth", "replays", "children", "excluded")
    FLOATS = ("ret", "best", "intrinsic")

    def __init__(
        self,
        capacity: int,
        *,
        return_weight: float = 0.01,
        replay_penalty: float = 0.0,
        return_to_terminal: bool = True,
        floor: float = PRIORITY_FLOOR,
    ) -> None:
        self.capacity = n = int(capacity)
        self.weights = (float(return_weight), float(replay_penalty), float(floor))
        self.return_to_terminal = bool(return_to_terminal)
        self.ints = np.zeros((len(self.INTS), n), dtype=np.int32)
        self.floats = np.zeros((len(self.FLOATS), n))
        for rows, names in ((self.ints, self.INTS), (self.floats, self.FLOATS)):
            for row, name in zip(rows, names):
                setattr(self, name, row)  # a view: archive.parent[node]
        self.priorities = SumTree(n)
        self.leaf_priorities = MinTree(n)  # the priorities of leaves, inf for inner nodes
        # node of each key, −1 = empty; a power of two ≥ 2·capacity slots (load ≤ ½)
        self.table = np.full(1 << (2 * n - 1).bit_length(), -1, dtype=np.int32)
        self.counts = np.zeros(3, dtype=np.int64)  # size, evictions, dropped steps
        self.trees = self.priorities.nodes, self.leaf_priorities.nodes
        # archive_steps' arguments after the steps: arrays updated in place, fixed settings
        self._state = (self.ints, self.floats, *self.trees, self.table, self.counts, self.weights)
        # Compile (once per machine) or load the kernels now, not in a training step.
        none = np.zeros(0, dtype=np.int64)
        self.apply(none, none, none, none, none, 0, -1)
        self.priorities.find(0.0)
        _sync(0, np.zeros((8, 1), np.int32), np.zeros((3, 1)), np.zeros(2), np.zeros(2), self.weights)

    def __len__(self) -> int:
        return self.size

    @property
    def size(self) -> int:
        return int(self.counts[_SIZE])

    @property
    def evictions(self) -> int:
        return int(self.counts[_EVICTIONS])

    @property
    def live(self) -> np.ndarray:
        return np.arange(self.capacity) < self.size

    def apply(self, ops, values, next_states, rewards, intrinsics, start: int, node: int) -> int:
        """:func:`archive_steps` on this archive (sequences of equal length)."""
        steps = [np.asarray(a, dtype=np.int64) for a in (ops, values, next_states)]
        steps += [np.asarray(a, dtype=np.float64) for a in (rewards, intrinsics)]
        return int(archive_steps(*steps, int(start), int(node), *self._state, self.return_to_terminal))

    def add(self, parent: int, start: int, action: int, state: int, reward: float, intrinsic: float,
            terminal: bool = False) -> int:  # fmt: skip
        """One ADD (END if ``terminal``) step from node ``parent``; returns the episode's node."""
        op = END if terminal else ADD
        return self.apply([op], [action], [state], [reward], [float(intrinsic)], start, parent)

    def find(self, parent: int, start: int, action: int, state: int) -> int:
        """The node of (parent's trajectory + (·, action, state)), −1 if not stored."""
        return int(_lookup(self.table, self.ints, parent, start, action, state)[0])

    def priority(self, node: int) -> float:
        values = float(self.intrinsic[node]), float(self.best[node]), int(self.replays[node])
        return 0.0 if self.excluded[node] else float(priority_of(*values, *self.weights))

    def replayed(self, node: int) -> None:
        """Count a replay (the optional penalty lowers the priority)."""
        self.replays[node] += 1
        _sync(node, self.ints, self.floats, *self.trees, self.weights)

    def sample(self, rng: np.random.Generator) -> int:
        return int(self.priorities.sample(rng))

    def path(self, node: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """(s0, actions a_0…a_{n−1}, states s_1…s_n, nodes of each prefix) of an entry."""
        nodes = np.empty(int(self.depth[node]), dtype=np.int64)
        for k in range(nodes.size - 1, -1, -1):
            nodes[k], node = node, int(self.parent[node])
        return int(self.start[nodes[0]]), self.action[nodes].astype(np.int64), self.state[nodes], nodes

    def trajectory(self, node: int) -> list[tuple[int, int, int]]:
        """The entry as the thesis writes it: [(s0, a0, s1), …, (s_{n−1}, a_{n−1}, s_n)]."""
        start, actions, states, _ = self.path(node)
        return list(zip([start, *states[:-1].tolist()], actions.tolist(), states.tolist()))

    def stats(self) -> dict[str, Any]:
        depth = self.depth[: self.size]
        arrays = (self.ints, self.floats, self.table, self.counts, *self.trees)
        return {
            "size": self.size,
            "capacity": self.capacity,
            "mean_length": float(depth.mean()) if depth.size else 0.0,
            "max_length": int(depth.max()) if depth.size else 0,
            "evictions": self.evictions,
            "dropped_steps": int(self.counts[_DROPPED]),
            "excluded": int(self.excluded[: self.size].sum()),  # terminal entries, no return targets
            "memory_bytes": int(sum(a.nbytes for a in arrays)),  # all allocated here
        }

    def state_dict(self) -> dict[str, Any]:
        return {"ints": self.ints.copy(), "floats": self.floats.copy(), "counts": self.counts.copy()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if state["ints"].shape != self.ints.shape:
            raise ValueError(f"archive capacity {state['ints'].shape[1]} in the snapshot != {self.capacity}")
        self.ints[:], self.floats[:], self.counts[:] = state["ints"], state["floats"], state["counts"]
        _restore(self.ints, self.floats, *self.trees, self.table, self.weights, self.size)
