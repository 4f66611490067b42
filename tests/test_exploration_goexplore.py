"""Stochastic Go-Explore (issue 8): the sum tree, the trajectory archive, return and
derailment, the memory bound, resume, and the episodes.csv columns."""

from __future__ import annotations

import gc
import json
import sys
import tracemalloc

import numpy as np
import pandas as pd
import pytest
import torch
from scipy import stats

from dbql_cli.cli import main
from dbql_cli.config import GoExploreICMConfig, GoExploreRNDConfig
from dbql_cli.envs import registry
from dbql_cli.exploration import build_exploration
from dbql_cli.exploration.archive import DROPPED
from dbql_cli.exploration.goexplore import Archive, GoExplore
from dbql_cli.exploration.sumtree import MinTree, SumTree
from dbql_cli.report.load import load
from dbql_cli.train import COLUMNS, Stepper


@pytest.fixture(autouse=True)
def _one_torch_thread():
    """Like ``dbql run`` (train.torch_threads=1): the curiosity module's small updates."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


# -- sum tree -------------------------------------------------------------------------------


def test_sum_tree_samples_proportionally_to_priority():
    rng = np.random.default_rng(0)
    n = 500
    priorities = rng.gamma(0.7, size=n)
    priorities[rng.choice(n, 50, replace=False)] = 0.0  # never drawn
    tree = SumTree(n)
    for i, p in enumerate(priorities):
        tree.update(i, p)
    draws = tree.sample(np.random.default_rng(1), 200_000)
    counts = np.bincount(draws, minlength=n)
    assert counts[priorities == 0].sum() == 0
    live = priorities > 0
    expected = priorities[live] / priorities.sum() * draws.size
    assert stats.chisquare(counts[live], expected).pvalue > 1e-3
    # a single draw is the batched draw of the same uniform number
    assert tree.sample(np.random.default_rng(1)) == tree.sample(np.random.default_rng(1), 1)[0]


def test_sum_tree_chi_square_detects_a_skewed_sampler():
    """The oracle can fail: sampling ∝ sqrt(priority) is rejected."""
    rng = np.random.default_rng(0)
    priorities = rng.gamma(0.7, size=300) + 1e-3
    skewed = SumTree(300)
    for i, p in enumerate(np.sqrt(priorities)):
        skewed.update(i, p)
    counts = np.bincount(skewed.sample(rng, 100_000), minlength=300)
    assert stats.chisquare(counts, priorities / priorities.sum() * 100_000).pvalue < 1e-6


def test_sum_tree_totals_and_search_against_a_cumulative_sum():
    rng = np.random.default_rng(2)
    n = 1000  # not a power of two
    tree, reference = SumTree(n), np.zeros(n)
    for _ in range(4000):
        i, p = int(rng.integers(n)), float(rng.random())
        tree.update(i, p)
        reference[i] = p
    assert tree.total == pytest.approx(reference.sum(), rel=1e-12)
    np.testing.assert_array_equal(tree.leaves, reference)
    for node in range(1, tree.size):  # every inner node is exactly left + right
        assert tree.nodes[node] == tree.nodes[2 * node] + tree.nodes[2 * node + 1]
    masses = rng.random(2000) * tree.total
    np.testing.assert_array_equal(
        tree.find(masses), np.minimum(np.searchsorted(np.cumsum(reference), masses, side="right"), n - 1)
    )
    with pytest.raises(ValueError):
        tree.update(0, -1.0)


def test_min_tree_argmin():
    rng = np.random.default_rng(3)
    tree, ref = MinTree(77), np.full(77, np.inf)
    assert tree.argmin() == -1
    for _ in range(300):
        i, v = int(rng.integers(77)), float(rng.random()) if rng.random() < 0.8 else np.inf
        tree.update(i, v)
        ref[i] = v
        assert tree.argmin() == (int(np.argmin(ref)) if np.isfinite(ref).any() else -1)


# -- the archive --------------------------------------------------------------------------


def _check_trie(archive: Archive) -> None:
    live = np.flatnonzero(archive.live)
    assert live.size == archive.size == int((archive.table >= 0).sum())
    # the index finds every live entry under its own key (evictions shifted probe runs back)
    for node in live:
        key = (
            int(archive.parent[node]),
            int(archive.start[node]),
            int(archive.action[node]),
            int(archive.state[node]),
        )
        assert archive.find(*key) == node
    parents = archive.parent[live]
    assert archive.live[parents[parents >= 0]].all()  # no entry lost a prefix
    counts = np.bincount(parents[parents >= 0], minlength=archive.capacity)
    np.testing.assert_array_equal(counts[live], archive.children[live])
    np.testing.assert_array_equal(archive.priorities.leaves[~archive.live], 0.0)


def _priority(archive: Archive, node: int) -> float:
    """The priority formula in Python (module docstring of archive.py)."""
    if archive.excluded[node]:
        return 0.0
    w, penalty, floor = archive.weights
    best = float(archive.best[node])
    return max(
        floor, float(archive.intrinsic[node]) + w * max(best, 0.0) - penalty * int(archive.replays[node])
    )


def test_archive_shares_prefixes_and_finds_existing_trajectories():
    archive = Archive(100, return_to_terminal=False)
    a = archive.add(-1, 7, 0, 8, 0.0, 0.5)
    b = archive.add(a, 7, 1, 9, 0.0, 0.4)
    c = archive.add(b, 7, 2, 10, 100.0, 0.3)
    assert archive.trajectory(c) == [(7, 0, 8), (8, 1, 9), (9, 2, 10)]
    assert archive.ret[c] == 100.0 and archive.depth[c] == 3
    assert archive.add(-1, 7, 0, 8, 0.0, 0.1) == a and archive.intrinsic[a] == 0.1  # same trajectory
    assert archive.add(-1, 6, 0, 8, 0.0, 0.1) != a  # another start state: another trajectory
    assert len(archive) == 4
    # priority: intrinsic + the return term of the best return reached through the entry
    assert archive.priorities.leaves[c] == pytest.approx(0.3 + 0.01 * 100.0)
    assert archive.priorities.leaves[a] == pytest.approx(0.1 + 0.01 * 100.0)
    _check_trie(archive)


def test_terminal_entries_are_no_return_targets_but_raise_their_prefixes():
    """return_to_terminal=false: an entry ending in a terminal state has priority 0 (never
    sampled, evicted first); its return G becomes B of every prefix it passed through that
    had a lower one. true (the default, the thesis) samples it like any entry, with B = its
    own return, and leaves the prefixes alone."""
    for literal in (False, True):
        archive = Archive(100, return_to_terminal=literal)
        path = [archive.add(-1, 0, 1, 1, 0.0, 0.2)]
        for k in range(2, 6):
            path.append(archive.add(path[-1], 0, 1, k, 0.0, 0.2))
        side = archive.add(path[1], 0, 2, 50, 0.0, 0.2)  # a branch off the path
        decoy = archive.add(side, 0, 3, 60, 1.0, 0.2, terminal=True)
        goal = archive.add(path[-1], 0, 1, 99, 100.0, 0.2, terminal=True)
        assert len(archive) == 8 and archive.state[goal] == 99 and archive.state[decoy] == 60
        assert archive.best[goal] == 100.0 and archive.best[decoy] == 1.0
        if literal:
            assert (archive.best[path] == 0.0).all() and archive.best[side] == 0.0
            assert archive.priorities.leaves[goal] == pytest.approx(0.2 + 0.01 * 100.0)
        else:
            assert list(archive.best[path]) == [100.0] * 5 and archive.best[side] == 1.0
            assert archive.priorities.leaves[goal] == archive.priorities.leaves[decoy] == 0.0
            assert archive.leaf_priorities.argmin() == decoy  # evicted first
            assert archive.priorities.leaves[path[0]] == pytest.approx(0.2 + 0.01 * 100.0)
        for node in range(archive.size):
            assert archive.priorities.leaves[node] == _priority(archive, node)
        _check_trie(archive)


def test_every_eviction_takes_the_lowest_priority_evictable_leaf():
    """A long run of random episodes (goal and decoy ends, replays, re-walks) through an
    archive of 64 nodes; on every eviction the victim is compared with a brute-force scan:
    the leftmost node of lowest priority among the leaves (no children) other than the
    episode's current node. The victim is the one node whose key changed."""
    capacity = 64
    archive = Archive(
        capacity, replay_penalty=0.01, return_to_terminal=False
    )  # terminal entries evicted first
    rng = np.random.default_rng(4)
    checked = 0
    for _ in range(800):
        node, start = -1, int(rng.integers(3))
        if archive.size and rng.random() < 0.3:
            archive.replayed(int(rng.integers(archive.size)))
        for _ in range(int(rng.integers(1, 30))):
            end = rng.random() < 0.05
            action, state, reward = int(rng.integers(3)), int(rng.integers(12)), 100.0 if end else 0.0
            size, evictions = archive.size, archive.evictions
            keys = np.stack([archive.parent, archive.start, archive.action, archive.state])[:, :size].copy()
            leaves = np.flatnonzero((archive.children[:size] == 0) & (np.arange(size) != node))
            w, penalty, floor = archive.weights
            p = archive.intrinsic + w * np.maximum(archive.best, 0.0) - penalty * archive.replays
            p = np.where(archive.excluded, 0.0, np.maximum(p, floor))
            expected = leaves[np.argmin(p[leaves])] if leaves.size else None  # the leftmost lowest
            intrinsic = float(rng.integers(1, 6)) / 10  # ties are common
            node = archive.add(node, start, action, state, reward, intrinsic, terminal=end)
            after = np.stack([archive.parent, archive.start, archive.action, archive.state])[:, :size]
            (changed,) = np.nonzero((keys != after).any(axis=0))
            if archive.evictions > evictions:
                assert changed.tolist() == [expected]
                checked += 1
            else:
                assert changed.size == 0
            assert archive.size <= capacity
            if end or node == DROPPED:
                break
    _check_trie(archive)
    assert checked > 1000, checked


