"""The archive's per-step shortcuts are exact: a new entry's priority equals
Archive.priority of what it stored, and scalar tree updates leave the same tree as
recomputing it from its leaves."""

from __future__ import annotations

import numpy as np

from dbql_cli.exploration.goexplore import Archive
from dbql_cli.exploration.sumtree import MinTree, SumTree


def test_new_entries_get_the_priority_of_their_stored_values():
    archive = Archive(300, return_weight=0.37, replay_penalty=0.5)
    rng = np.random.default_rng(7)
    for _ in range(60):
        node, start = -1, int(rng.integers(3))
        for _ in range(int(rng.integers(1, 12))):
            reward = float(rng.choice([-1.0, 0.0, 2.5, 100.0]))
            intrinsic = np.float32(rng.random()) if rng.random() < 0.3 else float(rng.random() - 0.2)
            node = archive.add(node, start, int(rng.integers(4)), int(rng.integers(30)), reward, intrinsic)
            assert archive.priorities.leaves[node] == archive.priority(node)
            if archive.children[node] == 0:
                assert archive.leaf_priorities.leaves[node] == archive.priority(node)
    assert archive.evictions > 0  # the eviction path ran too


def test_scalar_updates_leave_the_tree_its_leaves_define():
    rng = np.random.default_rng(8)
    for tree in (SumTree(1000), MinTree(1000)):
        for _ in range(3000):
            value = (
                float(rng.random()) if rng.random() < 0.9 else (0.0 if isinstance(tree, SumTree) else np.inf)
            )
            tree.update(int(rng.integers(1000)), value)
        rebuilt = type(tree)(1000)
        rebuilt.load_state_dict(tree.state_dict())  # recomputes every inner node from the leaves
        assert np.array_equal(rebuilt.nodes.view(np.uint64), tree.nodes.view(np.uint64))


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
        assert archive.priority(node) == max(archive.floor, 0.5 - 0.1 * 2)
        assert archive.priorities.leaves[node] == archive.priority(node)
    assert archive.leaf_priorities.leaves[leaf] == archive.priority(leaf)
    assert archive.leaf_priorities.leaves[inner] == np.inf  # an inner node is never evicted
    rebuilt = SumTree(50)
    rebuilt.load_state_dict(archive.priorities.state_dict())
    assert np.array_equal(rebuilt.nodes, archive.priorities.nodes)  # the root paths were updated
