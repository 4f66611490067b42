"""The Stochastic Go-Explore archive (thesis Alg. 5; spec §4): trajectories as trie nodes
in preallocated arrays, sampled ∝ priority from a sum tree.

**A trie of trajectories.** An entry is a node (parent entry, action, state reached); the
trajectory it stands for is the path from its depth-1 ancestor, whose start state s0
every node also records. Trajectories that share a prefix share its nodes, so an entry
costs O(1) memory however long its trajectory (≤ T), and "add the trajectory so far" is
one node per step. Re-walking a stored trajectory (same s0, same actions and states) finds
the existing nodes instead of duplicating them and updates their priorities — the
thesis's "priorities of old entries encountered during an episode are updated".

**Memory bound and eviction.** At most ``capacity`` nodes (default 10^5). When the archive
is full, the entry with the lowest priority among the trie's leaves is evicted (a
:class:`MinTree` over leaves, O(log N)); only leaves can go because inner nodes are prefixes
of other entries. Goal trajectories carry the return term, so they are the last to go; the
episode's own current node is never a leaf at that moment (its new child is counted first).
Memory is a constant: the node arrays, two trees and the index (:meth:`Archive.memory_bytes`).

**Priorities.** p = max(floor, r_i + return_weight · max(G, 0) − replay_penalty · replays),
with r_i the intrinsic value of the entry's last step when it was last seen or refreshed,
G the trajectory's (undiscounted) return and ``replays`` the number of times it was
sampled for a return. The floor keeps every entry sampleable.

**Compiled steps.** The archive takes a step per environment step, so the steps run as
numba kernels over the arrays (``archive_steps``, a batch of steps per call). The index
from (parent, s0, action, state) to node is an open-addressing hash table of node numbers
in an array (linear probing, backward-shift deletion: no tombstones, so probes stay short
through millions of evictions); a slot's key is read from the node arrays it points to.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from .sumtree import MinTree, SumTree, _leftmost_min, _min_path, _sum_path

PRIORITY_FLOOR = 1e-6
ADD, FOLLOW, REFRESH = 0, 1, 2  # what a step does to the archive (see archive_steps)
_SIZE, _NEXT_FREE, _EVICTIONS = 0, 1, 2  # Archive.counts

_M1 = np.uint64(0x9E3779B97F4A7C15)
_M2 = np.uint64(0xC2B2AE3D27D4EB4F)
_M3 = np.uint64(0x165667B19E3779F9)
_M4 = np.uint64(0xBF58476D1CE4E5B9)


@njit(cache=True)
def _slot(head, action, state, mask):
    """Home slot of a key (``head``: the parent, or capacity + s0 for a depth-1 node)."""
    x = np.uint64(head) * _M1 ^ np.uint64(action) * _M2 ^ np.uint64(state) * _M3
    x ^= x >> np.uint64(31)
    x *= _M4
    x ^= x >> np.uint64(29)
    return np.int64(x & np.uint64(mask))


@njit(cache=True)
def _head(parent, start, capacity):
    return parent if parent >= 0 else capacity + start


@njit(cache=True)
def _lookup(table, parent, start, action, state, a_parent, a_start, a_action, a_state):
    """(node, slot): the node keyed (parent, s0, action, state), or −1 and the empty slot
    where it would go."""
    mask = table.size - 1
    h = _slot(_head(parent, start, a_parent.size), action, state, mask)
    for _ in range(table.size):
        node = table[h]
        if node < 0:
            return -1, h
        if (
            a_parent[node] == parent
            and a_action[node] == action
            and a_state[node] == state
            and (parent >= 0 or a_start[node] == start)
        ):
            return node, h
        h = (h + 1) & mask
    raise RuntimeError("archive index full: entries were not removed from it")


@njit(cache=True)
def _unindex(table, h, a_parent, a_start, a_action, a_state):
    """Empty slot ``h`` and shift back the entries of its probe run that may move into it."""
    mask, capacity = table.size - 1, a_parent.size
    table[h] = -1
    j = h
    while True:
        j = (j + 1) & mask
        node = table[j]
        if node < 0:
            return
        home = _slot(_head(a_parent[node], a_start[node], capacity), a_action[node], a_state[node], mask)
        # the entry may fill the hole unless its home lies cyclically in (h, j]
        if (h < home <= j) if h <= j else (home > h or home <= j):
            continue
        table[h] = node
        table[j] = -1
        h = j


@njit(cache=True)
def priority_of(intrinsic, ret, replays, return_weight, replay_penalty, floor):
    """max(floor, r_i + w·max(G, 0) − penalty·replays), in the float operations (and
    the ties) of Python's ``max``."""
    value = intrinsic + return_weight * (0.0 if 0.0 > ret else ret) - replay_penalty * replays
    return value if value > floor else floor


