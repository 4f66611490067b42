"""The compiled learning-step kernels (agents/compiled.py, ``train.backprop=numba``) against
the NumPy forms they replace and torch autograd."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dbql_cli.agents import build_agent, compiled
from dbql_cli.agents.backprop import NumpyAdam
from dbql_cli.agents.base import Regression
from dbql_cli.agents.networks import mlp
from dbql_cli.agents.optim import FlatParameters
from dbql_cli.agents.targets import dp_targets
from dbql_cli.config import AgentConfig
from dbql_cli.envs.registry import load_model


def _adam(compiled_loop: bool) -> tuple[torch.nn.Sequential, NumpyAdam]:
    torch.manual_seed(0)
    net = mlp(7, 1, (64, 64))
    return net, NumpyAdam(torch.optim.Adam(net.parameters(), lr=0.005), FlatParameters(net), compiled_loop)


def test_compiled_adam_gives_the_numpy_adams_bits() -> None:
    (_, numpy_adam), (_, compiled_adam) = _adam(False), _adam(True)
    rng = np.random.default_rng(1)
    for step in range(60):
        g = rng.normal(scale=10.0 ** rng.integers(-6, 1), size=numpy_adam.grad.size).astype(np.float32)
        g[rng.random(g.size) < 0.3] = 0.0  # sparse gradients, as from one-hot features
        for adam in (numpy_adam, compiled_adam):
            adam.grad[:] = g
            adam.step()
        assert np.array_equal(numpy_adam.theta, compiled_adam.theta), step
    assert np.array_equal(numpy_adam._m, compiled_adam._m) and np.array_equal(numpy_adam._v, compiled_adam._v)
    state = compiled_adam.optimizer.state_dict()["state"]
    assert all(float(s["step"]) == 60 for s in state.values())  # torch's format, one count per step
    assert np.abs(compiled_adam.theta - _adam(False)[1].theta).max() > 0  # it did move


def test_value_gradients_equal_autograd() -> None:
    torch.manual_seed(2)
    net = mlp(9, 1, (64, 64))
    grads = [np.zeros(tuple(p.shape), dtype=np.float32) for p in net.parameters()]
    rng = np.random.default_rng(3)
    x = rng.normal(size=(25, 9)).astype(np.float32)
    y = rng.normal(scale=50.0, size=25)
    compiled.value_gradients(x, y, *compiled.plain_mlp(net), *compiled.plain_mlp(net, grads))
    loss = ((net(torch.from_numpy(x)).squeeze(-1) - torch.from_numpy(y).float()) ** 2).mean()
    loss.backward()
    for g, p in zip(grads, net.parameters(), strict=True):
        np.testing.assert_allclose(g, p.grad.numpy(), rtol=1e-4, atol=1e-4)
        assert np.abs(g).sum() > 0


def test_only_the_plain_value_network_is_compiled() -> None:
    assert compiled.plain_mlp(mlp(4, 1, (64, 64))) is not None
    assert compiled.plain_mlp(mlp(4, 3, (64, 64))) is None  # Q network
    assert compiled.plain_mlp(mlp(4, 1, (32, 32, 32))) is None  # another shape
    assert compiled.plain_mlp(mlp(4, 1, (64, 64)).double()) is None


@pytest.mark.parametrize("env", ["elevators", "cdrive2", "gridworld"])
@pytest.mark.parametrize("bonus", [False, True])
def test_expected_targets_equal_dp_targets(env: str, bonus: bool) -> None:
    """cdrive2 has several outcomes per action and terminal successors; gridworld noise."""
    model = load_model(env)
    rng = np.random.default_rng(4)

    def bonus_fn(s, a, s2):  # a different value for (nearly) every transition
        return ((np.asarray(s) * 31 + np.asarray(a) * 7 + np.asarray(s2)) % 97) / 9.7

    torch.manual_seed(5)
    kw = {"bonus_fn": bonus_fn if bonus else None}
    agent = build_agent(AgentConfig(name="dbql"), model, 1, np.random.default_rng(6), backprop="numba", **kw)
    assert agent._compiled_target is not None
    decision = np.flatnonzero(~model.terminal)
    for _ in range(5):
        states = rng.choice(decision, size=25)  # with repeats
        before = (agent.cache.hits, agent.cache.misses)
        got = agent._compiled_targets(states)
        stats = type(agent.cache)()
        want = dp_targets(states, agent.v_target, model, agent.gamma, 1, bonus_fn=kw["bonus_fn"], stats=stats)
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)
        assert (agent.cache.hits - before[0], agent.cache.misses - before[1]) == (stats.hits, stats.misses)
    assert np.all(agent._mark == -1)  # the scratch array is left as it was found
    if bonus:  # the bonus moves the targets (a test that ignored it would not see it)
        plain = build_agent(AgentConfig(name="dbql"), model, 1, np.random.default_rng(6), backprop="numba")
        plain.target.load_state_dict(agent.target.state_dict())
        assert np.abs(plain._compiled_targets(states) - got).max() > 1e-3


def test_the_numba_mode_learns_like_the_numpy_mode(tmp_path) -> None:
    """Same minibatches, same targets and steps up to float32 rounding: after 300 learning
    steps the two modes' weights are still close."""
    model = load_model("elevators")
    agents = []
    for mode in ("numpy", "numba"):
        torch.manual_seed(7)
        agent = build_agent(AgentConfig(name="dbql"), model, 1, np.random.default_rng(8), backprop=mode)
        for s in np.random.default_rng(9).choice(np.flatnonzero(~model.terminal), size=500):
            agent.remember(int(s), 0, 0.0, 0, False)
        agents.append(agent)
    for _ in range(300):
        for agent in agents:
            agent.learn()
    numpy_flat, numba_flat = (a._online_flat.flat.numpy() for a in agents)
    np.testing.assert_allclose(numba_flat, numpy_flat, rtol=1e-3, atol=1e-4)
    assert agents[1].timers.counts["target"] == 300


