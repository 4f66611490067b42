"""The TD targets (dbql_cli.agents.targets) against value iteration, brute force and the
thesis-style recursive reference (bench/reference_dbql.py)."""

from __future__ import annotations

import sys

import numpy as np
import pytest
import torch
from conftest import REPO

sys.path.insert(0, str(REPO))  # bench/ is not an installed package
from bench.reference_dbql import CompiledOracle, RecursiveDP  # noqa: E402
from dbql_cli.agents.targets import CacheStats, dp_targets, dqn_targets, sample_targets
from dbql_cli.envs.bellman import ValueFn, greedy_actions
from dbql_cli.envs.model import CompiledModel
from dbql_cli.envs.optimal import optimal_values
from dbql_cli.envs.registry import load_model
from dbql_cli.nn.modules import build_network
from dbql_cli.nn.networks import init_parameters, network_spec


@pytest.fixture(scope="module", params=["cdrive2", "cdrive3"])
def model(request):
    return load_model(request.param)


def random_value_net(model, seed: int, dtype: torch.dtype = torch.float32) -> torch.nn.Module:
    spec = network_spec("value", model.num_features, 1)
    params = init_parameters(spec, np.random.default_rng(seed))
    net = build_network(spec)
    net.load_state_dict({k: torch.from_numpy(v) for k, v in params.items()})
    net = net.to(dtype)
    with torch.no_grad():  # spread the outputs so that the max over actions matters
        net[-1].weight.mul_(30.0)
    return net


def value_function(net: torch.nn.Module, model) -> ValueFn:
    """V(s) of a torch value network on state indices, in the network's dtype (float64 in
    the exactness tests), returned as float64."""
    dtype = next(net.parameters()).dtype

    def value(states: np.ndarray) -> np.ndarray:
        if states.size == 0:
            return np.zeros(0)
        x = torch.from_numpy(np.ascontiguousarray(model.observe(states), dtype=np.float32)).to(dtype)
        with torch.no_grad():
            return net(x).squeeze(-1).double().numpy()

    return value


def zero(states: np.ndarray) -> np.ndarray:
    return np.zeros(np.size(states))


@pytest.mark.parametrize("n", [1, 2, 3])
def test_dp_target_with_zero_leaves_is_optimal_n_step_value(model, n):
    # V' ≡ 0 and γ = 1: DP(s, n) is the best expected return within n decisions.
    states = np.arange(model.num_states)
    expected = optimal_values(model, "return", horizon=n)
    np.testing.assert_allclose(dp_targets(states, zero, model, 1.0, n), expected, atol=1e-9)


@pytest.mark.parametrize("n", [1, 2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_batched_dp_equals_recursive_reference(model, n, seed):
    # float64 weights: batched and one-row forward passes then agree to ~1e-15, so the
    # comparison at 1e-6 tests the DP, not float32 rounding of the network.
    net = random_value_net(model, seed, torch.float64)
    rng = np.random.default_rng(seed)
    states = rng.choice(np.flatnonzero(~model.terminal), size=40)  # with repeats, as in a batch
    stats = CacheStats()
    batched = dp_targets(states, value_function(net, model), model, 0.99, n, stats=stats)
    reference = RecursiveDP(CompiledOracle(model), net, 0.99)
    recursive = reference.targets(states.tolist(), n)
    np.testing.assert_allclose(batched, recursive, atol=1e-6, rtol=0)
    # The unique-ing is exactly the memo of the recursion: same lookups, same computations.
    assert (stats.hits, stats.misses) == (reference.hits, reference.misses)


def test_dp_of_terminal_state_is_zero(model):
    terminal = np.flatnonzero(model.terminal)
    net = random_value_net(model, 0)
    assert np.all(dp_targets(terminal, value_function(net, model), model, 0.99, 2) == 0.0)


def figure_4_2_model() -> CompiledModel:
    """Thesis Fig. 4.2: action a → 100 w.p. 0.01 or 1 w.p. 0.99; a' → 10 w.p. 0.5 twice."""
    return CompiledModel(
        features=np.eye(5, dtype=np.float32),
        terminal=np.array([False, True, True, True, True]),
        goal=np.zeros(5, dtype=bool),
        entry_reward=np.array([0, 100, 1, 10, 10], dtype=np.float32),
        state_ptr=np.array([0, 2, 2, 2, 2, 2]),
        pair_action=np.array([0, 1], dtype=np.int32),
        pair_ptr=np.array([0, 2, 4]),
        out_next=np.array([1, 2, 3, 4], dtype=np.int32),
        out_prob=np.array([0.01, 0.99, 0.5, 0.5]),
        init_states=np.array([0], dtype=np.int32),
        init_probs=np.array([1.0]),
        feature_low=np.zeros(5, dtype=np.float32),
        feature_high=np.ones(5, dtype=np.float32),
        num_actions=2,
        feature_names=[f"x{i}" for i in range(5)],
        action_names=["a", "a'"],
    )


@pytest.mark.parametrize("n", [1, 2, 3])
def test_figure_4_2_dp_target_is_10(n):
    m = figure_4_2_model()
    assert dp_targets(np.array([0]), lambda s: np.full(np.size(s), 1e6), m, 0.9, n)[0] == pytest.approx(10.0)
    assert greedy_actions(np.array([0]), zero, m, 0.9)[0] == 1


def test_greedy_actions_of_a_batch_equal_one_state_at_a_time(model):
    net = random_value_net(model, 5)
    value = value_function(net, model)
    states = np.arange(model.num_states)
    batched = greedy_actions(states, value, model, 0.99)
    assert np.all((batched == -1) == model.terminal)
    live = np.flatnonzero(~model.terminal)
    one = np.array([greedy_actions(np.array([s]), value, model, 0.99)[0] for s in live])
    np.testing.assert_array_equal(one, batched[live])


def test_greedy_actions_of_terminal_states_only_are_minus_one(model):
    terminal = np.flatnonzero(model.terminal)
    assert np.all(greedy_actions(terminal[:1], zero, model, 0.99) == -1)
    assert np.all(greedy_actions(terminal, zero, model, 0.99) == -1)


def test_dqn_target_masks_unavailable_actions(model):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(model.num_states, model.num_actions)) * 10

    def q_fn(states):
        return q[states]

    nxt = rng.integers(0, model.num_states, size=50)
    done = model.terminal[nxt]
    rewards = model.entry_reward[nxt].astype(np.float64)
    y = dqn_targets(rewards, nxt, done, q_fn, model, 0.9)
    for i, s in enumerate(nxt):
        avail = np.flatnonzero(model.action_mask[s])
        expected = rewards[i] + (0.0 if done[i] or avail.size == 0 else 0.9 * q[s, avail].max())
        assert y[i] == pytest.approx(expected)


def test_sample_target_bootstraps_only_live_successors():
    v = np.array([1.0, 2.0, 3.0])
    y = sample_targets(np.array([1.0, 1.0]), np.array([1, 2]), np.array([False, True]), lambda s: v[s], 0.5)
    np.testing.assert_allclose(y, [1.0 + 0.5 * 2.0, 1.0])
    y = sample_targets(
        np.array([1.0, 1.0]),
        np.array([1, 2]),
        np.array([False, False]),
        lambda s: v[s],
        np.array([0.25, 0.125]),
    )
    np.testing.assert_allclose(y, [1.5, 1.375])
