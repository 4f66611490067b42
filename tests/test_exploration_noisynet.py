"""NoisyNet (spec §4): factorized Gaussian noise, mean weights for evaluation, independent
online/target noise, one sample per decision or per learning step, and the config."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dbql_cli.agents import build_agent
from dbql_cli.agents.networks import (
    ActingForward,
    NoisyLinear,
    acting_forward,
    build_network,
    mean_network,
    mlp,
    network_spec,
    numpy_forward,
    resample_noise,
)
from dbql_cli.agents.policy import greedy_policy, make_checkpoint, network_from_checkpoint
from dbql_cli.agents.targets import greedy_actions, value_function
from dbql_cli.compose import compose_config
from dbql_cli.config import ConfigError, DBQLConfig, DQNConfig, NoisyNetConfig
from dbql_cli.envs.registry import load_model
from dbql_cli.exploration.noisynet import NoisyNet

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def grid():
    return load_model("gridworld")


def f(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.sqrt(torch.abs(x))


def test_noise_has_the_factorized_form():
    torch.manual_seed(0)
    p, q, sigma0 = 5, 3, 0.5
    layer = NoisyLinear(p, q, sigma0)
    # init: μ ~ U(±1/√p), σ = σ0/√p
    assert layer.weight_mu.abs().max() <= 1 / math.sqrt(p)
    torch.testing.assert_close(layer.weight_sigma, torch.full((q, p), sigma0 / math.sqrt(p)))
    torch.testing.assert_close(layer.bias_sigma, torch.full((q,), sigma0 / math.sqrt(p)))
    layer.resample(torch.Generator().manual_seed(7))
    # Independent oracle: the same generator draws p then q standard normals.
    g = torch.Generator().manual_seed(7)
    e_in, e_out = f(torch.randn(p, generator=g)), f(torch.randn(q, generator=g))
    eps_w = torch.outer(e_out, e_in)  # ε_w = f(ε_out) ⊗ f(ε_in)
    torch.testing.assert_close(layer.weight_epsilon(), eps_w)
    assert torch.linalg.matrix_rank(layer.weight_epsilon()) == 1  # p + q draws, not p·q
    x = torch.randn(4, p)
    w = layer.weight_mu + layer.weight_sigma * eps_w
    b = layer.bias_mu + layer.bias_sigma * e_out  # ε_b = f(ε_out)
    torch.testing.assert_close(layer(x), x @ w.T + b)
    layer.eval()  # eval: mean weights only
    torch.testing.assert_close(layer(x), x @ layer.weight_mu.T + layer.bias_mu)


def test_numpy_forward_of_a_noisy_net_follows_the_current_noise():
    torch.manual_seed(1)
    net = build_network(network_spec("q", 4, 3, noisy=True))
    g = torch.Generator().manual_seed(3)
    forward = numpy_forward(net)  # built once, like the agents' acting path
    x = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32)
    outputs = []
    for _ in range(2):
        resample_noise(net, g)
        with torch.no_grad():
            expected = net(torch.from_numpy(x)).numpy()
        np.testing.assert_allclose(forward(x), expected, rtol=1e-5, atol=1e-5)
        outputs.append(forward(x))
    assert not np.allclose(outputs[0], outputs[1])  # a resample changes the function


def test_mean_weight_network_equals_the_mu_network(grid):
    torch.manual_seed(2)
    spec = network_spec("value", grid.num_features, 1, noisy=True, sigma0=0.5)
    noisy = build_network(spec)
    resample_noise(noisy, torch.Generator().manual_seed(0))
    with torch.no_grad():
        for m in noisy:
            if isinstance(m, NoisyLinear):
                m.weight_sigma.mul_(50.0)  # noise that would change the policy
    # The plain MLP with the μ weights, built independently.
    plain = mlp(grid.num_features, 1)
    noisy_layers = [m for m in noisy if isinstance(m, NoisyLinear)]
    with torch.no_grad():
        for lin, nl in zip([m for m in plain if isinstance(m, torch.nn.Linear)], noisy_layers):
            lin.weight.copy_(nl.weight_mu)
            lin.bias.copy_(nl.bias_mu)
    x = torch.from_numpy(grid.features)
    with torch.no_grad():
        torch.testing.assert_close(mean_network(noisy)(x), plain(x))
        assert not torch.allclose(noisy(x), plain(x))  # the noisy network does differ
    # Checkpoints (dsmc, greedy evaluation) use μ.
    common = dict(
        episode=1, global_step=1, wall_time=0.0, agent="dbql", gamma=0.99,
        feature_names=list(grid.feature_names), env={},
    )  # fmt: skip
    ckpt = make_checkpoint(network=spec, net=noisy, **common)
    plain_ckpt = make_checkpoint(network=network_spec("value", grid.num_features, 1), net=plain, **common)
    with torch.no_grad():
        torch.testing.assert_close(network_from_checkpoint(ckpt)(x), plain(x))
    states = np.arange(grid.num_states)
    np.testing.assert_array_equal(greedy_policy(ckpt, grid)(states), greedy_policy(plain_ckpt, grid)(states))


def noisy_agent(grid, cfg_cls=DBQLConfig, seed: int = 0):
    torch.manual_seed(seed)
    return build_agent(cfg_cls(), grid, 1, np.random.default_rng(seed), noisy=True, sigma0=0.5)


def eps_of(net) -> list[torch.Tensor]:
    return [t.clone() for m in net if isinstance(m, NoisyLinear) for t in (m.eps_in, m.eps_out)]


@pytest.mark.parametrize("cfg_cls", [DBQLConfig, DQNConfig])
def test_online_and_target_draw_independent_noise(grid, cfg_cls):
    agent = noisy_agent(grid, cfg_cls)
    rng = np.random.default_rng(0)
    for _ in range(30):
        s = int(rng.integers(grid.num_states))
        agent.remember(s, 0, 0.0, int(rng.integers(grid.num_states)), False)
    before_online, before_target = eps_of(agent.online), eps_of(agent.target)
    agent.learn()  # a learning step resamples both networks
    online, target = eps_of(agent.online), eps_of(agent.target)
    assert all(not torch.equal(a, b) for a, b in zip(online, before_online))
    assert all(not torch.equal(a, b) for a, b in zip(target, before_target))
    assert all(not torch.equal(a, b) for a, b in zip(online, target))  # independent samples
    agent.resample_noise()  # acting resamples the online network only
    assert all(torch.equal(a, b) for a, b in zip(eps_of(agent.target), target))
    assert all(not torch.equal(a, b) for a, b in zip(eps_of(agent.online), online))


@pytest.mark.parametrize("cfg_cls", [DBQLConfig, DQNConfig])
def test_one_noise_sample_per_decision(grid, cfg_cls):
    """exploration.resample=decision: a fresh online sample before every decision."""
    agent = noisy_agent(grid, cfg_cls, seed=3)
    with torch.no_grad():
        for m in agent.online:
            if isinstance(m, NoisyLinear):
                m.weight_sigma.mul_(20.0)  # make the noise decide
    calls = []
    resample = agent.resample_noise
    agent.resample_noise = lambda: (calls.append(1), resample())
    technique = NoisyNet(NoisyNetConfig(resample="decision"), grid, np.random.default_rng(0))
    assert technique.noisy and technique.epsilon == 0.0
    states = np.flatnonzero(~grid.terminal)
    chosen, samples = [], []
    for s in states:
        a = technique.select_action(agent, int(s))
        # The decision used exactly one fresh sample, shared by everything it scored: the
        # batched greedy action of the network with that (unchanged) noise agrees.
        samples.append(eps_of(agent.online))
        if agent.kind == "value":
            expected = greedy_actions(np.array([s]), value_function(agent.online, grid), grid, agent.gamma)[0]
        else:
            with torch.no_grad():
                q = agent.online(agent.observe(np.array([s])))[0].numpy()
            expected = int(np.argmax(np.where(grid.action_mask[s], q, -np.inf)))
        assert a == expected
        chosen.append(a)
    assert len(calls) == states.size
    assert not torch.equal(samples[0][0], samples[1][0])  # a new sample per decision


@pytest.mark.parametrize("cfg_cls", [DBQLConfig, DQNConfig])
def test_acting_keeps_the_last_learning_steps_sample_by_default(grid, cfg_cls):
    """exploration.resample=learning_step (default; the thesis: noise "held constant in
    between learning"): decisions draw no noise; they act greedily on the online sample the
    last learning step drew, until the next learning step draws a new one."""
    agent = noisy_agent(grid, cfg_cls, seed=3)
    with torch.no_grad():
        for m in agent.online:
            if isinstance(m, NoisyLinear):
                m.weight_sigma.mul_(20.0)  # make the noise decide
    rng = np.random.default_rng(0)
    for _ in range(30):
        agent.remember(int(rng.integers(grid.num_states)), 0, 0.0, int(rng.integers(grid.num_states)), False)
    technique = NoisyNet(NoisyNetConfig(), grid, np.random.default_rng(0))
    assert NoisyNetConfig().resample == "learning_step"
    states = np.flatnonzero(~grid.terminal)

    def actions() -> list[int]:
        return [technique.select_action(agent, int(s)) for s in states]

    def expected() -> list[int]:  # the greedy policy of the network with its current sample
        if agent.kind == "value":
            return list(greedy_actions(states, value_function(agent.online, grid), grid, agent.gamma))
        with torch.no_grad():
            q = agent.online(agent.observe(states)).numpy()
        return list(np.argmax(np.where(grid.action_mask[states], q, -np.inf), axis=1))

    runs = []
    for _ in range(3):
        agent.learn()
        sample = eps_of(agent.online)
        first = actions()
        assert all(torch.equal(a, b) for a, b in zip(eps_of(agent.online), sample))  # no draw
        assert first == actions() == expected()
        runs.append((sample, first))
    assert not torch.equal(runs[0][0][0], runs[1][0][0])  # each learning step draws anew
    assert len({tuple(r[1]) for r in runs}) > 1  # and the policy follows the new sample


def test_the_acting_forward_builds_the_noisy_weights_once_per_sample():
    """ActingForward = the torch module's noisy forward, with μ + σ⊙(ε_out ⊗ ε_in) built on
    the first call after invalidate() and kept until the next one."""
    torch.manual_seed(0)
    net = build_network(network_spec("value", 5, 1, (64, 64), noisy=True, sigma0=0.5))
    g = torch.Generator().manual_seed(1)
    forward = acting_forward(net)
    assert isinstance(forward, ActingForward)
    assert not isinstance(acting_forward(mlp(5, 1)), ActingForward)  # plain nets: numpy_forward
    x = np.random.default_rng(0).normal(size=(7, 5)).astype(np.float32)
    for _ in range(3):
        resample_noise(net, g)
        forward.invalidate()
        with torch.no_grad():
            expected = net(torch.from_numpy(x)).numpy()
        np.testing.assert_allclose(forward(x), expected, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(numpy_forward(net)(x), expected, rtol=1e-5, atol=1e-6)
    kept = forward(x)
    resample_noise(net, g)  # without invalidate() the built weights stay (the contract)
    np.testing.assert_array_equal(forward(x), kept)
    forward.invalidate()
    assert not np.allclose(forward(x), kept)


def test_resample_is_checked():
    obj, _ = compose_config(["env=gridworld", "exploration=noisynet", "exploration.resample=decision"])
    assert obj.exploration.resample == "decision"
    with pytest.raises(ConfigError, match=r"exploration.resample=.*allowed: .*learning_step.*decision"):
        compose_config(["env=gridworld", "exploration=noisynet", "exploration.resample=episode"])


def test_sigma0_is_configurable_and_checked():
    obj, _ = compose_config(["env=gridworld", "exploration=noisynet", "exploration.sigma0=0.1"])
    assert obj.exploration.sigma0 == 0.1 and obj.exploration.name == "noisynet"
    model = load_model("gridworld")
    agent = build_agent(
        obj.agent, model, 1, np.random.default_rng(0), noisy=True, sigma0=obj.exploration.sigma0
    )
    assert agent.spec["noisy"] and agent.spec["sigma0"] == 0.1
    first = agent.online[0]
    torch.testing.assert_close(first.weight_sigma, torch.full_like(first.weight_sigma, 0.1 / math.sqrt(2)))
    with pytest.raises(ConfigError, match=r"exploration.sigma0=0.0; allowed: a number > 0"):
        compose_config(["env=gridworld", "exploration=noisynet", "exploration.sigma0=0"])
