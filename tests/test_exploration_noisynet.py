"""NoisyNet (spec §4): factorized Gaussian noise, mean weights for evaluation, independent
online/target noise, one sample per decision or per learning step, and the config."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dbql_cli.agents import build_agent
from dbql_cli.compose import compose_config
from dbql_cli.config import ConfigError, DBQLConfig, DQNConfig, NoisyNetConfig
from dbql_cli.dsmc.policy import greedy_policy
from dbql_cli.envs.bellman import greedy_actions
from dbql_cli.envs.registry import load_model
from dbql_cli.exploration.noisynet import NoisyNet
from dbql_cli.nn.checkpoint import make_checkpoint, network_from_checkpoint
from dbql_cli.nn.learner import Regression, make_learner
from dbql_cli.nn.modules import NoisyLinear, build_network
from dbql_cli.nn.networks import (
    NOISE_BUFFERS,
    init_parameters,
    layer_names,
    mean_parameters,
    network_spec,
    plain_spec,
    resample_noise,
)

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def grid():
    return load_model("gridworld")


def f(x: np.ndarray) -> np.ndarray:
    return np.sign(x) * np.sqrt(np.abs(x))


def torch_network(spec: dict, params: dict[str, np.ndarray]) -> torch.nn.Sequential:
    """The torch module of ``spec`` with a copy of ``params`` (noisy: training mode, the
    current sample)."""
    net = build_network(spec)
    net.load_state_dict({k: torch.from_numpy(np.array(v)) for k, v in params.items()})
    return net


def test_noise_has_the_factorized_form():
    p, q, sigma0 = 5, 3, 0.5
    spec = network_spec("mlp", p, q, hidden=(), noisy=True, sigma0=sigma0)
    params = init_parameters(spec, np.random.default_rng(0))
    # init: μ ~ U(±1/√p), σ = σ0/√p, no noise yet
    assert np.abs(params["0.weight_mu"]).max() <= 1 / math.sqrt(p)
    np.testing.assert_allclose(params["0.weight_sigma"], np.full((q, p), sigma0 / math.sqrt(p)), rtol=1e-6)
    np.testing.assert_allclose(params["0.bias_sigma"], np.full(q, sigma0 / math.sqrt(p)), rtol=1e-6)
    assert not params["0.eps_in"].any() and not params["0.eps_out"].any()
    resample_noise(params, np.random.default_rng(7))
    # Independent oracle: the same generator draws p then q standard normals.
    x = np.random.default_rng(7).standard_normal(p + q, dtype=np.float32)
    e_in, e_out = f(x[:p]), f(x[p:])
    np.testing.assert_array_equal(params["0.eps_in"], e_in)
    np.testing.assert_array_equal(params["0.eps_out"], e_out)
    eps_w = np.outer(e_out, e_in)  # ε_w = f(ε_out) ⊗ f(ε_in)
    assert np.linalg.matrix_rank(eps_w) == 1  # p + q draws, not p·q
    layer = torch_network(spec, params)[0]
    assert isinstance(layer, NoisyLinear)
    xb = torch.randn(4, p)
    w = torch.from_numpy(params["0.weight_mu"] + params["0.weight_sigma"] * eps_w)
    b = torch.from_numpy(params["0.bias_mu"] + params["0.bias_sigma"] * e_out)  # ε_b = f(ε_out)
    with torch.no_grad():
        torch.testing.assert_close(layer(xb), xb @ w.T + b)
        layer.eval()  # eval: mean weights only
        torch.testing.assert_close(layer(xb), xb @ torch.from_numpy(params["0.weight_mu"]).T + layer.bias_mu)


@pytest.mark.parametrize("implementation", ["numba", "torch"])
def test_learner_outputs_follow_the_current_noise(implementation):
    spec = network_spec("q", 4, 3, noisy=True)
    learner = make_learner(
        spec, lambda s: s, lr=1e-3, rng=np.random.default_rng(1), implementation=implementation
    )
    assert learner.implementation == implementation
    x = np.random.default_rng(0).normal(size=(6, 4)).astype(np.float32)
    outputs = []
    for _ in range(2):
        learner.resample_noise("online")
        with torch.no_grad():
            expected = torch_network(spec, learner.parameters("online"))(torch.from_numpy(x)).numpy()
        np.testing.assert_allclose(learner.outputs(x), expected, rtol=1e-5, atol=1e-5)
        outputs.append(learner.outputs(x))
    assert not np.allclose(outputs[0], outputs[1])  # a resample changes the function


def test_mean_weight_network_equals_the_mu_network(grid):
    spec = network_spec("value", grid.num_features, 1, noisy=True, sigma0=0.5)
    params = init_parameters(spec, np.random.default_rng(2))
    resample_noise(params, np.random.default_rng(0))
    for layer in layer_names(spec):
        params[f"{layer}.weight_sigma"] *= 50.0  # noise that would change the policy
    # The plain MLP with the μ weights, built independently.
    plain_params = {}
    for layer in layer_names(spec):
        plain_params[f"{layer}.weight"] = params[f"{layer}.weight_mu"].copy()
        plain_params[f"{layer}.bias"] = params[f"{layer}.bias_mu"].copy()
    plain = torch_network(network_spec("value", grid.num_features, 1), plain_params)
    assert plain_spec(spec) == network_spec("value", grid.num_features, 1)
    mean = mean_parameters(spec, params)
    assert mean.keys() == plain_params.keys()
    assert all(np.array_equal(mean[k], v) for k, v in plain_params.items())
    x = torch.from_numpy(grid.features)
    with torch.no_grad():
        assert not torch.allclose(torch_network(spec, params)(x), plain(x))  # the noisy network does differ
    # Checkpoints (dsmc, greedy evaluation) use μ.
    common = dict(
        episode=1, global_step=1, wall_time=0.0, agent="dbql", gamma=0.99,
        feature_names=list(grid.feature_names), env={},
    )  # fmt: skip
    ckpt = make_checkpoint(network=spec, state=params, **common)
    plain_ckpt = make_checkpoint(
        network=network_spec("value", grid.num_features, 1), state=plain_params, **common
    )
    with torch.no_grad():
        torch.testing.assert_close(network_from_checkpoint(ckpt)(x), plain(x))
    states = np.arange(grid.num_states)
    np.testing.assert_array_equal(greedy_policy(ckpt, grid)(states), greedy_policy(plain_ckpt, grid)(states))


def noisy_agent(grid, cfg_cls=DBQLConfig, seed: int = 0, backprop: str = "numba"):
    return build_agent(
        cfg_cls(), grid, 1, np.random.default_rng(seed), noisy=True, sigma0=0.5, backprop=backprop
    )


def eps_of(params: dict[str, np.ndarray]) -> list[np.ndarray]:
    return [v.copy() for k, v in params.items() if k.rsplit(".", 1)[-1] in NOISE_BUFFERS]


def amplify_noise(agent, factor: float) -> None:
    """σ_w of the online network × ``factor`` (make the noise decide), through the learner's
    state so that its caches see the change."""
    state = agent.learner.state_dict()
    for name, value in state["online"].items():
        if name.endswith(".weight_sigma"):
            value *= factor
    agent.learner.load_state_dict(state)


def online_outputs(agent, states: np.ndarray) -> np.ndarray:
    """The online network's outputs with its current sample, by the torch module (not the
    agent's acting path)."""
    net = torch_network(agent.spec, agent.learner.parameters("online"))
    with torch.no_grad():
        return net(torch.from_numpy(agent.features_of(states))).double().numpy()