@pytest.mark.parametrize("env", ["elevators", "cdrive2", "gridworld", "blocksworld"])
def test_compiled_greedy_action_equals_the_numpy_rule(env: str) -> None:
    from dbql_cli.agents.targets import greedy_action, numpy_value_function

    model = load_model(env)
    torch.manual_seed(10)
    agent = build_agent(AgentConfig(name="dbql"), model, 1, np.random.default_rng(11), backprop="numba")
    assert agent._compiled_acting is not None
    with torch.no_grad():  # weights that make the actions differ, V on the rewards' scale
        for p in agent.online.parameters():
            p.add_(torch.randn_like(p) * 0.3)
        agent.online[-1].weight.mul_(100.0)
    value = numpy_value_function(agent.online, model)
    states = np.flatnonzero(~model.terminal)[:400]
    got = [agent.compute_greedy_action(int(s)) for s in states]
    want = [greedy_action(int(s), value, model, agent.gamma) for s in states]
    assert got == want
    assert len(set(got)) > 3  # not one action everywhere
    assert all(agent.model.pair_index[s, a] >= 0 for s, a in zip(states, got, strict=True))  # available


def _modules(kind: str, model, seed: int) -> list:
    from dbql_cli.config import ICMConfig, RNDConfig
    from dbql_cli.exploration.curiosity import build_curiosity

    cfg = ICMConfig() if kind == "icm" else RNDConfig()
    return [
        build_curiosity(kind, cfg, model, torch.Generator().manual_seed(seed), m) for m in ("numpy", "numba")
    ]


@pytest.mark.parametrize("kind", ["icm", "rnd"])
@pytest.mark.parametrize("env", ["elevators", "blocksworld"])
def test_compiled_curiosity_gradients_equal_the_numpy_ones(env: str, kind: str) -> None:
    model = load_model(env)
    modules = _modules(kind, model, 12)
    assert modules[0]._compiled is None and modules[1]._compiled is not None
    rng = np.random.default_rng(13)
    states = rng.choice(np.flatnonzero(~model.terminal), size=20)
    actions = np.asarray([rng.choice(np.flatnonzero(model.action_mask[s])) for s in states], dtype=np.int64)
    nxt = np.asarray(
        [model.step_one(int(s), int(a), rng)[0] for s, a in zip(states, actions)], dtype=np.int64
    )
    x, x_next = modules[0].features(states), modules[0].features(nxt)
    numpy_grads = [g.copy() for g in modules[0].gradients(x, actions, x_next)]
    numba_grads = modules[1].gradients(x, actions, x_next)
    for want, got in zip(numpy_grads, numba_grads, strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-6)
        assert np.abs(want).sum() > 0
    np.testing.assert_allclose(modules[1].batch_raw, modules[0].batch_raw, rtol=1e-5)