def test_eviction_picks_neither_the_current_node_nor_an_inner_node_nor_a_later_tie():
    archive = Archive(6)
    inner = archive.add(-1, 0, 0, 1, 0.0, 0.001)  # lowest priority, but a prefix of others
    archive.add(inner, 0, 0, 2, 0.0, 0.2)
    victim = archive.add(inner, 0, 1, 3, 0.0, 0.05)  # the lowest leaf
    archive.add(inner, 0, 2, 4, 0.0, 0.05)  # as low, but to its right
    archive.add(inner, 0, 3, 5, 0.0, 0.3)
    current = archive.add(-1, 1, 0, 6, 0.0, 0.0)  # the episode's node: lower still, but it extends
    assert len(archive) == 6 and archive.children[current] == 0
    new = archive.add(current, 1, 0, 7, 0.0, 0.5)
    assert archive.evictions == 1 and new == victim and archive.find(inner, 0, 1, 3) == -1
    assert archive.find(-1, 1, 0, 6) == current and archive.trajectory(new) == [(1, 0, 6), (6, 0, 7)]
    _check_trie(archive)


def test_a_capacity_below_an_episode_stores_its_start_and_keeps_working():
    """All nodes on the episode's own path: the rest of the episode is not stored (no
    crash); the next episode evicts the path's leaf as usual."""
    archive = Archive(3)
    node = -1
    for k in range(10):
        node = archive.add(node, 0, 0, k, 0.0, 0.1)
    assert node == DROPPED and len(archive) == 3 and archive.stats()["dropped_steps"] == 7
    assert archive.trajectory(2) == [(0, 0, 0), (0, 0, 1), (1, 0, 2)]
    node = archive.add(-1, 5, 1, 1, 0.0, 0.1)
    assert archive.evictions == 1 and archive.trajectory(node) == [(5, 1, 1)]
    _check_trie(archive)


