"""The lean Adam step (dbql_cli/agents/optim.py) is torch's Adam, bit for bit."""

from __future__ import annotations

import copy

import pytest
import torch

from dbql_cli.agents.networks import mlp, soft_update, soft_update_flat
from dbql_cli.agents.optim import FlatParameters, adam_step, flat_adam_step, fused_adam_step, zero_grad


def _train(
    net: torch.nn.Module, optimizer: torch.optim.Adam, lean: bool | FlatParameters, steps: int
) -> None:
    gen = torch.Generator().manual_seed(1)
    params = list(net.parameters())
    for _ in range(steps):
        x = torch.randn(25, net[0].in_features, generator=gen)
        y = torch.randn(25, net[-1].out_features, generator=gen)
        loss = torch.nn.functional.mse_loss(net(x), y)
        if lean:
            zero_grad(params)
            loss.backward()
            if isinstance(lean, FlatParameters):
                flat_adam_step(optimizer, lean)
            elif lean == "fused":
                fused_adam_step(optimizer)
            else:
                adam_step(optimizer)
        else:
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()


@pytest.mark.parametrize(
    ("shape", "options"),
    [((7, 1), {}), ((20, 9), {}), ((3, 1), {"betas": (0.8, 0.95), "eps": 1e-6}), ((5, 2), {"amsgrad": True})],
)
@pytest.mark.parametrize("flat", [False, True], ids=["lean", "flat"])
def test_lean_adam_equals_torch_adam_bit_for_bit(shape, options, flat):
    torch.manual_seed(0)
    reference = mlp(*shape)
    lean = copy.deepcopy(reference)
    mode = FlatParameters(lean) if flat else True
    opt_ref = torch.optim.Adam(reference.parameters(), lr=0.005, foreach=True, **options)
    opt_lean = torch.optim.Adam(lean.parameters(), lr=0.005, foreach=True, **options)
    _train(reference, opt_ref, lean=False, steps=150)
    _train(lean, opt_lean, lean=mode, steps=150)
    for a, b in zip(reference.parameters(), lean.parameters(), strict=True):
        assert torch.equal(a, b)
    s_ref, s_lean = opt_ref.state_dict(), opt_lean.state_dict()
    assert s_ref["param_groups"] == s_lean["param_groups"]
    for i, state in s_ref["state"].items():
        assert state.keys() == s_lean["state"][i].keys()
        assert all(torch.equal(state[k], s_lean["state"][i][k]) for k in state)
    # and the lean path continues a state loaded from torch's (a resumed run)
    opt_lean.load_state_dict(copy.deepcopy(opt_ref.state_dict()))  # (load shares tensors)
    _train(reference, opt_ref, lean=False, steps=20)
    _train(lean, opt_lean, lean=mode, steps=20)
    assert all(torch.equal(a, b) for a, b in zip(reference.parameters(), lean.parameters(), strict=True))


@pytest.mark.parametrize(
    ("shape", "options"),
    [((7, 1), {}), ((20, 9), {}), ((3, 1), {"betas": (0.8, 0.95), "eps": 1e-6}), ((5, 2), {"amsgrad": True})],
)
def test_fused_adam_step_equals_torch_fused_adam_bit_for_bit(shape, options):
    """The curiosity modules' optimizer (fused=True): same parameters and state as step()."""
    torch.manual_seed(0)
    reference = mlp(*shape)
    lean = copy.deepcopy(reference)
    opt_ref = torch.optim.Adam(reference.parameters(), lr=0.005, fused=True, **options)
    opt_lean = torch.optim.Adam(lean.parameters(), lr=0.005, fused=True, **options)
    _train(reference, opt_ref, lean=False, steps=150)
    _train(lean, opt_lean, lean="fused", steps=150)
    for a, b in zip(reference.parameters(), lean.parameters(), strict=True):
        assert torch.equal(a, b)
    s_ref, s_lean = opt_ref.state_dict(), opt_lean.state_dict()
    for i, state in s_ref["state"].items():
        assert state.keys() == s_lean["state"][i].keys()
        assert all(torch.equal(state[k], s_lean["state"][i][k]) for k in state)
    opt_lean.load_state_dict(copy.deepcopy(opt_ref.state_dict()))  # a resumed run
    _train(reference, opt_ref, lean=False, steps=20)
    _train(lean, opt_lean, lean="fused", steps=20)
    assert all(torch.equal(a, b) for a, b in zip(reference.parameters(), lean.parameters(), strict=True))


def test_flat_soft_update_equals_the_per_tensor_one():
    torch.manual_seed(0)
    online, target = mlp(13, 5), mlp(13, 5)
    target_ref = copy.deepcopy(target)
    flat_online, flat_target = FlatParameters(online), FlatParameters(target)
    for _ in range(50):
        soft_update(target_ref, online, 0.005)
        soft_update_flat(flat_target.flat, flat_online.flat, 0.005)
    assert all(torch.equal(a, b) for a, b in zip(target_ref.parameters(), target.parameters(), strict=True))


def test_flat_parameters_notice_when_they_stop_being_views():
    net = mlp(4, 1)
    flat = FlatParameters(net)
    assert flat.intact()
    net.double()  # replaces every parameter's storage
    assert not flat.intact()
