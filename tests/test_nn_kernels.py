"""One equivalence test per kernel of ``dbql_cli/nn/kernels.py`` against its reference —
the ``torch`` implementation (``nn/modules.py``, ``TorchLearner``, plain autograd,
``torch.optim.Adam``) or the NumPy rules (``envs/bellman.py``, ``agents/targets.py``) on
the torch learner's outputs — and the two learners against each other.

Tolerances are float32 rounding: the kernels and torch sum the same float32 products in
another order. Unless a test says otherwise, ``rtol=1e-5`` and an ``atol`` of 1e-6 times
the scale of the compared values (:func:`close`)."""

from __future__ import annotations

import functools
import logging

import numpy as np
import pytest
import torch

from dbql_cli.agents import build_agent
from dbql_cli.agents.targets import CacheStats, dp_targets, dqn_targets
from dbql_cli.config import AgentConfig, DBQLMConfig, DQNConfig, ICMConfig, RNDConfig
from dbql_cli.envs.bellman import greedy_actions
from dbql_cli.envs.registry import load_model
from dbql_cli.exploration.curiosity import build_curiosity
from dbql_cli.nn import kernels
from dbql_cli.nn.learner import NumbaAdam, NumbaLearner, Regression, TorchLearner, make_learner
from dbql_cli.nn.modules import build_network, state_dict_tensors
from dbql_cli.nn.networks import (
    init_parameters,
    layer_names,
    network_spec,
    parameter_names,
    resample_noise,
)

RTOL = 1e-5  # float32 rounding of sums of ≤ 64 products, relative
ATOL = 1e-6  # … and absolute, per unit of the compared values' scale


def close(got, want, rtol: float = RTOL, atol: float = ATOL) -> None:
    """``assert_allclose`` with ``atol`` relative to the largest |want| (gradients and
    outputs come at every scale: a fixed atol would be vacuous for some, too tight for
    others); a reference of all zeros would make a test unable to fail, so it is refused."""
    want = np.asarray(want, dtype=np.float64)
    scale = float(np.abs(want).max()) if want.size else 1.0
    assert scale > 0, "the reference is all zeros"
    np.testing.assert_allclose(np.asarray(got, dtype=np.float64), want, rtol=rtol, atol=atol * scale)


model = functools.cache(load_model)  # each benchmark model once per test process


def torch_net(spec: dict, params: dict[str, np.ndarray]) -> torch.nn.Sequential:
    """The torch reference module of ``spec`` with ``params`` (noisy: training mode, the
    current noise sample)."""
    net = build_network(spec)
    net.load_state_dict(state_dict_tensors(params))
    return net


def plain_weights(spec: dict, params: dict[str, np.ndarray]) -> list[np.ndarray]:
    return [params[name] for name in parameter_names(spec)]


def built_noisy_weights(spec: dict, params: dict[str, np.ndarray]) -> list[np.ndarray]:
    """(w1, b1, …, b3) of a noisy network's current sample, by :func:`kernels.build_noisy_layer`."""
    out = []
    for layer in layer_names(spec):
        p = {k: params[f"{layer}.{k}"] for k in ("weight_mu", "bias_mu", "weight_sigma", "bias_sigma")}
        w, b = np.empty_like(p["weight_mu"]), np.empty_like(p["bias_mu"])
        kernels.build_noisy_layer(
            params[f"{layer}.eps_out"], params[f"{layer}.eps_in"], p["weight_sigma"], p["weight_mu"], w,
            p["bias_sigma"], p["bias_mu"], b,
        )  # fmt: skip
        out += [w, b]
    return out


def random_network(kind: str, noisy: bool, seed: int, in_features: int = 9, actions: int = 6):
    spec = network_spec(kind, in_features, 1 if kind == "value" else actions, noisy=noisy)
    rng = np.random.default_rng(seed)
    params = init_parameters(spec, rng)
    resample_noise(params, rng)
    return spec, params


def torch_regression_loss(net, x, columns, y, sizes) -> torch.Tensor:
    """Σ over terms of mean((ŷ − y)²), written as the learning step's definition."""
    out = net(torch.from_numpy(x))
    pred = out[torch.arange(x.shape[0]), torch.from_numpy(columns)]
    err = (pred - torch.from_numpy(y).float()) ** 2
    return sum(chunk.mean() for chunk in torch.split(err, sizes))