# -- return and derailment on real models -------------------------------------------------------


class RandomAgent:
    """Stands in for an agent: ε = 1 makes every exploring decision random anyway."""

    def __init__(self, model) -> None:
        self.model = model

    def greedy_action(self, state: int) -> int:
        raise AssertionError("ε = 1: the greedy action is never asked for")

    def action_mask(self, state: int) -> np.ndarray:
        return self.model.masks(np.asarray([state]))[0]


def _technique(model, **kw) -> GoExplore:
    cfg = GoExploreICMConfig(start=1.0, end=1.0, min_size=1, return_epsilon=1.0, **kw)
    return build_exploration(cfg, model, np.random.default_rng(5))


def _episode(ge: GoExplore, env: Stepper, start: int | None = None, steps: int = 100) -> list[tuple]:
    """The training loop's hooks (train.Trainer.run_episode) without an agent."""
    s = env.reset() if start is None else start
    ge.start_episode(s)
    path = []
    for _ in range(steps):
        if env.is_terminal(s):
            break
        a = ge.select_action(RandomAgent(env.model), s)
        s2, r = env.step(s, a)
        ge.observe(s, a, r, s2, env.is_terminal(s2))
        path.append((s, a, s2))
        s = s2
    ge.end_episode()
    return path


def test_return_reproduces_a_stored_trajectory_exactly_on_a_deterministic_model():
    model = registry.load_model("gridworld", noise=0.0)
    ge = _technique(model)
    env = Stepper(model, np.random.default_rng(6))
    _episode(ge, env, steps=30)
    archive = ge.archive
    deepest = int(np.argmax(np.where(archive.live, archive.depth, -1)))
    stored = archive.trajectory(deepest)
    assert len(stored) > 10
    for _ in range(5):
        archive.sample = lambda rng: deepest  # the entry to return to
        path = _episode(ge, env, steps=len(stored) + 5)
        assert path[: len(stored)] == stored
        assert ge.episode_stats() == (True, len(stored), False)
        assert archive.replays[deepest] >= 1
        # after the return, exploration extends the stored trajectory
        assert archive.parent[ge.node] >= 0 and archive.depth[ge.node] == len(stored) + 5


