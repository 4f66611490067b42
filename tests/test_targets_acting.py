"""greedy_action's per-state shortcuts (cached feature rows, no ``where`` without terminal
successors, no per-pair sum for single-outcome actions) against the plain formula on the
state's CSR slices: the same action for every state, ties included."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dbql_cli.agents.networks import mlp
from dbql_cli.agents.targets import greedy_action, numpy_value_function
from dbql_cli.envs.registry import load_model


def plain_greedy_action(state: int, value_fn, model, gamma: float) -> int:
    """argmax_a Σ p·[r + γ·V(s')] from the CSR slices, every operation spelled out."""
    p0, p1 = model.state_ptr[state], model.state_ptr[state + 1]
    if p0 == p1:
        return -1
    o0, o1 = model.pair_ptr[p0], model.pair_ptr[p1]
    nxt = model.out_next[o0:o1]
    cont = np.where(model.terminal[nxt], 0.0, value_fn(nxt))
    q = np.add.reduceat(
        model.out_prob[o0:o1] * (model.out_reward[o0:o1] + gamma * cont), model.pair_ptr[p0:p1] - o0
    )
    return int(model.pair_action[p0:p1][int(np.argmax(q))])


@pytest.fixture(scope="module", params=["cdrive2", "gridworld", "chain"])
def model(request):
    return load_model(request.param)


def test_the_models_have_the_cases_the_shortcuts_take():
    # Single-outcome and stochastic actions, states with and without terminal successors.
    models = [load_model(name) for name in ("cdrive2", "gridworld", "chain")]
    counts = np.concatenate([np.diff(m.pair_ptr) for m in models])
    assert (counts == 1).any() and (counts > 1).any()
    for m in models:
        assert m.terminal[m.out_next].any() and (~m.terminal[m.out_next]).any()


@pytest.mark.parametrize("seed", [0, 1])
def test_greedy_action_equals_the_plain_formula(model, seed):
    torch.manual_seed(seed)
    net = mlp(model.num_features, 1)
    with torch.no_grad():
        net[-1].weight.mul_(30.0)
    v_np = numpy_value_function(net, model)
    cache: dict = {}
    for s in range(model.num_states):
        expected = plain_greedy_action(s, v_np, model, 0.99)
        assert greedy_action(s, v_np, model, 0.99, cache) == expected
        assert greedy_action(s, v_np, model, 0.99, cache) == expected  # from the cache


def test_ties_and_value_functions_without_a_forward_pass(model):
    def zero(states):
        return np.zeros(np.size(states))

    def float32_values(states):  # a value function of another precision
        return (np.asarray(states) % 7).astype(np.float32) * np.float32(0.1)

    for value_fn in (zero, float32_values):
        for s in range(model.num_states):
            assert greedy_action(s, value_fn, model, 0.9) == plain_greedy_action(s, value_fn, model, 0.9)


def _plain_forward(net, x: np.ndarray) -> np.ndarray:
    """The MLP spelled out with out-of-place NumPy operations."""
    from dbql_cli.agents.networks import NoisyLinear

    for m in net:
        if isinstance(m, torch.nn.ReLU):
            x = np.maximum(x, 0.0)
        elif isinstance(m, NoisyLinear):
            mu_w, sig_w, mu_b, sig_b, e_in, e_out = (
                t.detach().numpy()
                for t in (m.weight_mu, m.weight_sigma, m.bias_mu, m.bias_sigma, m.eps_in, m.eps_out)
            )
            x = x @ mu_w.T + ((x * e_in) @ sig_w.T) * e_out + mu_b + sig_b * e_out
        else:
            x = x @ m.weight.detach().numpy().T + m.bias.detach().numpy()
    return x


@pytest.mark.parametrize("noisy", [False, True])
def test_numpy_forward_is_the_plain_formula_bit_for_bit(noisy):
    from dbql_cli.agents.networks import noisy_mlp, numpy_forward, resample_noise

    torch.manual_seed(3)
    net = noisy_mlp(7, 1) if noisy else mlp(7, 1)
    if noisy:
        resample_noise(net, torch.Generator().manual_seed(4))
    for rows in (1, 6, 200):
        x = np.random.default_rng(rows).standard_normal((rows, 7)).astype(np.float32)
        got = numpy_forward(net)(x)
        assert got.dtype == np.float32
        assert np.array_equal(got.view(np.uint32), _plain_forward(net, x).view(np.uint32))
    # A slice that starts with a ReLU (as curiosity modules use) leaves its input alone.
    x = np.random.default_rng(0).standard_normal((4, 64)).astype(np.float32)
    before = x.copy()
    np.testing.assert_array_equal(numpy_forward(net[1:])(x), _plain_forward(net[1:], before))
    np.testing.assert_array_equal(x, before)