def regression_batch(rng, in_features: int, out: int, sizes: tuple[int, ...]):
    n = sum(sizes)
    x = rng.normal(size=(n, in_features)).astype(np.float32)
    columns = rng.integers(0, out, n) if out > 1 else np.zeros(n, np.int64)
    y = rng.normal(scale=20.0, size=n)
    scale = np.concatenate([np.full(k, 1.0 / k) for k in sizes])
    return x, columns, y, scale


# -- the Learner's kernels ---------------------------------------------------------------------


@pytest.mark.parametrize(("kind", "noisy"), [("value", False), ("q", False), ("value", True), ("q", True)])
def test_mlp_forward_equals_the_torch_module(kind: str, noisy: bool) -> None:
    spec, params = random_network(kind, noisy, seed=1)
    x = np.random.default_rng(2).normal(size=(25, 9)).astype(np.float32)
    weights = (built_noisy_weights if noisy else plain_weights)(spec, params)
    with torch.no_grad():
        want = torch_net(spec, params)(torch.from_numpy(x)).numpy()
    got = kernels.mlp_forward(x, *weights)
    assert got.shape == want.shape == (25, spec["out_features"]) and got.dtype == np.float32
    close(got, want)


@pytest.mark.parametrize(
    ("kind", "sizes"),
    [("value", (25,)), ("value", (16, 9)), ("q", (25,)), ("q", (16, 9, 4))],
    ids=["value", "value-2-terms", "q", "q-3-terms"],
)
def test_regression_gradients_equal_autograd(kind: str, sizes: tuple[int, ...]) -> None:
    """L = Σ_i scale_i·(out[i, column_i] − y_i)² with scale = 1/|term|: Σ_terms mean(…)."""
    spec, params = random_network(kind, False, seed=3)
    x, columns, y, scale = regression_batch(np.random.default_rng(4), 9, spec["out_features"], sizes)
    grads = [np.full_like(p, np.nan) for p in plain_weights(spec, params)]  # overwritten
    kernels.regression_gradients(x, columns, y, scale, *plain_weights(spec, params), *grads)
    net = torch_net(spec, params)
    torch_regression_loss(net, x, columns, y, list(sizes)).backward()
    for got, p in zip(grads, net.parameters(), strict=True):
        close(got, p.grad.numpy())


@pytest.mark.parametrize("kind", ["value", "q"])
def test_noisy_gradients_equal_autograd(kind: str) -> None:
    """Gradients of μ and σ through the built weights of the current noise sample."""
    spec, params = random_network(kind, True, seed=5)
    x, columns, y, scale = regression_batch(np.random.default_rng(6), 9, spec["out_features"], (16, 9))
    eps = [params[f"{layer}.{b}"] for layer in layer_names(spec) for b in ("eps_in", "eps_out")]
    grads = [np.full_like(params[n], np.nan) for n in parameter_names(spec)]
    kernels.noisy_gradients(x, columns, y, scale, *built_noisy_weights(spec, params), *eps, *grads)
    net = torch_net(spec, params)
    torch_regression_loss(net, x, columns, y, [16, 9]).backward()
    named = dict(net.named_parameters())
    for name, got in zip(parameter_names(spec), grads, strict=True):
        close(got, named[name].grad.numpy())


def test_adam_update_equals_torch_adam() -> None:
    """NumbaAdam (``adam_update`` with torch's bias corrections), flush off, over 40 steps of
    gradients of scales 1e-6 … 1 with zeros, against ``torch.optim.Adam``: θ and both moments."""
    rng = np.random.default_rng(7)
    theta0 = rng.normal(size=3000).astype(np.float32)
    adam = NumbaAdam({"w": theta0.copy()}, ["w"], lr=0.005)
    adam.flush = False
    ref = torch.nn.Parameter(torch.from_numpy(theta0.copy()))
    optimizer = torch.optim.Adam([ref], lr=0.005)
    for _ in range(40):
        g = rng.normal(scale=10.0 ** rng.integers(-6, 1), size=theta0.size).astype(np.float32)
        g[rng.random(g.size) < 0.3] = 0.0  # sparse gradients, as from one-hot features
        adam.grad[:] = g
        adam.apply_gradients()
        ref.grad = torch.from_numpy(g.copy())
        optimizer.step()
    state = optimizer.state[ref]
    assert adam.steps == int(state["step"]) == 40
    close(adam.m, state["exp_avg"].numpy())
    close(adam.v, state["exp_avg_sq"].numpy())
    np.testing.assert_allclose(adam.theta, ref.detach().numpy(), rtol=RTOL, atol=ATOL)
    assert np.abs(adam.theta - theta0).max() > 0.05  # it moved (40 steps of up to lr = 0.005 each)