@pytest.mark.parametrize("kind", ["icm", "rnd"])
@pytest.mark.parametrize("env", ["elevators", "blocksworld"])
def test_compiled_curiosity_rewards_equal_the_numpy_ones(env: str, kind: str) -> None:
    model = load_model(env)
    modules = _modules(kind, model, 14)
    rng = np.random.default_rng(15)
    succ = model.successors(rng.choice(np.flatnonzero(~model.terminal), size=25))  # a DP target's transitions
    s = np.flatnonzero(~model.terminal)[rng.integers(0, 100, succ.out_pair.size)]
    a, s2 = succ.pair_action[succ.out_pair], succ.out_next  # int32, as the targets pass them
    want = modules[0].raw_intrinsic(s, a, s2)
    got = modules[1].raw_intrinsic(s, a, s2)
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-7)
    assert np.unique(want).size > 10 and np.all(modules[1]._mark == -1)


@pytest.mark.parametrize("resample", [False, True])
def test_compiled_noisy_acting_equals_the_numpy_rule(resample: bool) -> None:
    """NoisyNet acts through its built noisy weights: the kernel sees the current sample."""
    from dbql_cli.agents.targets import greedy_action

    model = load_model("elevators")
    torch.manual_seed(16)
    agents = [
        build_agent(AgentConfig(name="dbql"), model, 1, np.random.default_rng(17), noisy=True, backprop=m)
        for m in ("numpy", "numba")
    ]
    assert agents[1]._compiled_acting is not None and agents[0]._compiled_acting is None
    agents[1].load_state_dict(agents[0].state_dict())
    states = np.flatnonzero(~model.terminal)[:300]
    for _ in range(3):
        if resample:  # a new sample for both (the same draws: same generator state)
            for agent in agents:
                agent.resample_noise()
        got = [agents[1].compute_greedy_action(int(s)) for s in states]
        want = [greedy_action(int(s), agents[0].v_acting, model, agents[0].gamma) for s in states]
        assert got == want and len(set(got)) > 1


@pytest.mark.parametrize("masked", [True, False])
def test_compiled_dqn_targets_and_gradients_equal_the_numpy_ones(masked: bool) -> None:
    from dbql_cli.agents.targets import dqn_targets
    from dbql_cli.config import DQNConfig

    model = load_model("blocksworld")
    torch.manual_seed(18)
    agent = build_agent(DQNConfig(mask=masked), model, 1, np.random.default_rng(19), backprop="numba")
    assert agent._compiled_target is not None and agent._compiled_online is not None
    rng = np.random.default_rng(20)
    next_states = rng.choice(model.num_states, size=25)  # terminal ones too
    done = rng.random(25) < 0.2
    rewards = rng.normal(size=25)
    got = agent._compiled_q_targets(rewards, next_states, done)
    want = dqn_targets(rewards, next_states, done, agent._target_q, model, agent.gamma, masked=masked)
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-6)
    assert not np.allclose(got, rewards)  # the bootstrap term is there
    # the Q step's gradients against autograd
    states = rng.choice(np.flatnonzero(~model.terminal), size=25)
    actions = rng.integers(0, model.num_actions, size=25)
    x = np.ascontiguousarray(model.observe(states), dtype=np.float32)
    agent._compiled_gradients(Regression(states, got, actions), x)
    q = agent.online(torch.from_numpy(x)).gather(1, torch.from_numpy(actions).unsqueeze(1)).squeeze(1)
    ((q - torch.from_numpy(got).float()) ** 2).mean().backward()
    for g, p in zip(agent._adam.grad_views(agent.online), agent.online.parameters(), strict=True):
        np.testing.assert_allclose(g, p.grad.numpy(), rtol=1e-4, atol=1e-4)


