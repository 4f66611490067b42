"""Every learning step of every agent, each test failing on the obvious bug: the soft
update's direction, targets from the target network and predictions from the online one,
the NBuffer term of dbql_s n > 1, and DQN's masked / unmasked max."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch

from dbql_cli.agents import build_agent
from dbql_cli.agents.networks import mlp, numpy_forward, soft_update
from dbql_cli.agents.targets import dp_targets, dqn_targets, enumerate_paths, matrix_targets
from dbql_cli.config import AGENTS
from dbql_cli.envs.registry import load_model

GAMMA, C = 0.9, 7.0  # the target network is made to output the constant C


@pytest.fixture(scope="module")
def model():
    return load_model("cdrive2")


def agent_with_data(model, name: str, n: int = 1, *, noisy: bool = False, backprop: str = "numpy", **options):
    """An agent whose buffers hold 200 transitions of random episodes."""
    torch.manual_seed(0)
    cfg = AGENTS[name](gamma=GAMMA, batch_size=16, **options)
    agent = build_agent(cfg, model, n, np.random.default_rng(0), noisy=noisy, backprop=backprop)
    rng = np.random.default_rng(1)
    s, t = int(model.sample_initial_one(rng)), 0
    for _ in range(200):
        a = int(rng.choice(np.flatnonzero(model.action_mask[s])))
        s2, r = model.step_one(s, a, rng)
        done = bool(model.terminal[s2])
        agent.remember(s, a, r, s2, done)
        t += 1
        if done or t == 10:
            agent.end_episode(s2, done)
            s, t = int(model.sample_initial_one(rng)), 0
        else:
            s = s2
    return agent


def constant_target(agent, biases) -> None:
    """θ': last layer weights 0, bias ``biases`` (V' ≡ C, or Q'(·, a) = biases[a])."""
    last = [m for m in agent.target.modules() if isinstance(m, torch.nn.Linear)][-1]
    with torch.no_grad():
        last.weight.zero_()
        last.bias.copy_(torch.as_tensor(biases, dtype=last.bias.dtype))


def record_samples(buffer) -> list[dict]:
    seen: list[dict] = []
    original = buffer.sample

    def sample(batch_size, rng):
        batch = original(batch_size, rng)
        seen.append(batch)
        return batch

    buffer.sample = sample
    original_one = buffer.sample_one

    def sample_one(batch_size, rng):  # a one-field buffer's draw (DBQL's visited states)
        (name,) = buffer.data
        values = original_one(batch_size, rng)
        seen.append({name: values})
        return values

    buffer.sample_one = sample_one
    return seen


def const(states: np.ndarray) -> np.ndarray:
    return np.full(np.size(states), C)


def online_values(agent, states) -> np.ndarray:
    with torch.no_grad():
        return agent.online(agent.observe(states)).double().numpy()


# -- soft update ------------------------------------------------------------------------------


def soft_update_is_correct(update) -> bool:
    """θ' moves toward θ by τ; θ stays."""
    torch.manual_seed(0)
    online, target = mlp(3, 1), mlp(3, 1)
    theta = [p.detach().clone() for p in online.parameters()]
    theta_t = [p.detach().clone() for p in target.parameters()]
    update(target, online, 0.1)
    moved = all(torch.allclose(p, 0.1 * o + 0.9 * t) for p, o, t in zip(target.parameters(), theta, theta_t))
    kept = all(torch.equal(p, o) for p, o in zip(online.parameters(), theta))
    return moved and kept


def test_soft_update_moves_the_target_toward_the_online_network_by_tau():
    assert soft_update_is_correct(soft_update)
    # The check catches the thesis's reversed Alg. 1 line 20 (θ' ← (1−τ)θ + τθ') …
    assert not soft_update_is_correct(lambda t, o, tau: soft_update(t, o, 1.0 - tau))
    # … and an update of the wrong network.
    assert not soft_update_is_correct(lambda t, o, tau: soft_update(o, t, tau))


@pytest.mark.parametrize("name", ["dqn", "dbql_s", "dbql", "dbql_m"])
def test_learn_soft_updates_after_the_adam_step(model, name):
    agent = agent_with_data(model, name, tau=0.25)
    before = [p.detach().clone() for p in agent.target.parameters()]
    agent.learn()
    for p, b, o in zip(agent.target.parameters(), before, agent.online.parameters()):
        torch.testing.assert_close(p, 0.25 * o.detach() + 0.75 * b)


# -- targets from θ', predictions from θ -------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "n"), [("dqn", 1), ("dbql_s", 1), ("dbql", 1), ("dbql_dp", 2), ("dbql_m", 1), ("dbql_m", 3)]
)
def test_targets_come_from_the_target_network_and_predictions_from_the_online_one(model, name, n):
    agent = agent_with_data(model, name, n)
    constant_target(agent, np.full(1 if agent.kind == "value" else model.num_actions, C))
    seen = record_samples(agent.buffer)
    loss = agent.loss()
    batch = seen[0]
    s = batch["state"]
    if name in ("dqn", "dbql_s"):
        y = batch["reward"] + GAMMA * C * ~batch["done"]
    elif name == "dbql_m":
        y = matrix_targets(enumerate_paths(s, model, GAMMA, n), const)
    else:
        y = dp_targets(s, const, model, GAMMA, n)
    pred = online_values(agent, s)
    pred = pred[np.arange(s.size), batch["action"]] if name == "dqn" else pred[:, 0]
    assert loss.item() == pytest.approx(np.mean((pred - y) ** 2), rel=1e-5)
    loss.backward()
    assert all(p.grad is None for p in agent.target.parameters())
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in agent.online.parameters())