def test_adam_flush_zeroes_subnormal_moments_and_nothing_else() -> None:
    tiny = np.finfo(np.float32).tiny
    rng = np.random.default_rng(8)
    n = 4000
    theta = rng.normal(size=n).astype(np.float32)
    grad = rng.normal(size=n).astype(np.float32)
    m = rng.normal(size=n).astype(np.float32)
    v = rng.random(n).astype(np.float32)
    decaying = rng.random(n) < 0.4  # gradient 0 and moments at the edge of the normal range
    grad[decaying] = 0.0
    # normal inputs whose update is subnormal (0.9·m, 0.999·v): a thread with DAZ alone
    # (subnormal inputs read as 0, seen in a fresh-clone suite) computes the same values
    m[decaying] = (tiny * rng.uniform(1.0, 1.1, decaying.sum())).astype(np.float32)
    v[decaying] = (tiny * rng.uniform(1.0, 1.0009, decaying.sum())).astype(np.float32)
    scalars = [np.float32(a) for a in (0.1, 0.999, 0.001, 1e-8, 0.005)]
    runs = {}
    torch.set_flush_denormal(False)  # the kernel's own flush, not the thread's FTZ/DAZ
    for flush in (False, True):
        t, mm, vv = theta.copy(), m.copy(), v.copy()
        kernels.adam_update(t, grad, mm, vv, *scalars, flush)
        runs[flush] = t, mm, vv
    (t0, m0, v0), (t1, m1, v1) = runs[False], runs[True]
    sub_m = (m0 != 0) & (np.abs(m0) < tiny)
    sub_v = (v0 != 0) & (v0 < tiny)
    assert sub_m.sum() > 100 and sub_v.sum() > 100 and (~(sub_m | sub_v)).sum() > 100
    assert np.all(m1[sub_m] == 0) and np.all(v1[sub_v] == 0)
    np.testing.assert_array_equal(m1[~sub_m], m0[~sub_m])  # nothing else changes, bit for bit
    np.testing.assert_array_equal(v1[~sub_v], v0[~sub_v])
    untouched = ~(sub_m | sub_v)
    np.testing.assert_array_equal(t1[untouched], t0[untouched])


def test_soft_update_equals_torch_lerp() -> None:
    rng = np.random.default_rng(9)
    for size in (1, 7, 64, 5697, 44741):  # vector lengths with and without a scalar tail
        target, online = (rng.normal(size=size).astype(np.float32) for _ in range(2))
        want = torch.from_numpy(target.copy()).lerp_(torch.from_numpy(online), 0.005).numpy()
        kernels.soft_update(target, online, np.float32(0.005))
        np.testing.assert_allclose(target, want, rtol=1e-6, atol=1e-7)


def test_build_noisy_layer_equals_the_noisy_linear_formula() -> None:
    """w = μ_w + σ_w ⊙ (ε_out ⊗ ε_in), b = μ_b + σ_b ⊙ ε_out, as ``NoisyLinear.forward``."""
    rng = np.random.default_rng(10)
    out_f, in_f = 37, 53
    e_out, e_in, mu_b, sigma_b = (
        rng.standard_normal(k).astype(np.float32) for k in (out_f, in_f, out_f, out_f)
    )
    mu_w, sigma_w = (rng.standard_normal((out_f, in_f)).astype(np.float32) for _ in range(2))
    w, b = np.empty((out_f, in_f), np.float32), np.empty(out_f, np.float32)
    kernels.build_noisy_layer(e_out, e_in, sigma_w, mu_w, w, sigma_b, mu_b, b)
    t = {k: torch.from_numpy(a) for k, a in dict(e_out=e_out, e_in=e_in, mu_b=mu_b, sigma_b=sigma_b).items()}
    want_w = torch.from_numpy(mu_w) + torch.from_numpy(sigma_w) * torch.outer(t["e_out"], t["e_in"])
    want_b = t["mu_b"] + t["sigma_b"] * t["e_out"]
    close(w, want_w.numpy())
    close(b, want_b.numpy())


