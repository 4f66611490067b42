"""Stochastic Go-Explore (thesis §5.2–5.3, Alg. 5; spec §4): return to a promising
trajectory's end, then explore from there.

    episode start:  explore directly with probability 1 − ε (always while the archive
                    holds fewer than ``min_size`` entries); otherwise sample a stored
                    trajectory [(s0, a0, s1), …, (s_{n−1}, a_{n−1}, s_n)] ∝ priority and
                    *return*: replay a_k while the state reached equals the stored s_{k+1}
    derailment:     at the first mismatch (or at step 0 if the episode's random start state
                    is not s0) the return ends and ε-greedy exploration takes over
    while exploring: after every step the episode's trajectory so far enters the archive
                    with priority = intrinsic value of its last step (ICM/RND, the module of
                    the ``icm``/``rnd`` technique) + return term − replay penalty
    completed return: the replayed entry's priority is refreshed with the current module

Everything else — ε-greedy exploration, the curiosity module's training and its bonus in
the TD targets — is exactly the ``icm``/``rnd`` technique (``cfg.kind``), which this class
wraps: Go-Explore = that technique + the archive.

**The archive is a trie of trajectories in preallocated arrays.** An entry is a node
(parent entry, action, state reached); the trajectory it stands for is the path from its
depth-1 ancestor, whose start state s0 every node also records. Trajectories that share a
prefix share its nodes, so an entry costs O(1) memory however long its trajectory (≤ T),
and "add the trajectory so far" is one node per step. Re-walking a stored trajectory (same
s0, same actions and states) finds the existing nodes instead of duplicating them
(a dict from (parent, action, state) to node), and updates their priorities — the
thesis's "priorities of old entries encountered during an episode are updated".

**Memory bound and eviction.** At most ``capacity`` nodes (default 10^5). When the archive
is full, the entry with the lowest priority among the trie's leaves is evicted (a
:class:`MinTree` over leaves, O(log N)); only leaves can go because inner nodes are prefixes
of other entries. Goal trajectories carry the return term, so they are the last to go; the
episode's own current node is never a leaf at that moment (its new child is counted first).
Memory is therefore a constant: the arrays, two trees and the dict of ≤ capacity keys
(:meth:`Archive.memory_bytes`).

**Priorities.** p = max(floor, r_i + return_weight · max(G, 0) − replay_penalty · replays),
with r_i the intrinsic value of the entry's last step when it was last seen or refreshed,
G the trajectory's (undiscounted) return and ``replays`` the number of times it was
sampled for a return. The floor keeps every entry sampleable.
"""

from __future__ import annotations

import sys
from typing import Any

import numpy as np

from ..config import ExplorationConfig
from ..timers import Timers
from .base import Exploration
from .sumtree import MinTree, SumTree

PRIORITY_FLOOR = 1e-6
_ADD, _FOLLOW, _REFRESH = 0, 1, 2  # what a step does to the archive (GoExplore._steps)