@njit(cache=True)
def _set_priority(node, p, children, sum_nodes, min_nodes):
    if not p < np.inf:
        raise ValueError("archive priorities must be finite")
    _sum_path(sum_nodes, sum_nodes.size // 2 + node, p)
    if children[node] == 0:
        _min_path(min_nodes, min_nodes.size // 2 + node, p)


@njit(cache=True)
def _refresh(node, r_i, a_ret, a_intrinsic, a_replays, a_children, sum_nodes, min_nodes, weights):
    """A stored entry's new intrinsic value and the priority that follows from it."""
    a_intrinsic[node] = r_i
    p = priority_of(r_i, a_ret[node], a_replays[node], *weights)
    _set_priority(node, p, a_children, sum_nodes, min_nodes)


@njit(cache=True)
def archive_steps(
    ops, values, next_states, rewards, intrinsics, start, node,
    a_parent, a_action, a_state, a_start, a_depth, a_ret, a_intrinsic, a_replays, a_children, a_live,
    sum_nodes, min_nodes, table, counts, return_weight, replay_penalty, floor,
):  # fmt: skip
    """Apply a batch of an episode's steps, in order, from the episode's node ``node``;
    returns the node of its trajectory after them. Step i with intrinsic value
    ``intrinsics[i]`` is one of

    - ADD: the trajectory so far + (·, ``values[i]`` (action), ``next_states[i]``) with
      reward ``rewards[i]``: an existing node gets the new intrinsic value, a new one is
      allocated (evicting the lowest-priority leaf when full);
    - FOLLOW: a replayed step; the trajectory's node is now ``values[i]``;
    - REFRESH: the replay's last step: as FOLLOW, and ``values[i]`` gets the new value.
    """
    capacity, weights = a_parent.size, (return_weight, replay_penalty, floor)
    for i in range(ops.size):
        r_i = intrinsics[i]
        if ops[i] != ADD:
            node = values[i]
            if ops[i] == REFRESH:
                _refresh(node, r_i, a_ret, a_intrinsic, a_replays, a_children, sum_nodes, min_nodes, weights)
            continue
        parent, action, state, reward = node, values[i], next_states[i], rewards[i]
        found, h = _lookup(table, parent, start, action, state, a_parent, a_start, a_action, a_state)
        if found >= 0:  # the trajectory is stored: refresh its node
            _refresh(found, r_i, a_ret, a_intrinsic, a_replays, a_children, sum_nodes, min_nodes, weights)
            node = found
            continue
        if parent >= 0:
            # Count the child first: the parent is then no leaf and cannot be evicted now.
            a_children[parent] += 1
            if a_children[parent] == 1:
                _min_path(min_nodes, min_nodes.size // 2 + parent, np.inf)
            depth, ret = 1 + a_depth[parent], reward + a_ret[parent]
        else:
            depth, ret = 1, reward + 0.0
        if counts[_SIZE] >= capacity:
            node = _leftmost_min(min_nodes, min_nodes.size // 2)
            if node < 0 or not min_nodes[1] < np.inf:
                raise RuntimeError("archive full without an evictable leaf")
            _, slot = _lookup(
                table, a_parent[node], a_start[node], a_action[node], a_state[node],
                a_parent, a_start, a_action, a_state,
            )  # fmt: skip
            _unindex(table, slot, a_parent, a_start, a_action, a_state)
            a_live[node] = False
            up = a_parent[node]
            if up >= 0:
                a_children[up] -= 1
                if a_children[up] == 0:
                    p = priority_of(a_intrinsic[up], a_ret[up], a_replays[up], *weights)
                    _min_path(min_nodes, min_nodes.size // 2 + up, p)
            counts[_SIZE] -= 1
            counts[_EVICTIONS] += 1
            # The evicted slot goes to the new entry, which overwrites its leaves in both
            # trees (the trees are functions of their leaves; nothing reads them between).
            _, h = _lookup(table, parent, start, action, state, a_parent, a_start, a_action, a_state)
        else:
            node = counts[_NEXT_FREE]
            counts[_NEXT_FREE] += 1
        a_parent[node], a_action[node], a_state[node] = parent, action, state
        a_start[node], a_depth[node], a_ret[node] = start, depth, ret
        a_intrinsic[node], a_replays[node], a_children[node] = r_i, 0, 0
        a_live[node] = True
        table[h] = node
        counts[_SIZE] += 1
        _set_priority(node, priority_of(r_i, ret, 0, *weights), a_children, sum_nodes, min_nodes)
    return node


@njit(cache=True)
def _index_all(table, nodes, a_parent, a_start, a_action, a_state):
    table[:] = -1
    for node in nodes:
        _, h = _lookup(table, a_parent[node], a_start[node], a_action[node], a_state[node],
                       a_parent, a_start, a_action, a_state)  # fmt: skip
        table[h] = node


class Archive:
    """Trajectories as trie nodes in a sum tree (see the module docstring)."""

    _ARRAYS = (
        "parent",
        "action",
        "state",
        "start",
        "depth",
        "ret",
        "intrinsic",
        "replays",
        "children",
        "live",
    )

    def __init__(
        self,
        capacity: int,
        *,
        return_weight: float = 0.01,
        replay_penalty: float = 0.0,
        floor: float = PRIORITY_FLOOR,
    ) -> None:
        self.capacity = int(capacity)
        self.return_weight, self.replay_penalty, self.floor = (
            float(return_weight),
            float(replay_penalty),
            float(floor),
        )
        n = self.capacity
        self.parent = np.full(n, -1, dtype=np.int32)  # -1: first step of a trajectory
        self.action = np.zeros(n, dtype=np.int32)
        self.state = np.zeros(n, dtype=np.int32)  # the state the last step reached
        self.start = np.zeros(n, dtype=np.int32)  # s0 of the trajectory
        self.depth = np.zeros(n, dtype=np.int32)  # number of steps
        self.ret = np.zeros(n, dtype=np.float64)  # undiscounted return of the trajectory
        self.intrinsic = np.zeros(n, dtype=np.float64)
        self.replays = np.zeros(n, dtype=np.int32)
        self.children = np.zeros(n, dtype=np.int32)
        self.live = np.zeros(n, dtype=bool)
        self.priorities = SumTree(n)
        self.leaf_priorities = MinTree(n)  # priority of leaves, inf for inner/free nodes
        # node of each key, −1 = empty; a power of two ≥ 2·capacity slots (load ≤ ½)
        self.table = np.full(1 << (2 * n - 1).bit_length(), -1, dtype=np.int32)
        # size, next_free (nodes [next_free, capacity) were never used), evictions
        self.counts = np.zeros(3, dtype=np.int64)
        # Compile (once per machine) or load the kernels now, not in a training step.
        none, nothing = np.zeros(0, dtype=np.int64), np.zeros(0)
        self.apply(none, none, none, nothing, nothing, 0, -1)
        self.find(-1, 0, 0, 0)
        self.priority(0)

    def __len__(self) -> int:
        return self.size

    @property
    def size(self) -> int:
        return int(self.counts[_SIZE])

    @property
    def next_free(self) -> int:
        return int(self.counts[_NEXT_FREE])

    @property
    def evictions(self) -> int:
        return int(self.counts[_EVICTIONS])

    # -- steps ------------------------------------------------------------------------------

    def apply(
        self,
        ops: np.ndarray,
        values: np.ndarray,
        next_states: np.ndarray,
        rewards: np.ndarray,
        intrinsics: np.ndarray,
        start: int,
        node: int,
    ) -> int:
        """:func:`archive_steps` on this archive (arrays of equal length; an empty batch is
        a no-op that compiles or loads the kernels)."""
        return int(
            archive_steps(
                np.asarray(ops, dtype=np.int64),
                np.asarray(values, dtype=np.int64),
                np.asarray(next_states, dtype=np.int64),
                np.asarray(rewards, dtype=np.float64),
                np.asarray(intrinsics, dtype=np.float64),
                int(start),
                int(node),
                *(getattr(self, name) for name in self._ARRAYS),
                self.priorities.nodes,
                self.leaf_priorities.nodes,
                self.table,
                self.counts,
                self.return_weight,
                self.replay_penalty,
                self.floor,
            )
        )

    def add(self, parent: int, start: int, action: int, state: int, reward: float, intrinsic: float) -> int:
        """The node of trajectory (parent's trajectory + (·, action, state)): an existing one
        gets the new intrinsic value, a new one is allocated (evicting if full)."""
        return self.apply([ADD], [action], [state], [reward], [float(intrinsic)], start, parent)

    def find(self, parent: int, start: int, action: int, state: int) -> int:
        """The node of (parent's trajectory + (·, action, state)), −1 if not stored."""
        node, _ = _lookup(
            self.table, parent, start, action, state, self.parent, self.start, self.action, self.state
        )
        return int(node)

    # -- priorities --------------------------------------------------------------------------

    def priority(self, node: int) -> float:
        return float(
            priority_of(
                float(self.intrinsic[node]),
                float(self.ret[node]),
                int(self.replays[node]),
                self.return_weight,
                self.replay_penalty,
                self.floor,
            )
        )

    def replayed(self, node: int) -> None:
        """Count a replay (the optional penalty lowers the priority)."""
        self.replays[node] += 1
        if self.replay_penalty:
            _set_priority(
                node, self.priority(node), self.children, self.priorities.nodes, self.leaf_priorities.nodes
            )

    # -- reading ----------------------------------------------------------------------------

    def sample(self, rng: np.random.Generator) -> int:
        return int(self.priorities.sample(rng))

    def path(self, node: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        """(s0, actions a_0…a_{n−1}, states s_1…s_n, nodes of each prefix) of an entry."""
        depth = int(self.depth[node])
        nodes = np.empty(depth, dtype=np.int64)
        for k in range(depth - 1, -1, -1):
            nodes[k] = node
            node = int(self.parent[node])
        return int(self.start[nodes[0]]), self.action[nodes].astype(np.int64), self.state[nodes], nodes

    def trajectory(self, node: int) -> list[tuple[int, int, int]]:
        """The entry as the thesis writes it: [(s0, a0, s1), …, (s_{n−1}, a_{n−1}, s_n)]."""
        start, actions, states, _ = self.path(node)
        before = [start, *states[:-1].tolist()]
        return [(int(s), int(a), int(s2)) for s, a, s2 in zip(before, actions, states)]

    def memory_bytes(self) -> int:
        """Bytes held by the archive: node arrays, trees and index, all fixed at construction."""
        arrays = [getattr(self, name) for name in self._ARRAYS] + [self.table, self.counts]
        return int(sum(a.nbytes for a in arrays) + self.priorities.nbytes + self.leaf_priorities.nbytes)

    def stats(self) -> dict[str, Any]:
        depth = self.depth[self.live]
        return {
            "size": self.size,
            "capacity": self.capacity,
            "mean_length": float(depth.mean()) if depth.size else 0.0,
            "max_length": int(depth.max()) if depth.size else 0,
            "evictions": self.evictions,
            "memory_bytes": self.memory_bytes(),
        }

    # -- resume -------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {name: getattr(self, name).copy() for name in self._ARRAYS}
        state.update(
            priorities=self.priorities.state_dict(),
            leaf_priorities=self.leaf_priorities.state_dict(),
            size=self.size,
            next_free=self.next_free,
            evictions=self.evictions,
        )
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        if int(state["priorities"]["capacity"]) != self.capacity:
            raise ValueError(
                f"archive capacity {state['priorities']['capacity']} in the snapshot != {self.capacity}"
            )
        for name in self._ARRAYS:
            getattr(self, name)[:] = state[name]
        self.priorities.load_state_dict(state["priorities"])
        self.leaf_priorities.load_state_dict(state["leaf_priorities"])
        self.counts[:] = (int(state["size"]), int(state["next_free"]), int(state["evictions"]))
        # The index is a function of the live nodes (its layout may differ, its answers not).
        _index_all(self.table, np.flatnonzero(self.live), self.parent, self.start, self.action, self.state)