# -- DBQL's target and acting rule ---------------------------------------------------------------


def twins(cfg, env: str, seed: int, n: int = 1, **kwargs):
    """A numba agent (kernels on the compiled model) and a torch one (the NumPy rules on
    torch outputs) with the same weights."""
    agents = [
        build_agent(
            cfg,
            model(env),
            n,
            np.random.default_rng(seed),
            backprop=b,
            net_rng=np.random.default_rng(seed),
            **kwargs,
        )
        for b in ("numba", "torch")
    ]
    numba_agent, torch_agent = agents
    assert numba_agent.kernel_features is not None and torch_agent.kernel_features is None
    for which in ("online", "target"):
        for k, v in numba_agent.learner.parameters(which).items():
            np.testing.assert_array_equal(torch_agent.learner.parameters(which)[k], v)
    return numba_agent, torch_agent


def perturb(agents, seed: int, last_scale: float = 100.0) -> None:
    """The same random change of both agents' weights (online and target): actions that
    differ between states, values on the rewards' scale."""
    rng = np.random.default_rng(seed)
    state = agents[0].learner.state_dict()
    for which in ("online", "target"):
        for k, v in state[which].items():
            if "eps" not in k:
                v += rng.normal(scale=0.3, size=v.shape).astype(np.float32)
        for k in ("4.weight", "4.weight_mu"):
            if k in state[which]:
                state[which][k] *= np.float32(last_scale)
    for agent in agents:
        agent.learner.load_state_dict(state)


@pytest.mark.parametrize(
    ("env", "n", "bonus", "noisy"),
    [
        (env, n, bonus, False)
        for env in ("elevators", "cdrive2", "gridworld")
        for n in (1, 3)
        for bonus in (False, True)
    ]
    + [("racetrack", 2, False, False), ("elevators", 1, False, True), ("cdrive2", 2, True, True)],
)
def test_dp_kernels_equal_dp_targets(env: str, n: int, bonus: bool, noisy: bool) -> None:
    """``dp_tree`` + ``dp_values`` (with ``outcome_transitions`` for the bonus) =
    ``dp_targets`` on the torch learner's target network (noisy: its current sample), and
    the same cache statistics. cdrive2 has several outcomes per action and terminal
    successors; gridworld noise; racetrack a random start."""

    def bonus_fn(s, a, s2):  # a different value for (nearly) every transition
        return ((np.asarray(s) * 31 + np.asarray(a) * 7 + np.asarray(s2)) % 97) / 9.7

    fn = bonus_fn if bonus else None
    agent, reference = twins(AgentConfig(name="dbql_dp"), env, 11, n, bonus_fn=fn, noisy=noisy)
    perturb([agent, reference], 12, last_scale=10.0)
    if noisy:  # a new sample of both networks, the same for both agents
        for a in (agent, reference):
            a.learner.resample_noise("online", "target")
    assert agent.kernel_target and agent.implementations()["target"] == "numba"
    m, rng = model(env), np.random.default_rng(13)
    decision = np.flatnonzero(~m.terminal)
    for _ in range(3):
        states = rng.choice(decision, size=25)  # with repeats
        before = (agent.cache.hits, agent.cache.misses)
        got = agent._kernel_targets(states)
        stats = CacheStats()
        want = dp_targets(states, reference.values("target"), m, agent.gamma, n, bonus_fn=fn, stats=stats)
        close(got, want)
        assert (agent.cache.hits - before[0], agent.cache.misses - before[1]) == (stats.hits, stats.misses)
    assert np.all(agent._mark == -1)  # the scratch array is left as it was found
    if bonus:  # the bonus moves the targets (a kernel that ignored it would fail above)
        plain = dp_targets(states, reference.values("target"), m, agent.gamma, n)
        assert np.abs(plain - got).max() > 1e-3
    if n > 1:  # the depth matters (a kernel that stopped at depth 1 would fail above)
        one = dp_targets(states, reference.values("target"), m, agent.gamma, 1, bonus_fn=fn)
        assert np.abs(one - got).max() > 1e-3