class Archive:
    """Trajectories as trie nodes in a sum tree (see the module docstring)."""

    def __init__(
        self,
        capacity: int,
        *,
        return_weight: float = 0.01,
        replay_penalty: float = 0.0,
        floor: float = PRIORITY_FLOOR,
    ) -> None:
        self.capacity = int(capacity)
        self.return_weight, self.replay_penalty, self.floor = return_weight, replay_penalty, floor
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
        self.index: dict[int, int] = {}
        self.size = 0
        self.next_free = (
            0  # nodes [next_free, capacity) were never used (an evicted node's slot is reused at once)
        )
        self.evictions = 0

    def __len__(self) -> int:
        return self.size

    # -- priorities --------------------------------------------------------------------------

    def priority(self, node: int) -> float:
        value = (
            self.intrinsic[node]
            + self.return_weight * max(self.ret[node], 0.0)
            - self.replay_penalty * self.replays[node]
        )
        return max(self.floor, float(value))

    def _set_priority(self, node: int) -> None:
        p = self.priority(node)
        self.priorities.update(node, p)
        if self.children[node] == 0:
            self.leaf_priorities.update(node, p)

    def refresh(self, node: int, intrinsic: float) -> None:
        """A new intrinsic value of the entry's last step (re-visited or completed return)."""
        self.intrinsic[node] = intrinsic
        self._set_priority(node)

    def replayed(self, node: int) -> None:
        """Count a replay (the optional penalty lowers the priority)."""
        self.replays[node] += 1
        if self.replay_penalty:
            self._set_priority(node)

    # -- adding / evicting ---------------------------------------------------------------------

    @staticmethod
    def _key(parent: int, start: int, action: int, state: int) -> int:
        """(parent, action, state) packed into one int (a third of a tuple key's memory);
        depth-1 nodes are keyed by their start state, encoded as a negative parent."""
        head = parent if parent >= 0 else -1 - start
        return ((head + (1 << 62)) << 80) | (action << 48) | state

    def add(self, parent: int, start: int, action: int, state: int, reward: float, intrinsic: float) -> int:
        """The node of trajectory (parent's trajectory + (·, action, state)): an existing one
        gets the new intrinsic value, a new one is allocated (evicting if full)."""
        key = self._key(parent, start, action, state)
        node = self.index.get(key)
        if node is not None:
            self.refresh(node, intrinsic)
            return node
        if parent >= 0:
            # Count the child first: the parent is then no leaf and cannot be evicted now.
            children = self.children[parent] + 1
            self.children[parent] = children
            if children == 1:
                self.leaf_priorities.update(parent, np.inf)
            depth, ret = 1 + int(self.depth[parent]), reward + float(self.ret[parent])
        else:
            depth, ret = 1, reward + 0.0
        node = self._evict() if self.size >= self.capacity else self._fresh()
        self.parent[node], self.action[node], self.state[node] = parent, action, state
        self.start[node], self.depth[node], self.ret[node] = start, depth, ret
        intrinsic = float(intrinsic)  # as stored in (and read back from) the float64 array
        self.intrinsic[node], self.replays[node], self.children[node] = intrinsic, 0, 0
        self.live[node] = True
        self.index[key] = node
        self.size += 1
        # priority(node) from the values just stored (a new entry has no replays, no children)
        p = max(self.floor, intrinsic + self.return_weight * max(ret, 0.0) - self.replay_penalty * 0)
        self.priorities.update(node, p)
        self.leaf_priorities.update(node, p)
        return node

    def _fresh(self) -> int:
        node = self.next_free
        self.next_free += 1
        return node

    def _evict(self) -> int:
        """Remove the lowest-priority leaf; its slot is returned for the entry being added,
        which overwrites the slot's leaves in both trees (so they are not cleared here: the
        trees are functions of their leaves, and nothing reads them in between)."""
        node = self.leaf_priorities.argmin()
        parent = int(self.parent[node])
        del self.index[
            self._key(parent, int(self.start[node]), int(self.action[node]), int(self.state[node]))
        ]
        self.live[node] = False
        if parent >= 0:
            self.children[parent] -= 1
            if self.children[parent] == 0:
                self.leaf_priorities.update(parent, self.priority(parent))
        self.size -= 1
        self.evictions += 1
        return node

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
        """Bytes held by the archive: arrays + trees (fixed) + the key dict (≤ capacity)."""
        arrays = (
            self.parent,
            self.action,
            self.state,
            self.start,
            self.depth,
            self.ret,
            self.intrinsic,
            self.replays,
            self.children,
            self.live,
        )
        fixed = sum(a.nbytes for a in arrays) + self.priorities.nbytes + self.leaf_priorities.nbytes
        # Every key is a packed int of about the same size, every value a node index: O(1),
        # so summary.json can report it at every flush.
        per_entry = sys.getsizeof(self._key(self.capacity, 0, 0, 0)) + sys.getsizeof(self.capacity)
        keys = len(self.index) * per_entry
        return int(fixed + sys.getsizeof(self.index) + keys)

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
        self.size, self.next_free = int(state["size"]), int(state["next_free"])
        self.evictions = int(state["evictions"])
        live = np.flatnonzero(self.live)
        self.index = {
            self._key(int(self.parent[i]), int(self.start[i]), int(self.action[i]), int(self.state[i])): int(
                i
            )
            for i in live
        }