def test_compiled_noisy_learning_step_equals_the_numpy_one() -> None:
    """NoisyNet's target (the target network's current sample) and its gradients for μ and
    σ through the built noisy weights, against the NumPy forms."""
    model = load_model("elevators")
    torch.manual_seed(21)
    agents = [
        build_agent(AgentConfig(name="dbql"), model, 1, np.random.default_rng(22), noisy=True, backprop=m)
        for m in ("numpy", "numba")
    ]
    numpy_agent, numba_agent = agents
    assert numba_agent._compiled_noisy is not None and numba_agent._compiled_target is not None
    numba_agent.load_state_dict(numpy_agent.state_dict())
    for agent in agents:
        agent._online_noise()  # the same draws (same generator state)
        agent._target_noise()
    states = np.random.default_rng(23).choice(np.flatnonzero(~model.terminal), size=25)
    want_y = dp_targets(states, numpy_agent.v_target, model, numpy_agent.gamma, 1)
    got_y = numba_agent._compiled_targets(states)
    np.testing.assert_allclose(got_y, want_y, rtol=1e-5, atol=1e-5)
    x = np.ascontiguousarray(model.observe(states), dtype=np.float32)
    numpy_agent._engine.forward(x)
    out = numpy_agent._engine.forward(x)
    numpy_agent._engine.backward((2.0 / 25) * (out - want_y.astype(np.float32)[:, None]))
    numba_agent._compiled_gradients(Regression(states, want_y), x)
    for want, got in zip(
        numpy_agent._adam.grad_views(numpy_agent.online),
        numba_agent._adam.grad_views(numba_agent.online),
        strict=True,
    ):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-5)
        assert np.abs(want).sum() > 0


@pytest.mark.parametrize("masked", [True, False])
def test_compiled_dqn_acting_equals_the_numpy_rule(masked: bool) -> None:
    from dbql_cli.config import DQNConfig

    model = load_model("blocksworld")
    torch.manual_seed(21)
    agents = [
        build_agent(DQNConfig(mask=masked), model, 1, np.random.default_rng(22), backprop=mode)
        for mode in ("numpy", "numba")
    ]
    agents[1].online.load_state_dict(agents[0].online.state_dict())
    assert agents[0]._compiled_acting is None and agents[1]._compiled_acting is not None
    states = np.flatnonzero(~model.terminal)[:400]
    got = [agents[1].compute_greedy_action(int(s)) for s in states]
    want = [agents[0].compute_greedy_action(int(s)) for s in states]
    assert got == want and len(set(got)) > 3
    available = [model.pair_index[s, a] >= 0 for s, a in zip(states, got, strict=True)]
    assert all(available) if masked else not all(available)  # unmasked: it picks unavailable ones


def test_compiled_soft_update_gives_torchs_lerp_bits() -> None:
    rng = np.random.default_rng(23)
    for size in (1, 7, 64, 5697, 44741):  # vector lengths with and without a scalar tail
        target, online = (rng.normal(size=size).astype(np.float32) for _ in range(2))
        want = torch.from_numpy(target.copy()).lerp_(torch.from_numpy(online), 0.005).numpy()
        compiled.soft_update(target, online, np.float32(0.005))
        assert np.array_equal(target.view(np.int32), want.view(np.int32))


def test_compiled_unique_inverse_equals_numpys() -> None:
    rng = np.random.default_rng(24)
    mark = np.full(300, -1, dtype=np.int64)
    for size in (0, 1, 25, 200):
        values = rng.integers(0, 300, size=size)
        uniq, inverse = compiled.unique_inverse(values, mark)
        want_uniq, want_inverse = np.unique(values, return_inverse=True)
        np.testing.assert_array_equal(uniq, want_uniq)
        np.testing.assert_array_equal(inverse, want_inverse)
        assert (mark == -1).all()  # the scratch array is left as found


def test_noisy_layer_build_has_numpys_bits():
    """compiled.build_noisy_layer = NumPy's multiply.outer, multiply, add, bit for bit."""
    rng = np.random.default_rng(4)
    out_f, in_f = 37, 53
    e_out, e_in, mu_b, sigma_b = (
        rng.standard_normal(n).astype(np.float32) for n in (out_f, in_f, out_f, out_f)
    )
    mu_w, sigma_w = (rng.standard_normal((out_f, in_f)).astype(np.float32) for _ in range(2))
    w, b = np.empty((out_f, in_f), np.float32), np.empty(out_f, np.float32)
    compiled.build_noisy_layer(e_out, e_in, sigma_w, mu_w, w, sigma_b, mu_b, b)
    expected_w = np.multiply.outer(e_out, e_in) * sigma_w + mu_w
    assert np.array_equal(w.view(np.uint32), expected_w.view(np.uint32))
    assert np.array_equal(b.view(np.uint32), (sigma_b * e_out + mu_b).view(np.uint32))