@pytest.mark.parametrize(
    ("env", "n", "weighted", "bonus"),
    [("cdrive2", 3, True, False), ("racetrack", 2, True, False), ("cdrive2", 2, False, True)],
)
def test_path_values_equal_matrix_targets(env: str, n: int, weighted: bool, bonus: bool) -> None:
    """``dbql_m``'s target kernel = ``matrix_targets`` on the torch learner's target network,
    through the agent's learning step (its path cache, prefetch and bonus)."""

    def bonus_fn(s, a, s2):
        return ((np.asarray(s) * 31 + np.asarray(a) * 7 + np.asarray(s2)) % 97) / 9.7

    cfg = DBQLMConfig(weighted=weighted)
    agent, reference = twins(cfg, env, 5, n, bonus_fn=bonus_fn if bonus else None)
    perturb([agent, reference], 6, last_scale=10.0)
    assert (
        agent.implementations()["target"] == "numba" and reference.implementations()["target"] == "reference"
    )
    m, rng = model(env), np.random.default_rng(7)
    for state in rng.choice(np.flatnonzero(~m.terminal), size=200):
        for a in (agent, reference):
            a.remember(int(state), 0, 0.0, int(state), False)
    for _ in range(3):
        (got,), (want,) = agent.regressions(), reference.regressions()  # the same draws
        np.testing.assert_array_equal(got.states, want.states)
        close(got.targets, want.targets)
    assert np.all(agent._mark == -1)
    assert agent.paths.counters() == reference.paths.counters() and agent.paths.builds >= 1


@pytest.mark.parametrize(
    ("env", "noisy"),
    [
        ("elevators", False),
        ("cdrive2", False),
        ("gridworld", False),
        ("blocksworld", False),
        ("elevators", True),
    ],
)
def test_greedy_action_equals_bellman_greedy_actions(env: str, noisy: bool) -> None:
    """``greedy_action`` = ``envs.bellman.greedy_actions`` on the torch learner's online
    network (noisy: through the current sample, also after a resample)."""
    agent, reference = twins(AgentConfig(name="dbql"), env, 14, noisy=noisy)
    perturb([agent, reference], 15)
    m = model(env)
    states = np.concatenate([np.flatnonzero(~m.terminal)[:300], np.flatnonzero(m.terminal)[:3]])
    for _ in range(2 if noisy else 1):
        got = np.array([agent.compute_greedy_action(int(s)) for s in states])
        want = greedy_actions(states, reference.values("online"), m, agent.gamma)
        np.testing.assert_array_equal(got, want)
        assert len(set(got.tolist())) > 3  # not one action everywhere
        live = got >= 0
        assert np.all(m.pair_index[states[live], got[live]] >= 0)  # available
        assert np.all(got[m.terminal[states]] == -1)
        if noisy:  # the same new sample for both (the same generator state)
            agent.resample_noise()
            reference.resample_noise()


@pytest.mark.parametrize("env", ["gridworld", "blocksworld"])
def test_greedy_action_takes_the_first_of_tied_actions(env: str) -> None:
    """V ≡ const (last layer 0): Q(s, ·) ties wherever actions' expected rewards tie."""
    agent, reference = twins(AgentConfig(name="dbql"), env, 16)
    for a in (agent, reference):
        a.learner.parameters("online")["4.weight"][...] = 0.0
        a.learner.parameters("online")["4.bias"][...] = 3.0
    m = model(env)
    states = np.flatnonzero(~m.terminal)[:300]
    got = np.array([agent.compute_greedy_action(int(s)) for s in states])
    want = greedy_actions(states, reference.values("online"), m, agent.gamma)
    np.testing.assert_array_equal(got, want)
    # the ties are there: in some state a later available action has the chosen one's value
    succ = m.successors(states)
    q = np.bincount(
        succ.out_pair, weights=succ.out_prob * (succ.out_reward + agent.gamma * 3.0 * ~succ.out_terminal)
    )
    tied = 0
    for i in range(states.size):
        pairs = np.flatnonzero(succ.pair_state == i)
        best = q[pairs].max()
        winners = succ.pair_action[pairs[q[pairs] == best]]
        tied += winners.size > 1
        assert got[i] == winners[0]
    assert tied > 5