def expected_actions(agent, grid, states: np.ndarray) -> list[int]:
    """The greedy policy of the online network with its current sample."""
    if agent.kind == "value":
        value = lambda s: online_outputs(agent, s)[:, 0] if s.size else np.zeros(0)  # noqa: E731
        return [int(a) for a in greedy_actions(states, value, grid, agent.gamma)]
    q = online_outputs(agent, states)
    return [int(a) for a in np.argmax(np.where(grid.action_mask[states], q, -np.inf), axis=1)]


@pytest.mark.parametrize("cfg_cls", [DBQLConfig, DQNConfig])
def test_online_and_target_draw_independent_noise(grid, cfg_cls):
    agent = noisy_agent(grid, cfg_cls)
    params = agent.learner.parameters
    rng = np.random.default_rng(0)
    for _ in range(30):
        s = int(rng.integers(grid.num_states))
        agent.remember(s, 0, 0.0, int(rng.integers(grid.num_states)), False)
    before_online, before_target = eps_of(params("online")), eps_of(params("target"))
    agent.learn()  # a learning step resamples both networks
    online, target = eps_of(params("online")), eps_of(params("target"))
    assert all(not np.array_equal(a, b) for a, b in zip(online, before_online))
    assert all(not np.array_equal(a, b) for a, b in zip(target, before_target))
    assert all(not np.array_equal(a, b) for a, b in zip(online, target))  # independent samples
    agent.resample_noise()  # acting resamples the online network only
    assert all(np.array_equal(a, b) for a, b in zip(eps_of(params("target")), target))
    assert all(not np.array_equal(a, b) for a, b in zip(eps_of(params("online")), online))