def test_return_detects_derailment_on_a_stochastic_model():
    model = registry.load_model("gridworld", noise=0.5)
    ge = _technique(model)
    env = Stepper(model, np.random.default_rng(7))
    _episode(ge, env, steps=40)
    archive = ge.archive
    deepest = int(np.argmax(np.where(archive.live, archive.depth, -1)))
    stored = archive.trajectory(deepest)
    outcomes = []
    for _ in range(30):
        archive.sample = lambda rng: deepest
        path = _episode(ge, env, steps=len(stored))
        returned, length, derailed = ge.episode_stats()
        # independent oracle: the first step whose state differs from the stored one
        mismatch = next((k for k, (p, q) in enumerate(zip(path, stored)) if p[2] != q[2]), None)
        assert path[:length] == stored[:length]  # the stored actions, while on the path
        if mismatch is None:
            assert (length, derailed) == (len(stored), False)
        else:
            assert (length, derailed) == (mismatch, True)
            assert path[mismatch][1] == stored[mismatch][1]  # the stored action was taken
        outcomes.append(derailed)
    assert any(outcomes)  # noise 0.5 over >5 steps derails


def test_archive_steps_scored_in_batches_equal_one_score_per_step():
    """The archive takes each step's intrinsic value when ICM scores it: in batches (at the
    module's updates and episode ends) by default, at once without deferral. Both give the
    same archive, the values up to float32 rounding."""
    model = registry.load_model("gridworld", noise=0.1)
    archives = []
    for defer in (True, False):
        ge = _technique(model)
        ge.inner.defer = defer
        env = Stepper(model, np.random.default_rng(11))
        paths = [_episode(ge, env, steps=37) for _ in range(40)]
        archives.append((ge.archive, ge.counts, paths))
    (batched, counts, paths), (per_step, counts_1, paths_1) = archives
    assert paths == paths_1
    assert counts == counts_1 and counts["returns"] > 20 and counts["completed"] > 0
    assert batched.size == per_step.size > 100
    for name in ("parent", "action", "state", "start", "depth", "ret", "replays", "children", "live"):
        np.testing.assert_array_equal(getattr(batched, name), getattr(per_step, name), err_msg=name)
    assert np.count_nonzero(batched.intrinsic) > 100
    np.testing.assert_allclose(batched.intrinsic, per_step.intrinsic, rtol=1e-5, atol=1e-8)


def test_a_random_start_state_is_a_derailment_at_step_0():
    model = registry.load_model("gridworld", noise=0.0)
    ge = _technique(model)
    env = Stepper(model, np.random.default_rng(8))
    first = _episode(ge, env, steps=10)
    s0 = first[0][0]
    other = first[-1][2] if first[-1][2] != s0 else first[1][2]
    archive = ge.archive
    target = int(np.argmax(np.where(archive.live, archive.depth, -1)))
    archive.sample = lambda rng: target
    path = _episode(ge, env, start=other, steps=3)
    assert ge.episode_stats() == (True, 0, True)
    assert ge.counts["derailed_at_start"] == 1
    node = archive.find(-1, other, path[0][1], path[0][2])
    assert archive.start[node] == other and archive.depth[node] == 1  # a trajectory from `other`


