"""The NumPy learning step (agents/backprop.py) against torch autograd and torch.optim.Adam."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from test_agents_learning_steps import agent_with_data
from torch.nn import functional

from dbql_cli.agents.backprop import NumpyAdam, NumpyMLP
from dbql_cli.agents.networks import NoiseSampler, mlp, noisy_mlp
from dbql_cli.agents.optim import FlatParameters
from dbql_cli.envs.registry import load_model


def _net(noisy: bool, out: int = 1, seed: int = 0) -> torch.nn.Sequential:
    torch.manual_seed(seed)
    net = noisy_mlp(7, out, (64, 64), sigma0=0.5) if noisy else mlp(7, out, (64, 64))
    if noisy:
        NoiseSampler(net, torch.Generator().manual_seed(seed + 1))()
    return net


@pytest.mark.parametrize("noisy", [False, True])
@pytest.mark.parametrize("out", [1, 5])
def test_gradients_equal_autograd(noisy: bool, out: int) -> None:
    net = _net(noisy, out)
    flat = FlatParameters(net)
    adam = NumpyAdam(torch.optim.Adam(net.parameters(), lr=0.005), flat)
    engine = NumpyMLP(net, adam.grad_views(net))
    rng = np.random.default_rng(3)
    x = rng.normal(size=(25, 7)).astype(np.float32)
    d_out = rng.normal(size=(25, out)).astype(np.float32)

    xt = torch.from_numpy(x).requires_grad_(True)
    y = net(xt)
    (y * torch.from_numpy(d_out)).sum().backward()

    np.testing.assert_allclose(engine.forward(x), y.detach().numpy(), rtol=1e-5, atol=1e-6)
    dx = engine.backward(d_out, input_grad=True)
    for p, g in zip(net.parameters(), adam.grad_views(net), strict=True):
        np.testing.assert_allclose(g, p.grad.numpy(), rtol=1e-4, atol=1e-5)
        assert np.abs(g).sum() > 0  # every parameter gets a gradient
    np.testing.assert_allclose(dx, xt.grad.numpy(), rtol=1e-4, atol=1e-5)


def test_eval_mode_noisy_layers_use_mu_only() -> None:
    net = _net(True, 3)
    engine = NumpyMLP(net)
    x = np.random.default_rng(0).normal(size=(4, 7)).astype(np.float32)
    net.eval()
    np.testing.assert_allclose(
        engine.forward(x), net(torch.from_numpy(x)).detach().numpy(), rtol=1e-5, atol=1e-6
    )


def test_adam_equals_torch_adam_over_many_steps() -> None:
    ours, theirs = _net(False, 1, seed=5), _net(False, 1, seed=5)
    flat = FlatParameters(ours)
    opt_ours = torch.optim.Adam(ours.parameters(), lr=0.005)
    adam = NumpyAdam(opt_ours, flat)
    engine = NumpyMLP(ours, adam.grad_views(ours))
    opt_theirs = torch.optim.Adam(theirs.parameters(), lr=0.005)
    rng = np.random.default_rng(1)
    for _ in range(60):
        x = rng.normal(size=(25, 7)).astype(np.float32)
        target = rng.normal(size=25).astype(np.float32)
        pred = engine.forward(x)[:, 0]
        engine.backward((2.0 / 25 * (pred - target))[:, None])
        adam.step()
        opt_theirs.zero_grad()
        functional.mse_loss(theirs(torch.from_numpy(x)).squeeze(-1), torch.from_numpy(target)).backward()
        opt_theirs.step()
    for a, b in zip(ours.parameters(), theirs.parameters(), strict=True):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), rtol=1e-4, atol=1e-5)
    # the optimizer state keeps torch's format: the torch optimizer continues where NumPy stopped
    state = opt_ours.state_dict()["state"]
    assert float(state[0]["step"]) == 60.0
    np.testing.assert_allclose(
        state[0]["exp_avg"].numpy(),
        opt_theirs.state_dict()["state"][0]["exp_avg"].numpy(),
        rtol=1e-3,
        atol=1e-6,
    )


def test_adam_follows_load_state_dict() -> None:
    net = _net(False, 1)
    flat = FlatParameters(net)
    opt = torch.optim.Adam(net.parameters(), lr=0.005)
    adam = NumpyAdam(opt, flat)
    engine = NumpyMLP(net, adam.grad_views(net))
    x = np.ones((3, 7), dtype=np.float32)
    engine.forward(x)
    engine.backward(np.ones((3, 1), dtype=np.float32))
    adam.step()
    saved_opt, saved_net = copy.deepcopy(opt.state_dict()), copy.deepcopy(net.state_dict())
    adam.step()
    after_two = [p.detach().clone() for p in net.parameters()]
    net.load_state_dict(saved_net)
    opt.load_state_dict(saved_opt)  # replaces the moment tensors: NumpyAdam must re-read them
    adam.step()
    for a, b in zip(net.parameters(), after_two, strict=True):
        assert torch.equal(a.detach(), b)
    assert float(opt.state_dict()["state"][0]["step"]) == 2.0


# -- every agent's learning step: NumPy (the default) against torch autograd --------------


def _filled_agent(name: str, n: int, backprop: str, noisy: bool):
    return agent_with_data(load_model("cdrive2"), name, n, noisy=noisy, backprop=backprop)


@pytest.mark.parametrize(
    ("name", "n", "noisy"),
    [
        ("dqn", 1, False),
        ("dqn", 1, True),
        ("dbql_s", 1, False),
        ("dbql_s", 3, False),  # two loss terms (1-step and NBuffer batches)
        ("dbql", 1, True),
        ("dbql_dp", 2, False),
        ("dbql_m", 2, False),
    ],
)
def test_numpy_learning_steps_follow_autograd(name: str, n: int, noisy: bool) -> None:
    """Five learning steps from the same state take both backends to the same weights (up
    to float32 rounding): same minibatches, same loss, same gradients, same Adam, same
    soft update. A wrong factor in dL/dŷ, a missed loss term, a wrong Q column or a
    noisy layer without its σ gradient moves the weights apart by far more."""
    ours = _filled_agent(name, n, "numpy", noisy)
    theirs = _filled_agent(name, n, "torch", noisy)
    start = [p.detach().clone() for p in ours.online.parameters()]
    for _ in range(5):
        ours.learn()
        theirs.learn()
    moved = 0.0
    for a, b, s in zip(ours.online.parameters(), theirs.online.parameters(), start, strict=True):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), rtol=1e-3, atol=2e-5)
        moved = max(moved, float((b.detach() - s).abs().max()))
    assert moved > 1e-3  # the steps did change the weights
    # the last step's gradient itself (Adam's normalisation would hide a wrong scale)
    grads = ours._adam.grad_views(ours.online)
    for g, p in zip(grads, theirs.online.parameters(), strict=True):
        np.testing.assert_allclose(g, p.grad.numpy(), rtol=1e-3, atol=1e-5)
    for a, b in zip(ours.target.parameters(), theirs.target.parameters(), strict=True):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), rtol=1e-3, atol=2e-5)


def test_a_snapshot_of_one_backend_continues_in_the_other() -> None:
    """The optimizer state stays in torch's format, so a numpy agent resumes a torch
    agent's snapshot (and continues as the torch agent would, up to rounding)."""
    theirs = _filled_agent("dbql", 1, "torch", False)
    for _ in range(3):
        theirs.learn()
    ours = _filled_agent("dbql", 1, "numpy", False)
    ours.load_state_dict(copy.deepcopy(theirs.state_dict()))
    ours.rng.bit_generator.state = theirs.rng.bit_generator.state
    for _ in range(3):
        theirs.learn()
        ours.learn()
    assert float(ours.optimizer.state_dict()["state"][0]["step"]) == 6.0
    for a, b in zip(ours.online.parameters(), theirs.online.parameters(), strict=True):
        np.testing.assert_allclose(a.detach().numpy(), b.detach().numpy(), rtol=1e-3, atol=2e-5)
