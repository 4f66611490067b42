"""The archive's per-step shortcuts are exact: a new entry's priority equals
Archive.priority of what it stored, scalar tree updates leave the tree that its leaves
define, and a restored archive has the trees and index of the one that was saved."""

from __future__ import annotations

import numpy as np

from dbql_cli.exploration.goexplore import Archive
from dbql_cli.exploration.sumtree import MinTree, SumTree


def _random_archive(capacity: int, **kw) -> Archive:
    archive = Archive(capacity, **kw)
    rng = np.random.default_rng(7)
    for _ in range(60):
        node, start = -1, int(rng.integers(3))
        for _ in range(int(rng.integers(1, 12))):
            reward = float(rng.choice([-1.0, 0.0, 2.5, 100.0]))
            intrinsic = np.float32(rng.random()) if rng.random() < 0.3 else float(rng.random() - 0.2)
            action, state = int(rng.integers(4)), int(rng.integers(30))
            node = archive.add(node, start, action, state, reward, intrinsic, terminal=reward == 100.0)
            if node >= 0:
                assert archive.priorities.leaves[node] == archive.priority(node)
                if archive.children[node] == 0:
                    assert archive.leaf_priorities.leaves[node] == archive.priority(node)
        if archive.size and rng.random() < 0.3:
            archive.replayed(int(rng.integers(archive.size)))
    return archive


def test_new_entries_get_the_priority_of_their_stored_values():
    for literal in (False, True):
        archive = _random_archive(300, return_weight=0.37, replay_penalty=0.5, return_to_terminal=literal)
        assert archive.evictions > 0  # the eviction path ran too
        for node in range(archive.size):
            assert archive.priorities.leaves[node] == archive.priority(node)


def _bottom_up(leaves: np.ndarray, size: int, fill: float, combine) -> np.ndarray:
    """The tree of these leaves, computed level by level (an independent construction)."""
    nodes = np.full(2 * size, fill)
    nodes[size : size + leaves.size] = leaves
    lo = size
    while lo > 1:
        parents = np.arange(lo // 2, lo)
        nodes[parents] = combine(nodes[2 * parents], nodes[2 * parents + 1])
        lo //= 2
    return nodes


def test_scalar_updates_leave_the_tree_its_leaves_define():
    rng = np.random.default_rng(8)
    for tree, zero, combine in ((SumTree(1000), 0.0, np.add), (MinTree(1000), np.inf, np.minimum)):
        for _ in range(3000):
            tree.update(int(rng.integers(1000)), float(rng.random()) if rng.random() < 0.9 else zero)
        rebuilt = _bottom_up(tree.leaves, tree.size, zero, combine)
        assert np.array_equal(rebuilt.view(np.uint64), tree.nodes.view(np.uint64))


def test_a_restored_archive_has_the_saved_trees_and_answers():
    archive = _random_archive(200, return_weight=0.37, replay_penalty=0.5)
    restored = Archive(200, return_weight=0.37, replay_penalty=0.5)
    restored.load_state_dict(archive.state_dict())
    for tree in ("priorities", "leaf_priorities"):
        a, b = getattr(archive, tree).nodes, getattr(restored, tree).nodes
        assert np.array_equal(a.view(np.uint64), b.view(np.uint64)), tree
    for node in range(archive.size):
        key = (
            int(archive.parent[node]),
            int(archive.start[node]),
            int(archive.action[node]),
            int(archive.state[node]),
        )
        assert restored.find(*key) == node
    rng_a, rng_b = np.random.default_rng(1), np.random.default_rng(1)
    assert [archive.sample(rng_a) for _ in range(50)] == [restored.sample(rng_b) for _ in range(50)]


def test_scalar_find_equals_the_batched_search():
    rng = np.random.default_rng(9)
    tree = SumTree(300)
    priorities = rng.random(300)
    priorities[rng.choice(300, 60, replace=False)] = 0.0  # zero leaves must never be found
    for i, p in enumerate(priorities):
        tree.update(i, float(p))
    prefix = np.cumsum(priorities)
    # random masses, exact prefix-sum boundaries and the ends of the range
    masses = np.concatenate([rng.random(3000) * tree.total, prefix[:-1], [0.0, np.nextafter(tree.total, 0)]])
    batched = tree.find(masses)
    scalar = np.array([tree.find(float(m)) for m in masses])
    np.testing.assert_array_equal(scalar, batched)
    assert priorities[scalar].min() > 0


def test_a_replay_penalty_lowers_the_replayed_entrys_priority_in_both_trees():
    archive = Archive(50, return_weight=0.0, replay_penalty=0.1)
    inner = archive.add(-1, 0, 1, 5, 0.0, 0.5)
    leaf = archive.add(inner, 0, 2, 6, 0.0, 0.5)
    for node in (inner, leaf):
        archive.replayed(node)
        archive.replayed(node)
        assert archive.priority(node) == max(archive.weights[2], 0.5 - 0.1 * 2)
        assert archive.priorities.leaves[node] == archive.priority(node)
    assert archive.leaf_priorities.leaves[leaf] == archive.priority(leaf)
    assert archive.leaf_priorities.leaves[inner] == np.inf  # an inner node is never evicted
    rebuilt = _bottom_up(archive.priorities.leaves, archive.priorities.size, 0.0, np.add)
    assert np.array_equal(rebuilt, archive.priorities.nodes)  # the root paths were updated