def test_goexplore_allocations_stay_bounded_as_episodes_grow():
    """Python allocations (tracemalloc: numpy's arrays included) of a full archive's run,
    technique and module included: after a warm-up, 250 more episodes hold no more memory
    than 50 do (a leak of 4 bytes per episode would show). A full collection before each
    reading empties the interpreter's free lists (tuples of each size, floats), which hold
    memory up to a bound that tracemalloc would count."""
    model = registry.load_model("gridworld")
    ge = build_exploration(
        GoExploreRNDConfig(capacity=300, start=1.0, end=1.0), model, np.random.default_rng(9)
    )
    env = Stepper(model, np.random.default_rng(10))
    for _ in range(250):  # the archive fills, every visited state's action list is cached
        _episode(ge, env, steps=25)
    assert len(ge.archive) == 300 and ge.archive.evictions > 0
    tracemalloc.start()
    try:
        held = []
        for episodes in (50, 250):
            for _ in range(episodes):
                _episode(ge, env, steps=25)
            gc.collect()
            held.append(tracemalloc.get_traced_memory()[0])
    finally:
        tracemalloc.stop()
    assert ge.archive.evictions > 5_000 and ge.counts["returns"] > 250
    assert held[0] < 20_000 and held[1] - held[0] < 1_000, held
    _check_trie(ge.archive)


def _recording(sample, into: list[int]):
    def recorded(rng):
        into.append(sample(rng))
        return into[-1]

    return recorded


def test_no_return_goes_to_a_terminal_entry_unless_return_to_terminal():
    """On the chain almost every random walk dies after a step or two: returned to, such an
    entry ends the episode at once (the thesis's behaviour, the default); with
    return_to_terminal=false no return goes there."""
    model = registry.load_model("chain")
    for literal in (False, True):
        ge = _technique(model, return_to_terminal=literal)
        env = Stepper(model, np.random.default_rng(12))
        targets: list[int] = []
        ge.archive.sample = _recording(ge.archive.sample, targets)
        explored_after_return = []
        for _ in range(300):
            path = _episode(ge, env)
            returned, k, derailed = ge.episode_stats()
            if returned and not derailed:
                explored_after_return.append(len(path) > k)
        terminal = model.is_terminal(ge.archive.state[np.asarray(targets)])
        stats = ge.stats()["archive"]
        assert stats["returns"] == len(targets) > 250
        assert stats["mean_replayed_length"] == pytest.approx(stats["replayed_steps"] / stats["returns"])
        if literal:
            assert terminal.mean() > 0.5 and not all(explored_after_return)
        else:
            assert not terminal.any() and stats["excluded"] > 0
            assert all(explored_after_return) and stats["completed"] > 100


def test_an_archive_of_terminal_entries_only_is_not_sampled():
    from dbql_cli.envs.generators import chain

    model = registry.load_model("chain")
    ge, s0 = _technique(model, return_to_terminal=False), int(model.init_states[0])
    wrong = (int(chain.keys()[0]) + 1) % chain.ACTIONS
    dead, reward = model.step_one(s0, wrong, np.random.default_rng(0))
    ge.start_episode(s0)
    ge.observe(s0, wrong, reward, dead, True)
    ge.end_episode()
    assert len(ge.archive) == 1 and ge.archive.excluded[0]
    ge.start_episode(s0)  # min_size 1 and ε = 1, but nothing to return to: explore
    assert ge.episode_stats() == (False, 0, False)


def test_a_capacity_below_an_episode_does_not_stop_training():
    ge = _technique(registry.load_model("gridworld"), capacity=3)
    env = Stepper(ge.model, np.random.default_rng(13))
    for _ in range(20):
        _episode(ge, env)
    assert len(ge.archive) == 3 and ge.stats()["archive"]["dropped_steps"] > 100


# -- the hard-exploration model --------------------------------------------------------------


def test_chain_is_a_combination_lock_with_one_hot_observations():
    from scipy.stats import binom

    from dbql_cli.dsmc.exact import exact
    from dbql_cli.envs.generators import chain
    from dbql_cli.envs.optimal import optimal_value

    model = registry.load_model("chain")
    L, k = chain.LENGTH, chain.ACTIONS
    assert model.num_states == L + 2 and model.num_actions == k  # positions 0..L and dead
    x = model.observe(np.arange(model.num_states))
    at = np.asarray([n.startswith("at_") for n in model.feature_names])
    np.testing.assert_array_equal(x[:, at].sum(axis=1), ~np.asarray(x[:, ~at][:, 0], bool))  # one-hot
    # best policy: every key; P[Binomial(T, 1 − noise) ≥ L] (a failed key just stays)
    assert optimal_value(model, "goal", 100) == pytest.approx(binom.sf(L - 1, 100, 0.95), abs=1e-9)
    # walking the keys reaches the goal (a failed key just stays) ...
    keys, rng = chain.keys(), np.random.default_rng(0)
    s = int(model.init_states[0])
    for p in range(L):
        s2, r = s, 0.0
        while s2 == s:
            s2, r = model.step_one(s, int(keys[p]), rng)
        s = s2
    assert model.is_goal(np.asarray([s]))[0] and r == 100.0
    # ... any wrong action ends the episode with the decoy reward, and a uniformly random
    # policy reaches the goal with probability ≈ (1/k)^L
    s0 = int(model.init_states[0])
    dead, decoy = model.step_one(s0, (int(keys[0]) + 1) % k, rng)
    assert (
        model.is_terminal(np.asarray([dead]))[0] and not model.is_goal(np.asarray([dead]))[0] and decoy == 1.0
    )
    wrong = np.where(model.terminal, -1, (int(keys[0]) + 1) % k)
    assert exact(model, wrong, 100).grp == 0.0