class GoExplore(Exploration):
    """``goexplore_icm`` / ``goexplore_rnd``: the ``icm``/``rnd`` technique + the archive."""

    name = "goexplore"
    #: the wrapped technique (``goexplore_<kind>``) → its class, filled in by the package
    inner_classes: dict[str, type[Exploration]] = {}

    def __init__(
        self,
        cfg: ExplorationConfig,
        model: Any,
        rng: np.random.Generator,
        timers: Timers | None = None,
        backprop: str = "numpy",
    ) -> None:
        super().__init__(cfg, model, rng, timers, backprop)
        self.name = str(cfg.name)
        self.kind = self.name.removeprefix("goexplore_")
        self.inner = self.inner_classes[self.kind](cfg, model, rng, self.timers, backprop)
        # The archive takes a step when the technique has scored its intrinsic value: at
        # once with train.backprop=torch, else in one batch at the module's next update or
        # at the episode's end (bonus.py), with the module the step saw — the values of
        # one call per step up to float32 rounding, without a forward pass per step. Until
        # then the step waits in ``_steps``; nothing reads the archive in between (it is
        # sampled at episode start, saved between episodes).
        self.inner.on_scored = self._archive_steps
        self.archive = Archive(
            int(cfg.capacity),
            return_weight=float(cfg.return_weight),
            replay_penalty=float(cfg.replay_penalty),
        )
        self.counts = {"returns": 0, "completed": 0, "derailments": 0, "derailed_at_start": 0}
        self._reset_episode(-1)

    def _reset_episode(self, start: int) -> None:
        self.start = start
        self.node = -1  # the archive node of the episode's trajectory so far (-1: empty)
        self.ret = 0.0
        self.plan: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # actions, states, nodes
        self.target = -1  # the sampled entry
        self.k = 0  # steps of the plan reproduced so far
        self.returned = self.derailed = False
        # steps not yet in the archive: (_ADD, action, state, reward) or (_FOLLOW | _REFRESH, node, 0, 0)
        self._steps: list[tuple[int, int, int, float]] = []

    # -- delegated to icm/rnd ---------------------------------------------------------------

    @property
    def epsilon(self) -> float:
        return self.inner.epsilon

    @property
    def bonus_fn(self):
        return self.inner.bonus_fn

    @property
    def module(self):
        return self.inner.module

    # -- the loop's hooks -------------------------------------------------------------------

    def start_episode(self, state: int) -> None:
        self.inner.start_episode(state)
        self._reset_episode(state)
        if len(self.archive) < int(self.cfg.min_size):
            return
        p_return = self.inner.epsilon if self.cfg.return_epsilon is None else float(self.cfg.return_epsilon)
        if self.rng.random() >= p_return:
            return  # explore directly (probability 1 − ε)
        self.target = self.archive.sample(self.rng)
        self.archive.replayed(self.target)
        self.returned = True
        self.counts["returns"] += 1
        start, actions, states, nodes = self.archive.path(self.target)
        if start != state:  # a random initial state other than the trajectory's s0
            self.derailed = True
            self.counts["derailments"] += 1
            self.counts["derailed_at_start"] += 1
            return
        self.plan = (actions, states, nodes)

    def select_action(self, agent: Any, state: int) -> int:
        if self.plan is not None:
            return int(self.plan[0][self.k])
        return self.inner.select_action(agent, state)

    def observe(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> float:
        self.ret += reward
        step = (_ADD, action, next_state, reward)  # exploring: the trajectory so far enters the archive
        if self.plan is not None:
            actions, states, nodes = self.plan
            if next_state == states[self.k]:
                node = int(nodes[self.k])
                self.k += 1
                step = (_FOLLOW, node, 0, 0.0)
                if self.k == actions.size:  # the stored trajectory's end: refresh, explore
                    step = (_REFRESH, node, 0, 0.0)
                    self.counts["completed"] += 1
                    self.plan = None
            else:
                self.derailed = True  # derailment: this step already starts a new trajectory
                self.counts["derailments"] += 1
                self.plan = None
        self._steps.append(step)  # before the technique's observe, which may score it
        r_i = self.inner.observe(state, action, reward, next_state, terminated)
        if not self.inner.defer:
            self._archive_steps((r_i,))
        return r_i

    def _archive_steps(self, rewards: np.ndarray | tuple[float, ...]) -> None:
        """Apply the waiting steps, in order, with their intrinsic values ``rewards``."""
        steps, self._steps = self._steps, []
        if len(steps) != len(rewards):
            raise RuntimeError(f"{len(rewards)} intrinsic values for {len(steps)} waiting archive steps")
        values = rewards.tolist() if isinstance(rewards, np.ndarray) else rewards
        archive, start, node = self.archive, self.start, self.node
        for (op, value, next_state, reward), r_i in zip(steps, values):
            if op == _ADD:
                node = archive.add(node, start, value, next_state, reward, r_i)
            else:
                node = value
                if op == _REFRESH:
                    archive.refresh(node, r_i)
        self.node = node

    def end_episode(self) -> None:
        self.inner.end_episode()

    def episode_intrinsic(self) -> float:
        return self.inner.episode_intrinsic()

    @property
    def return_length(self) -> int:
        return self.k

    def episode_stats(self) -> tuple[bool, int, bool]:
        return self.returned, self.k, self.derailed

    def stats(self) -> dict[str, Any]:
        return {"archive": {**self.archive.stats(), **self.counts}}

    # -- resume -------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "inner": self.inner.state_dict(),
            "archive": self.archive.state_dict(),
            "counts": dict(self.counts),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.inner.load_state_dict(state["inner"])
        self.archive.load_state_dict(state["archive"])
        self.counts = {k: int(v) for k, v in state["counts"].items()}