# -- DQN's acting rule and target ----------------------------------------------------------------


@pytest.mark.parametrize("masked", [True, False])
def test_q_greedy_action_equals_the_numpy_rule(masked: bool) -> None:
    agent, reference = twins(DQNConfig(mask=masked), "blocksworld", 17)
    perturb([agent, reference], 18)
    m = model("blocksworld")
    states = np.flatnonzero(~m.terminal)[:400]
    got = np.array([agent.compute_greedy_action(int(s)) for s in states])
    q = reference.q_values(states)
    want = np.argmax(np.where(m.action_mask[states], q, -np.inf) if masked else q, axis=1)
    np.testing.assert_array_equal(got, want)
    assert len(set(got.tolist())) > 3
    available = m.pair_index[states, got] >= 0
    assert available.all() if masked else not available.all()  # unmasked: it picks unavailable ones


@pytest.mark.parametrize("masked", [True, False])
def test_q_targets_equal_dqn_targets(masked: bool) -> None:
    agent, reference = twins(DQNConfig(mask=masked), "blocksworld", 19)
    perturb([agent, reference], 20, last_scale=10.0)
    m, rng = model("blocksworld"), np.random.default_rng(21)
    next_states = np.concatenate([rng.choice(m.num_states, size=40), np.flatnonzero(m.terminal)[:5]])
    done = rng.random(next_states.size) < 0.2  # terminal states not done too: no action available
    rewards = rng.normal(size=next_states.size)
    got = agent.target_values(rewards, next_states, done)
    q_target = lambda s: reference.q_values(s, "target")  # noqa: E731
    want = dqn_targets(rewards, next_states, done, q_target, m, agent.gamma, masked=masked)
    close(got, want)
    assert not np.allclose(got, rewards)  # the bootstrap term is there
    if masked:  # the masked max differs from the unmasked one
        unmasked = dqn_targets(rewards, next_states, done, q_target, m, agent.gamma, masked=False)
        assert np.abs(unmasked - got).max() > 1e-3


# -- small kernels ------------------------------------------------------------------------------


@pytest.mark.parametrize("env", ["cdrive2", "blocksworld"])
def test_outcome_transitions_equal_the_successors(env: str) -> None:
    m = model(env)
    roots = np.unique(np.random.default_rng(23).choice(m.num_states, size=30))
    s, a, s2 = kernels.outcome_transitions(roots, m.state_ptr, m.pair_ptr, m.pair_action, m.out_next)
    succ = m.successors(roots)
    assert s.size > roots.size
    np.testing.assert_array_equal(s, roots[succ.pair_state[succ.out_pair]])
    np.testing.assert_array_equal(a, succ.pair_action[succ.out_pair])
    np.testing.assert_array_equal(s2, succ.out_next)


# -- the curiosity modules ------------------------------------------------------------------------


def curiosity_twins(kind: str, env: str, seed: int):
    """The numba and the torch module built from the same generator seed (same parameters)."""
    cfg = ICMConfig() if kind == "icm" else RNDConfig()
    modules = [
        build_curiosity(kind, cfg, model(env), np.random.default_rng(seed), b) for b in ("numba", "torch")
    ]
    assert modules[0].params.keys() == modules[1].params.keys()
    for k, v in modules[0].params.items():
        np.testing.assert_array_equal(modules[1].params[k], v)
    return modules


def transitions(env: str, seed: int, size: int):
    m, rng = model(env), np.random.default_rng(seed)
    states = rng.choice(np.flatnonzero(~m.terminal), size=size)
    actions = np.array([rng.choice(np.flatnonzero(m.action_mask[s])) for s in states], dtype=np.int64)
    nxt = np.array([m.step_one(int(s), int(a), rng)[0] for s, a in zip(states, actions)], dtype=np.int64)
    return states, actions, nxt