def test_dbql_s_n_step_adds_the_nbuffer_term(model):
    agent = agent_with_data(model, "dbql_s", 3)
    constant_target(agent, [C])
    one, nstep = record_samples(agent.buffer), record_samples(agent.nbuffer)
    loss = agent.loss().item()
    b1, bn = one[0], nstep[0]
    y1 = b1["reward"] + GAMMA * C * ~b1["done"]
    # R^n is summed from the window's raw steps at learning time (NStepBuffer.returns)
    yn = agent.nbuffer.returns(bn) + bn["discount"] * C  # discount = γ^k·(1 − terminated)
    term1 = np.mean((online_values(agent, b1["state"])[:, 0] - y1) ** 2)
    termn = np.mean((online_values(agent, bn["state"])[:, 0] - yn) ** 2)
    assert termn > 1e-3  # without the NBuffer term the loss would be term1 alone
    assert loss == pytest.approx(term1 + termn, rel=1e-5)
    assert set(np.round(bn["discount"], 9)) <= {0.0, round(GAMMA, 9), round(GAMMA**2, 9), round(GAMMA**3, 9)}


# -- DQN's max ------------------------------------------------------------------------------------


def test_dqn_target_max_is_masked_or_unmasked(model):
    rng = np.random.default_rng(0)
    q = rng.normal(size=(model.num_states, model.num_actions))
    q[~model.action_mask] += 100.0  # unavailable actions look best
    nxt = np.flatnonzero(~model.terminal)
    rewards, done = np.zeros(nxt.size), np.zeros(nxt.size, dtype=bool)
    masked = dqn_targets(rewards, nxt, done, lambda s: q[s], model, 1.0)
    unmasked = dqn_targets(rewards, nxt, done, lambda s: q[s], model, 1.0, masked=False)
    np.testing.assert_allclose(masked, np.where(model.action_mask[nxt], q[nxt], -np.inf).max(axis=1))
    np.testing.assert_allclose(unmasked, q[nxt].max(axis=1))
    assert (masked < 50).all() and (unmasked > 50).all()


@pytest.mark.parametrize("mask", [True, False])
def test_dqn_agent_uses_its_max_in_target_and_action(model, mask):
    agent = agent_with_data(model, "dqn", mask=mask)
    biases = 10.0 * np.arange(model.num_actions)  # Q'(s, a) = 10·a: the last action is best
    constant_target(agent, biases)
    seen = record_samples(agent.buffer)
    loss = agent.loss().item()
    b = seen[0]
    best = np.where(model.action_mask[b["next_state"]], biases, -np.inf).max(axis=1) if mask else biases.max()
    y = b["reward"] + GAMMA * np.where(b["done"], 0.0, best)
    pred = online_values(agent, b["state"])[np.arange(b["state"].size), b["action"]]
    assert loss == pytest.approx(np.mean((pred - y) ** 2), rel=1e-5)
    # Acting: the same max (online network made to prefer the last action).
    agent.online = copy.deepcopy(agent.target)
    agent.q_acting = numpy_forward(agent.online)
    s = int(np.flatnonzero(~model.terminal & ~model.action_mask[:, -1])[0])
    a = agent.greedy_action(s)
    assert a == (int(np.flatnonzero(model.action_mask[s])[-1]) if mask else model.num_actions - 1)


# -- the greedy-action cache --------------------------------------------------------------------


def test_dqn_greedy_action_follows_loaded_weights(model):
    """Acting caches greedy actions per state between weight changes: a loaded snapshot
    that prefers another action must change the action."""
    agent = agent_with_data(model, "dqn")
    s = int(np.flatnonzero(~model.terminal & (model.action_mask.sum(axis=1) > 1))[0])
    available = np.flatnonzero(model.action_mask[s])

    def preferring(action: int) -> dict:
        other = copy.deepcopy(agent)
        last = [m for m in other.online.modules() if isinstance(m, torch.nn.Linear)][-1]
        with torch.no_grad():
            last.weight.zero_()
            last.bias.copy_(torch.from_numpy((np.arange(model.num_actions) == action) * 50.0))
        return other.state_dict()

    agent.load_state_dict(preferring(int(available[0])))
    assert agent.greedy_action(s) == available[0]
    agent.load_state_dict(preferring(int(available[-1])))
    assert agent.greedy_action(s) == available[-1]


@pytest.mark.parametrize("name", ["dqn", "dbql"])
def test_greedy_cache_is_dropped_when_weights_or_noise_change(model, name):
    agent = agent_with_data(model, name)
    s = int(np.flatnonzero(~model.terminal)[0])
    agent.greedy_action(s)
    assert s in agent.greedy_cache
    agent.learn()
    assert not agent.greedy_cache
    agent.greedy_action(s)
    agent.load_state_dict(agent.state_dict())
    assert not agent.greedy_cache
    torch.manual_seed(0)
    noisy = build_agent(
        AGENTS[name](gamma=GAMMA, batch_size=16), model, 1, np.random.default_rng(0), noisy=True
    )
    noisy.greedy_action(s)
    noisy.resample_noise()
    assert not noisy.greedy_cache