# -- the training loop: columns, summary, determinism, resume --------------------------------------


@pytest.fixture
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def _run(*args: str) -> None:
    assert main(["run", "env=gridworld", "train.progress=none", *args]) == 0


REPRODUCIBLE = [c for c in COLUMNS if c != "wall_time"]


@pytest.mark.parametrize(
    "agent",
    [["agent=dqn"], ["agent=dbql_s"], ["agent=dbql_s", "n=3"], ["agent=dbql"], ["agent=dbql_dp", "n=2"]],
    ids=lambda a: "-".join(x.split("=")[1] for x in a),
)
def test_goexplore_composes_with_every_agent_and_resumes_exactly(tmp_path, _in_tmp, agent):
    common = [
        *agent,
        "exploration=goexplore_icm",
        "exploration.min_size=5",
        "train.checkpoint_every_episodes=15",
    ]
    _run(*common, "train.episodes=30", "hydra.run.dir=whole")
    _run(*common, "train.episodes=15", "hydra.run.dir=half")
    assert main(["run", "--resume", str(tmp_path / "half"), "train.episodes=30"]) == 0
    whole, resumed = (pd.read_csv(tmp_path / d / "episodes.csv") for d in ("whole", "half"))
    assert list(whole.columns) == list(COLUMNS)
    pd.testing.assert_frame_equal(whole[REPRODUCIBLE], resumed[REPRODUCIBLE])
    assert whole["returned"].sum() > 0  # returns happened, in both halves
    a, b = (json.loads((tmp_path / d / "summary.json").read_text())["archive"] for d in ("whole", "half"))
    assert {k: v for k, v in a.items() if k != "memory_bytes"} == {
        k: v for k, v in b.items() if k != "memory_bytes"
    }


def test_goexplore_columns_and_summary_and_the_report_reads_runs_without_them(tmp_path, _in_tmp):
    _run("agent=dbql", "exploration=goexplore_rnd", "train.episodes=40", "hydra.run.dir=runs/ge")
    _run("agent=dbql", "exploration=egreedy", "train.episodes=5", "seed=2", "hydra.run.dir=runs/eg")
    ge = pd.read_csv(tmp_path / "runs" / "ge" / "episodes.csv")
    assert ge["returned"].sum() > 0 and ge["return_length"].max() > 0
    assert (ge.loc[ge["returned"] == 0, ["return_length", "derailed"]] == 0).all().all()
    assert (ge["derailed"] <= ge["returned"]).all()
    archive = json.loads((tmp_path / "runs" / "ge" / "summary.json").read_text())["archive"]
    assert archive["size"] > 50 and archive["returns"] == ge["returned"].sum()
    assert archive["derailments"] == ge["derailed"].sum() and archive["memory_bytes"] > 0
    old = tmp_path / "runs" / "eg" / "episodes.csv"
    eg = pd.read_csv(old)
    assert (eg[["returned", "return_length", "derailed"]] == 0).all().all()
    assert "archive" not in json.loads((tmp_path / "runs" / "eg" / "summary.json").read_text())
    # The report reads both, with the egreedy run's file as before issue 8 (no Go-Explore columns).
    eg.drop(columns=["returned", "return_length", "derailed"]).to_csv(old, index=False)
    loaded = load([tmp_path / "runs"])
    assert len(loaded.runs) == 2 and len(loaded.episodes) == 45 and not loaded.skipped


def test_invalid_goexplore_values_fail_with_one_line(tmp_path, _in_tmp, capsys):
    assert main(["run", "env=gridworld", "exploration=goexplore_icm", "exploration.min_size=0"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err[-1].endswith("invalid value exploration.min_size=0; allowed: an integer >= 1") or any(
        "exploration.min_size=0" in line for line in err
    )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(pytest.main([__file__, "-q"]))
