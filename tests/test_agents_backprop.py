"""The NumPy learning step (agents/backprop.py) against torch autograd and torch.optim.Adam."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
import torch.nn.functional as F

from dbql_cli.agents.backprop import NumpyAdam, NumpyMLP
from dbql_cli.agents.networks import NoiseSampler, mlp, noisy_mlp
from dbql_cli.agents.optim import FlatParameters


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
        F.mse_loss(theirs(torch.from_numpy(x)).squeeze(-1), torch.from_numpy(target)).backward()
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