@pytest.mark.parametrize("kind", ["icm", "rnd"])
@pytest.mark.parametrize("env", ["elevators", "blocksworld"])
def test_curiosity_gradients_equal_autograd(env: str, kind: str) -> None:
    """``icm_gradients`` / ``rnd_gradients`` = autograd of the module's torch loss, and the
    raw rewards they return = ``_torch_raw`` of the batch."""
    numba_module, torch_module = curiosity_twins(kind, env, 24)
    states, actions, nxt = transitions(env, 25, 20)
    x, x_next = numba_module.features(states), numba_module.features(nxt)
    raw = numba_module._kernel_gradients(x, actions, x_next)
    tx, ta, tx_next = torch.from_numpy(x), torch.from_numpy(actions), torch.from_numpy(x_next)
    torch_module.loss(tx, ta, tx_next).backward()
    assert numba_module.adam.trained == torch_module.adam.trained
    for name, got in zip(numba_module.adam.trained, numba_module.adam.grads, strict=True):
        want = torch_module.adam.tensors[name].grad.numpy()
        close(got, want, atol=1e-5)  # a product of 3-4 layers' rounding, with softmax (ICM)
    with torch.no_grad():
        close(raw, torch_module._torch_raw(tx, ta, tx_next).numpy())


@pytest.mark.parametrize("kind", ["icm", "rnd"])
@pytest.mark.parametrize("env", ["elevators", "blocksworld"])
def test_curiosity_raw_intrinsic_equals_the_torch_form(env: str, kind: str) -> None:
    """``icm_raw_intrinsic`` / ``rnd_raw_intrinsic`` on a DP target's transitions (with
    repeats; int64, as ``intrinsic`` passes every caller's indices: the signature training
    compiles, not one of this test's own) = ``_torch_raw``."""
    numba_module, torch_module = curiosity_twins(kind, env, 26)
    m, rng = model(env), np.random.default_rng(27)
    succ = m.successors(rng.choice(np.flatnonzero(~m.terminal), size=25))
    s = np.flatnonzero(~m.terminal)[rng.integers(0, 100, succ.out_pair.size)]
    a, s2 = (v.astype(np.int64) for v in (succ.pair_action[succ.out_pair], succ.out_next))
    got = numba_module.raw_intrinsic(s, a, s2)
    want = torch_module.raw_intrinsic(s, a, s2)
    close(got, want)
    assert np.unique(want).size > 10 and np.all(numba_module._mark == -1)


# -- the two learners ----------------------------------------------------------------------------


def learner_pair(kind: str, noisy: bool, seed: int):
    table = np.random.default_rng(seed + 100).normal(size=(50, 7)).astype(np.float32)
    spec = network_spec(kind, 7, 1 if kind == "value" else 5, noisy=noisy)
    observe = lambda s: table[s]  # noqa: E731
    made = [
        cls(spec, observe, lr=0.005, rng=np.random.default_rng(seed)) for cls in (NumbaLearner, TorchLearner)
    ]
    return made, table


def terms(rng, kind: str) -> list[Regression]:
    out = []
    for size in (16, 9):  # two terms of different sizes, like dbql_s with n > 1
        actions = rng.integers(0, 5, size) if kind == "q" else None
        out.append(Regression(rng.integers(0, 50, size), rng.normal(scale=5.0, size=size), actions))
    return out


def assert_same_parameters(a, b, rtol: float, atol: float) -> None:
    for which in ("online", "target"):
        pa, pb = a.parameters(which), b.parameters(which)
        assert pa.keys() == pb.keys()
        for k in pa:
            np.testing.assert_allclose(pa[k], pb[k], rtol=rtol, atol=atol, err_msg=f"{which} {k}")


@pytest.mark.parametrize(("kind", "noisy"), [("value", False), ("q", False), ("value", True), ("q", True)])
def test_numba_and_torch_learners_agree(kind: str, noisy: bool) -> None:
    """From the same generator: the same parameters and noise, the same outputs, and after
    20 fit + soft-update steps parameters within float32 rounding (measured: ≤ 1e-7 apart)."""
    (numba_l, torch_l), table = learner_pair(kind, noisy, 28)
    assert_same_parameters(numba_l, torch_l, rtol=0, atol=0)
    start = {k: v.copy() for k, v in numba_l.parameters("online").items()}
    for which in ("online", "target"):
        close(numba_l.outputs(table, which), torch_l.outputs(table, which))
    rng = np.random.default_rng(29)
    for _ in range(20):
        batch = terms(rng, kind)
        for learner in (numba_l, torch_l):
            if noisy:
                learner.resample_noise("online", "target")
            learner.fit(batch)
            learner.soft_update(0.1)
    assert numba_l.adam.steps == torch_l.adam.steps == 20
    assert_same_parameters(numba_l, torch_l, rtol=RTOL, atol=ATOL)
    moved = max(np.abs(v - start[k]).max() for k, v in numba_l.parameters("online").items())
    assert moved > 0.05
    for which in ("online", "target"):
        close(numba_l.outputs(table, which), torch_l.outputs(table, which), rtol=RTOL, atol=ATOL)


