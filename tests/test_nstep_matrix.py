"""The matrix agent DBQL_M^n (spec §3.6, thesis Alg. 4): path enumeration against brute
force, its targets by hand, pruning, the intrinsic bonus and the path cache's bound."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_targets import figure_4_2_model, random_value_net, value_function

from dbql_cli.agents.buffers import PathCache
from dbql_cli.agents.targets import dp_targets, enumerate_paths, matrix_targets, path_bonus
from dbql_cli.envs.model import CompiledModel
from dbql_cli.envs.registry import load_model


@pytest.fixture(scope="module", params=["cdrive2", "gridworld"])
def model(request):
    return load_model(request.param)


def brute_force_paths(model, state: int, n: int, gamma: float, weighted: bool) -> list[tuple]:
    """Recursive enumeration over T(s) (the thesis's search tree): (R̂, C, leaf) per path."""
    out: list[tuple] = []

    def walk(s: int, k: int, prob: float, ret: float, steps: tuple) -> None:
        if k == n:
            out.append((ret, gamma**n * (prob if weighted else 1.0), s, steps))
            return
        for a, outcomes in model.transitions(s).items():
            for s2, p, r, terminal in outcomes:
                p2 = prob * p
                w = gamma**k * (p2 if weighted else 1.0)
                step = steps + ((s, a, s2, w),)
                if terminal:
                    out.append((ret + w * r, 0.0, s2, step))
                else:
                    walk(s2, k + 1, p2, ret + w * r, step)

    if not model.terminal[state]:
        walk(state, 0, 1.0, 0.0, ())
    return out


def as_multiset(rows) -> list[tuple]:
    return sorted((round(r, 9), round(c, 12), int(leaf)) for r, c, leaf in rows)


@pytest.mark.parametrize("weighted", [True, False])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_batched_enumeration_equals_brute_force(model, n, weighted):
    rng = np.random.default_rng(n)
    states = rng.choice(model.num_states, size=12)  # repeats and terminal states included
    paths = enumerate_paths(states, model, 0.9, n, weighted=weighted, steps=True)
    for b, s in enumerate(states):
        lo, hi = paths.ptr[b], paths.ptr[b + 1]
        expected = brute_force_paths(model, int(s), n, 0.9, weighted)
        got = zip(paths.ret[lo:hi], paths.coef[lo:hi], paths.leaf[lo:hi])
        assert as_multiset(got) == as_multiset((r, c, leaf) for r, c, leaf, _ in expected)
        # The per-step transitions (for an intrinsic bonus) are the paths' own steps.
        got_steps = sorted(
            tuple(
                (int(paths.step_state[i, k]), int(paths.step_action[i, k]), int(paths.step_next[i, k]),
                 round(float(paths.step_weight[i, k]), 12))
                for k in range(n) if paths.step_state[i, k] >= 0
            )
            for i in range(lo, hi)
        )  # fmt: skip
        want_steps = sorted(tuple((s0, a, s2, round(w, 12)) for s0, a, s2, w in st) for *_, st in expected)
        assert got_steps == want_steps


def test_a_roots_paths_do_not_depend_on_the_batch(model):
    alone = enumerate_paths(np.array([3]), model, 0.9, 2)
    batch = enumerate_paths(np.array([5, 3, 0, 3]), model, 0.9, 2)
    lo, hi = batch.ptr[1], batch.ptr[2]
    np.testing.assert_array_equal(batch.ret[lo:hi], alone.ret)
    np.testing.assert_array_equal(batch.leaf[lo:hi], alone.leaf)
    np.testing.assert_array_equal(batch.coef[lo:hi], alone.coef)


def test_figure_4_2_dp_10_unweighted_matrix_100_weighted_matrix_5():
    m = figure_4_2_model()
    s, v = np.array([0]), lambda x: np.full(np.size(x), 1e6)  # leaves are terminal: V unused
    assert dp_targets(s, v, m, 0.9, 1)[0] == pytest.approx(10.0)
    for n in (1, 2, 3):
        unweighted = enumerate_paths(s, m, 0.9, n, weighted=False)
        weighted = enumerate_paths(s, m, 0.9, n)
        assert matrix_targets(unweighted, v)[0] == pytest.approx(100.0)
        assert matrix_targets(weighted, v)[0] == pytest.approx(5.0)
        assert matrix_targets(enumerate_paths(s, m, 0.9, n, prune=True), v)[0] == pytest.approx(5.0)


def two_step_model() -> CompiledModel:
    """0 –a0→ {1 (p .5, r 0), 2 (p .5, goal +100)}; 0 –a1→ 3 (p 1, r 0);
    1 –a0→ 4 (bad, −20); 3 –a0→ {4 (p .2, −20), 5 (p .8, goal +100)}."""
    return CompiledModel(
        features=np.eye(6, dtype=np.float32),
        terminal=np.array([False, False, True, False, True, True]),
        goal=np.array([False, False, True, False, False, True]),
        entry_reward=np.array([0, 0, 100, 0, -20, 100], dtype=np.float32),
        state_ptr=np.array([0, 2, 3, 3, 4, 4, 4]),
        pair_action=np.array([0, 1, 0, 0], dtype=np.int32),
        pair_ptr=np.array([0, 2, 3, 4, 6]),
        out_next=np.array([1, 2, 3, 4, 4, 5], dtype=np.int32),
        out_prob=np.array([0.5, 0.5, 1.0, 1.0, 0.2, 0.8]),
        init_states=np.array([0], dtype=np.int32),
        init_probs=np.array([1.0]),
        feature_low=np.zeros(6, dtype=np.float32),
        feature_high=np.ones(6, dtype=np.float32),
        num_actions=2,
        feature_names=[f"x{i}" for i in range(6)],
        action_names=["a0", "a1"],
    )


def test_target_equals_max_over_paths_by_hand():
    m, s, g = two_step_model(), np.array([0]), 0.9
    zero = lambda x: np.zeros(np.size(x))  # noqa: E731
    ten = lambda x: np.full(np.size(x), 10.0)  # noqa: E731
    # n = 2, V' ≡ 0: paths 0→1→4: 0.9·0.5·(−20) = −9; 0→2: 0.5·100 = 50;
    # 0→3→4: 0.9·0.2·(−20) = −3.6; 0→3→5: 0.9·0.8·100 = 72.  max = 72.
    assert matrix_targets(enumerate_paths(s, m, g, 2), zero)[0] == pytest.approx(72.0)
    # Unweighted: −18, 100, −18, 90 → 100 (the overestimation).
    assert matrix_targets(enumerate_paths(s, m, g, 2, weighted=False), zero)[0] == pytest.approx(100.0)
    # n = 1, V' ≡ 10: 0→1: 0 + 0.9·0.5·10 = 4.5; 0→2: 50 (terminal, C = 0); 0→3: 0.9·10 = 9.
    assert matrix_targets(enumerate_paths(s, m, g, 1), ten)[0] == pytest.approx(50.0)
    assert matrix_targets(enumerate_paths(np.array([3]), m, g, 1), ten)[0] == pytest.approx(72.0 / 0.9)


@pytest.mark.parametrize("weighted", [True, False])
@pytest.mark.parametrize("n", [1, 2, 3])
def test_pruned_paths_give_the_same_targets(model, n, weighted):
    states = np.flatnonzero(~model.terminal)[:60]
    full = enumerate_paths(states, model, 0.99, n, weighted=weighted)
    pruned = enumerate_paths(states, model, 0.99, n, weighted=weighted, prune=True)
    assert pruned.ret.size <= full.ret.size
    if n > 1:
        assert pruned.ret.size < full.ret.size
    for seed in (0, 1):
        v = value_function(random_value_net(model, seed, torch.float64), model)
        np.testing.assert_allclose(matrix_targets(pruned, v), matrix_targets(full, v), rtol=0, atol=1e-9)


def test_bonus_enters_every_step_of_every_path(model):
    """R̂ with r + bonus(s, a, s') per step, against brute force with the bonus added."""
    rng = np.random.default_rng(0)
    table = rng.normal(size=(model.num_states, model.num_actions, model.num_states))

    def bonus_fn(s, a, s2):
        return table[s, a, s2]

    states = rng.choice(np.flatnonzero(~model.terminal), size=8)
    paths = enumerate_paths(states, model, 0.9, 2, steps=True)
    with_bonus = paths.ret + path_bonus(paths, bonus_fn)
    for b, s in enumerate(states):
        want = sorted(
            round(r + sum(w * table[s0, a, s2] for s0, a, s2, w in st), 9)
            for r, _, _, st in brute_force_paths(model, int(s), 2, 0.9, True)
        )
        assert sorted(np.round(with_bonus[paths.ptr[b] : paths.ptr[b + 1]], 9)) == want


def test_path_cache_respects_its_memory_bound(model):
    def build(states):
        return enumerate_paths(states, model, 0.99, 3, prune=True)

    states = np.flatnonzero(~model.terminal)
    unbounded = PathCache(1 << 40, build)
    one = build(states[:1])
    entry_bytes = one.ret.nbytes + one.coef.nbytes + one.leaf.nbytes
    limit = 5 * entry_bytes
    bounded = PathCache(limit, build)
    v = value_function(random_value_net(model, 0, torch.float64), model)
    rng = np.random.default_rng(0)
    for _ in range(20):
        batch = rng.choice(states, size=25)
        np.testing.assert_array_equal(
            matrix_targets(bounded.get(batch), v), matrix_targets(unbounded.get(batch), v)
        )
        assert bounded.bytes <= limit
    stats = bounded.as_dict()
    assert stats["bytes"] == sum(a.nbytes for e in bounded.entries.values() for a in e) <= limit
    assert stats["uncached"] > 0 and stats["entries"] < unbounded.as_dict()["entries"]
    assert unbounded.as_dict()["hit_rate"] > 0 and unbounded.as_dict()["uncached"] == 0
    # With every state prefetched at the first build, later batches are all hits.
    eager = PathCache(1 << 40, build)
    eager.get(states[:3], prefetch=states.tolist)
    eager.get(rng.choice(states, size=25))
    assert len(eager) == states.size and eager.builds == 1 and eager.hits == 25
    # Prefetching more states with a build stays within the bound too.
    prefetching = PathCache(limit, build)
    for _ in range(5):
        prefetching.get(rng.choice(states, size=25), prefetch=states.tolist)
        assert prefetching.bytes <= limit
    nothing = PathCache(0, build)
    nothing.get(states[:5], prefetch=states.tolist)  # full: no prefetch
    assert len(nothing) == 0 and nothing.bytes == 0 and nothing.uncached == 5


def test_agent_with_a_zero_bonus_learns_exactly_as_without(model):
    """The bonus path (every path with its steps, R̂ + Σ w·bonus at learning time) and the
    pruned no-bonus path give the same targets when the bonus is 0."""
    from dbql_cli.agents import build_agent
    from dbql_cli.config import AGENTS

    terms = []
    for bonus_fn in (None, lambda s, a, s2: np.zeros(np.size(s))):
        agent = build_agent(
            AGENTS["dbql_m"](batch_size=16), model, 2, np.random.default_rng(0), bonus_fn=bonus_fn
        )
        for s in np.flatnonzero(~model.terminal)[:40]:
            agent.remember(int(s), 0, 0.0, int(s), False)
        terms.append([term for _ in range(3) for term in agent.regressions()])
    assert len(terms[0]) == len(terms[1]) == 3
    for plain, zero_bonus in zip(*terms):
        np.testing.assert_array_equal(plain.states, zero_bonus.states)
        np.testing.assert_allclose(plain.targets, zero_bonus.targets, rtol=1e-6)


def test_dsmc_evaluates_a_dbql_m_checkpoint(tmp_path):
    from dbql_cli.dsmc.runner import evaluate_checkpoint
    from dbql_cli.jobs import train_in_process

    train_in_process(["env=cdrive2", "agent=dbql_m", "n=2", "train.episodes=30"], tmp_path / "run")
    ckpt = sorted((tmp_path / "run" / "checkpoints").iterdir())[-1]
    rows = evaluate_checkpoint(tmp_path / "run", ckpt, {"method": "exact", "horizons": [100]})
    assert len(rows) == 1 and 0.0 <= rows[0]["grp"] <= 1.0