@pytest.mark.parametrize("backprop", ["numba", "torch"])  # the acting kernel and the NumPy rule
@pytest.mark.parametrize("cfg_cls", [DBQLConfig, DQNConfig])
def test_one_noise_sample_per_decision(grid, cfg_cls, backprop):
    """exploration.resample=decision: a fresh online sample before every decision."""
    agent = noisy_agent(grid, cfg_cls, seed=3, backprop=backprop)
    amplify_noise(agent, 20.0)
    calls = []
    resample = agent.resample_noise
    agent.resample_noise = lambda: (calls.append(1), resample())
    technique = NoisyNet(NoisyNetConfig(resample="decision"), grid, np.random.default_rng(0))
    assert technique.noisy and technique.epsilon == 0.0
    states = np.flatnonzero(~grid.terminal)
    samples = []
    for s in states:
        a = technique.select_action(agent, int(s))
        # The decision used exactly one fresh sample, shared by everything it scored: the
        # batched greedy action of the network with that (unchanged) noise agrees.
        samples.append(eps_of(agent.learner.parameters("online")))
        assert a == expected_actions(agent, grid, np.array([s]))[0]
    assert len(calls) == states.size
    assert not np.array_equal(samples[0][0], samples[1][0])  # a new sample per decision


@pytest.mark.parametrize("backprop", ["numba", "torch"])
@pytest.mark.parametrize("cfg_cls", [DBQLConfig, DQNConfig])
def test_acting_keeps_the_last_learning_steps_sample_by_default(grid, cfg_cls, backprop):
    """exploration.resample=learning_step (default; the thesis: noise "held constant in
    between learning"): decisions draw no noise; they act greedily on the online sample the
    last learning step drew, until the next learning step draws a new one."""
    agent = noisy_agent(grid, cfg_cls, seed=3, backprop=backprop)
    amplify_noise(agent, 20.0)
    rng = np.random.default_rng(0)
    for _ in range(30):
        agent.remember(int(rng.integers(grid.num_states)), 0, 0.0, int(rng.integers(grid.num_states)), False)
    technique = NoisyNet(NoisyNetConfig(), grid, np.random.default_rng(0))
    assert NoisyNetConfig().resample == "learning_step"
    states = np.flatnonzero(~grid.terminal)

    def actions() -> list[int]:
        return [technique.select_action(agent, int(s)) for s in states]

    runs = []
    for _ in range(3):
        agent.learn()
        sample = eps_of(agent.learner.parameters("online"))
        first = actions()
        assert all(np.array_equal(a, b) for a, b in zip(eps_of(agent.learner.parameters("online")), sample))
        assert first == actions() == expected_actions(agent, grid, states)
        runs.append((sample, first))
    assert not np.array_equal(runs[0][0][0], runs[1][0][0])  # each learning step draws anew
    assert len({tuple(r[1]) for r in runs}) > 1  # and the policy follows the new sample


def test_the_numba_learner_builds_the_noisy_weights_once_per_sample():
    """NumbaLearner.kernel_weights = μ + σ⊙(ε_out ⊗ ε_in), b = μ_b + σ_b⊙ε_out, built on the
    first call after the weights or the noise changed and kept until the next change (the
    online network's after a resample or an Adam step, the target's after a resample or a
    soft update)."""
    spec = network_spec("value", 5, 1, (64, 64), noisy=True, sigma0=0.5)
    table = np.random.default_rng(2).normal(size=(8, 5)).astype(np.float32)  # state → input
    learner = make_learner(spec, lambda s: table[s], lr=1e-3, rng=np.random.default_rng(1))
    assert learner.implementation == "numba"

    def formula(which: str) -> list[np.ndarray]:
        params, out = learner.parameters(which), []
        for layer in layer_names(spec):
            p = {
                k: params[f"{layer}.{k}"]
                for k in ("weight_mu", "weight_sigma", "bias_mu", "bias_sigma", *NOISE_BUFFERS)
            }
            out.append(p["weight_mu"] + p["weight_sigma"] * np.outer(p["eps_out"], p["eps_in"]))
            out.append(p["bias_mu"] + p["bias_sigma"] * p["eps_out"])
        return out

    def check(which: str) -> list[np.ndarray]:
        built = learner.kernel_weights(which)
        for got, want in zip(built, formula(which), strict=True):
            np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-7)
        return [w.copy() for w in built]

    for _ in range(2):
        learner.resample_noise("online", "target")
        online, target = check("online"), check("target")
    learner.parameters("online")["0.eps_in"] *= 2.0  # behind the learner's back: not rebuilt
    assert all(np.array_equal(a, b) for a, b in zip(learner.kernel_weights("online"), online))
    learner.resample_noise("online")
    assert not np.allclose(check("online")[0], online[0])
    learner.fit([Regression(np.arange(8), np.ones(8))])  # online ≠ target now
    target = check("target")
    learner.soft_update(0.5)  # the target's weights change, the version does not
    assert not np.allclose(check("target")[0], target[0])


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
    sigma = agent.learner.parameters("online")["0.weight_sigma"]
    np.testing.assert_allclose(sigma, np.full_like(sigma, 0.1 / math.sqrt(model.num_features)), rtol=1e-6)
    with pytest.raises(ConfigError, match=r"exploration.sigma0=0.0; allowed: a number > 0"):
        compose_config(["env=gridworld", "exploration=noisynet", "exploration.sigma0=0"])