@pytest.mark.parametrize("noisy", [False, True])
@pytest.mark.parametrize("direction", ["numba->torch", "torch->numba"])
def test_a_learner_state_resumes_in_the_other_implementation(direction: str, noisy: bool) -> None:
    """One learner's state_dict (weights, Adam's moments and step, the noise generator)
    loads into a learner of the other implementation: both then continue alike."""
    (numba_l, torch_l), table = learner_pair("q", noisy, 30)
    source, dest = (numba_l, torch_l) if direction == "numba->torch" else (torch_l, numba_l)
    rng = np.random.default_rng(31)
    for _ in range(5):
        if noisy:
            source.resample_noise("online", "target")
        source.fit(terms(rng, "q"))
        source.soft_update(0.1)
    state = source.state_dict()
    fresh = type(dest)(dest.spec, dest.observe, lr=0.005, rng=np.random.default_rng(99))
    version = fresh.version
    fresh.load_state_dict(state)
    assert fresh.version != version  # greedy caches see the load
    assert_same_parameters(source, fresh, rtol=0, atol=0)
    assert fresh.adam.steps == source.adam.steps == 5
    # the same weights with a new Adam: what a resume that lost the moments would do
    zeros = np.zeros_like(state["adam"]["exp_avg"])
    forgetful = type(dest)(dest.spec, dest.observe, lr=0.005, rng=np.random.default_rng(99))
    forgetful.load_state_dict({**state, "adam": {"step": 0, "exp_avg": zeros, "exp_avg_sq": zeros.copy()}})
    for _ in range(5):
        batch = terms(rng, "q")
        for learner in (source, fresh, forgetful):
            if noisy:
                learner.resample_noise("online", "target")
            learner.fit(batch)
            learner.soft_update(0.1)
    assert_same_parameters(source, fresh, rtol=RTOL, atol=ATOL)
    with pytest.raises(AssertionError):  # the comparison sees Adam's state
        assert_same_parameters(source, forgetful, rtol=RTOL, atol=ATOL)


def test_make_learner_falls_back_to_torch_with_one_warning(caplog) -> None:
    observe = lambda s: np.zeros((np.size(s), 4), np.float32)  # noqa: E731
    two = network_spec("value", 4, 1, hidden=(8, 8))
    three = network_spec("value", 4, 1, hidden=(8, 8, 8))
    with caplog.at_level(logging.WARNING, logger="dbql.nn"):
        assert isinstance(make_learner(two, observe, lr=0.01, rng=np.random.default_rng(0)), NumbaLearner)
        assert not caplog.records
        learner = make_learner(three, observe, lr=0.01, rng=np.random.default_rng(0))
    assert isinstance(learner, TorchLearner)
    (record,) = caplog.records
    assert record.levelno == logging.WARNING and "agent.hidden=[8, 8, 8]" in record.getMessage()
    assert learner.outputs(np.zeros((3, 4), np.float32)).shape == (3, 1)
    # through an agent: one learner, one line
    caplog.clear()
    with caplog.at_level(logging.WARNING, logger="dbql.nn"):
        agent = build_agent(
            AgentConfig(name="dbql", hidden=[16, 16, 16]), model("cdrive2"), 1, np.random.default_rng(0)
        )
    assert agent.learner.implementation == "torch" and agent.kernel_features is None
    assert len([r for r in caplog.records if r.name == "dbql.nn"]) == 1
    with pytest.raises(ValueError, match="allowed: numba, torch"):
        make_learner(two, observe, lr=0.01, rng=np.random.default_rng(0), implementation="numpy")
