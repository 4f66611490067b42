"""Every learning step of every agent, each test failing on the obvious bug: the soft
update's direction, targets from the target network and predictions from the online one,
the NBuffer term of dbql_s n > 1, DQN's masked / unmasked max and Double DQN's target —
under both learner implementations (``train.backprop``)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dbql_cli.agents import build_agent
from dbql_cli.agents.targets import dp_targets, dqn_targets, enumerate_paths, matrix_targets
from dbql_cli.config import AGENTS
from dbql_cli.envs.registry import load_model
from dbql_cli.nn.learner import EPS, make_learner
from dbql_cli.nn.modules import build_network, state_dict_tensors
from dbql_cli.nn.networks import network_spec

GAMMA, C = 0.9, 7.0  # the target network is made to output the constant C
BACKPROPS = ("numba", "torch")
backprops = pytest.mark.parametrize("backprop", BACKPROPS)


@pytest.fixture(scope="module")
def model():
    return load_model("cdrive2")


def agent_with_data(model, name: str, n: int = 1, *, backprop: str, noisy: bool = False, **options):
    """An agent whose buffers hold 200 transitions of random episodes."""
    cfg = AGENTS[name](gamma=GAMMA, batch_size=16, **options)
    agent = build_agent(
        cfg,
        model,
        n,
        np.random.default_rng(0),
        noisy=noisy,
        backprop=backprop,
        net_rng=np.random.default_rng(0),
    )
    assert agent.learner.implementation == backprop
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


def set_last_layer(agent, which: str, biases) -> None:
    """The network's last layer: weights 0, bias ``biases`` (V ≡ C, or Q(·, a) = biases[a])."""
    params = agent.learner.parameters(which)
    params["4.weight"][...] = 0.0
    params["4.bias"][...] = np.asarray(biases, dtype=np.float32)


def constant_target(agent, biases) -> None:
    set_last_layer(agent, "target", biases)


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


def close(got, want) -> None:
    np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)  # float32 network outputs of C


def autograd_gradients(agent, terms) -> dict[str, np.ndarray]:
    """dL/dθ of L = Σ_terms mean((ŷ − y)²), ŷ the online network's outputs on the terms'
    states (the Q column of their actions), by torch autograd on a copy of θ."""
    net = build_network(agent.spec)
    net.load_state_dict(state_dict_tensors(agent.learner.parameters("online")))
    loss = 0.0
    for term in terms:
        out = net(torch.from_numpy(agent.features_of(term.states)))
        columns = np.zeros(term.states.size, np.int64) if term.actions is None else term.actions
        pred = out[torch.arange(term.states.size), torch.from_numpy(np.asarray(columns, np.int64))]
        loss = loss + ((pred - torch.from_numpy(np.asarray(term.targets)).float()) ** 2).mean()
    loss.backward()
    return {name: p.grad.numpy() for name, p in net.named_parameters()}


def assert_fit_trains_the_online_network(agent, terms) -> None:
    """``learner.fit(terms)`` on a fresh learner is Adam's first step on the online network,
    θ ← θ − lr·g/(|g| + ε) elementwise for any betas (g: :func:`autograd_gradients`), and
    leaves θ' alone.
    Elements whose gradient is within rounding of 0 may take either sign."""
    learner = agent.learner
    assert learner.adam.steps == 0
    lr = agent.cfg.lr
    grads = autograd_gradients(agent, terms)
    online = {k: v.copy() for k, v in learner.parameters("online").items()}
    target = {k: v.copy() for k, v in learner.parameters("target").items()}
    learner.fit(terms)
    compared = 0
    for name, g in grads.items():
        step = learner.parameters("online")[name].astype(np.float64) - online[name]
        want = -lr * g / (np.abs(g) + EPS)
        clear = np.abs(g) > 1e-4 * np.abs(g).max()
        compared += clear.sum()
        np.testing.assert_allclose(step[clear], want[clear], rtol=1e-3, atol=lr * 1e-4, err_msg=name)
        assert np.all(np.abs(step) <= lr * (1 + 1e-3)), name
    assert compared > 0.25 * sum(g.size for g in grads.values())  # Q: one column per row has a gradient
    for k, v in target.items():
        np.testing.assert_array_equal(learner.parameters("target")[k], v)


# -- soft update ------------------------------------------------------------------------------


def soft_update_is_correct(backprop: str, update) -> bool:
    """θ' moves toward θ by τ; θ stays."""
    spec = network_spec("value", 3, 1)
    learner = make_learner(spec, lambda s: s, lr=0.01, rng=np.random.default_rng(0), implementation=backprop)
    for v in learner.parameters("online").values():
        v += 1.0  # online and target differ
    theta = {k: v.copy() for k, v in learner.parameters("online").items()}
    theta_t = {k: v.copy() for k, v in learner.parameters("target").items()}
    update(learner, 0.1)
    online, target = learner.parameters("online"), learner.parameters("target")
    moved = all(
        np.allclose(target[k], 0.1 * theta[k] + 0.9 * theta_t[k], rtol=1e-6, atol=1e-6) for k in theta
    )
    kept = all(np.array_equal(online[k], theta[k]) for k in theta)
    return moved and kept


def toward_the_target(learner, tau: float) -> None:  # the wrong network moves
    for k, v in learner.parameters("online").items():
        v += tau * (learner.parameters("target")[k] - v)


@backprops
def test_soft_update_moves_the_target_toward_the_online_network_by_tau(backprop):
    assert soft_update_is_correct(backprop, lambda learner, tau: learner.soft_update(tau))
    # The check catches the thesis's reversed Alg. 1 line 20 (θ' ← (1−τ)θ + τθ') …
    assert not soft_update_is_correct(backprop, lambda learner, tau: learner.soft_update(1.0 - tau))
    # … and an update of the wrong network.
    assert not soft_update_is_correct(backprop, toward_the_target)


@backprops
@pytest.mark.parametrize("name", ["dqn", "ddqn", "dbql_s", "dbql", "dbql_m"])
def test_learn_soft_updates_after_the_adam_step(model, name, backprop):
    agent = agent_with_data(model, name, tau=0.25, backprop=backprop)
    before = {k: v.copy() for k, v in agent.learner.parameters("target").items()}
    online_before = {k: v.copy() for k, v in agent.learner.parameters("online").items()}
    agent.learn()
    online = agent.learner.parameters("online")
    assert any(not np.array_equal(online[k], online_before[k]) for k in online)  # the Adam step ran
    for k, v in agent.learner.parameters("target").items():
        np.testing.assert_allclose(v, 0.25 * online[k] + 0.75 * before[k], rtol=1e-6, atol=1e-7)


# -- targets from θ', predictions from θ -------------------------------------------------------


@backprops
@pytest.mark.parametrize(
    ("name", "n"),
    [("dqn", 1), ("ddqn", 1), ("dbql_s", 1), ("dbql", 1), ("dbql_dp", 2), ("dbql_m", 1), ("dbql_m", 3)],
)
def test_targets_come_from_the_target_network_and_predictions_from_the_online_one(model, name, n, backprop):
    agent = agent_with_data(model, name, n, backprop=backprop)
    constant_target(agent, np.full(1 if agent.kind == "value" else model.num_actions, C))
    seen = record_samples(agent.buffer)
    terms = agent.regressions()
    (term,) = terms
    batch = seen[0]
    s = batch["state"]
    if name in ("dqn", "ddqn", "dbql_s"):
        y = batch["reward"] + GAMMA * C * ~batch["done"]
    elif name == "dbql_m":
        y = matrix_targets(enumerate_paths(s, model, GAMMA, n), const)
    else:
        y = dp_targets(s, const, model, GAMMA, n)
    np.testing.assert_array_equal(term.states, s)
    close(term.targets, y)
    if agent.kind == "q":
        np.testing.assert_array_equal(term.actions, batch["action"])
    else:
        assert term.actions is None
    assert_fit_trains_the_online_network(agent, terms)


@backprops
def test_dbql_s_n_step_adds_the_nbuffer_term(model, backprop):
    agent = agent_with_data(model, "dbql_s", 3, backprop=backprop)
    constant_target(agent, [C])
    one, nstep = record_samples(agent.buffer), record_samples(agent.nbuffer)
    terms = agent.regressions()
    assert len(terms) == 2
    b1, bn = one[0], nstep[0]
    y1 = b1["reward"] + GAMMA * C * ~b1["done"]
    # R^n is summed from the window's raw steps at learning time (NStepBuffer.returns)
    yn = agent.nbuffer.returns(bn) + bn["discount"] * C  # discount = γ^k·(1 − terminated)
    np.testing.assert_array_equal(terms[0].states, b1["state"])
    np.testing.assert_array_equal(terms[1].states, bn["state"])
    close(terms[0].targets, y1)
    close(terms[1].targets, yn)
    assert set(np.round(bn["discount"], 9)) <= {0.0, round(GAMMA, 9), round(GAMMA**2, 9), round(GAMMA**3, 9)}
    # the step is on both terms: without the NBuffer's, some gradients would change sign
    g_both, g_one = autograd_gradients(agent, terms), autograd_gradients(agent, terms[:1])
    assert any((np.sign(g_both[k]) != np.sign(g_one[k])).any() for k in g_both)
    assert_fit_trains_the_online_network(agent, terms)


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


@backprops
@pytest.mark.parametrize("mask", [True, False])
@pytest.mark.parametrize("name", ["dqn", "ddqn"])
def test_dqn_agent_uses_its_max_in_target_and_action(model, name, mask, backprop):
    agent = agent_with_data(model, name, mask=mask, backprop=backprop)
    biases = 10.0 * np.arange(model.num_actions)  # Q(s, a) = 10·a: the last action is best
    constant_target(agent, biases)
    set_last_layer(agent, "online", biases)  # Double DQN's argmax agrees with the max
    seen = record_samples(agent.buffer)
    (term,) = agent.regressions()
    b = seen[0]
    best = np.where(model.action_mask[b["next_state"]], biases, -np.inf).max(axis=1) if mask else biases.max()
    y = b["reward"] + GAMMA * np.where(b["done"], 0.0, best)
    close(term.targets, y)
    # Acting: the same max (the online network prefers the last action).
    s = int(np.flatnonzero(~model.terminal & ~model.action_mask[:, -1])[0])
    a = agent.greedy_action(s)
    assert a == (int(np.flatnonzero(model.action_mask[s])[-1]) if mask else model.num_actions - 1)


# -- Double DQN -------------------------------------------------------------------------------------


def next_state_batch(model, size: int = 60):
    """Next states with terminal ones (no action available), some flagged done."""
    rng = np.random.default_rng(2)
    nxt = np.concatenate(
        [rng.choice(np.flatnonzero(~model.terminal), size=size), np.flatnonzero(model.terminal)]
    )
    return rng.normal(size=nxt.size), nxt, rng.random(nxt.size) < 0.2


@backprops
@pytest.mark.parametrize("mask", [True, False])
def test_ddqn_target_scores_the_online_argmax_with_the_target_network(model, mask, backprop):
    """y = r + γ·Q_θ'(s', argmax_a Q_θ(s', a)) (argmax over the available actions when
    masked; y = r after termination or without an available action): with an online network
    preferring late actions and a target network preferring early ones it differs from DQN's
    r + γ·max_a Q_θ'(s', a)."""
    agents = {name: agent_with_data(model, name, mask=mask, backprop=backprop) for name in ("dqn", "ddqn")}
    a = np.arange(model.num_actions)
    up, down = 10.0 * a, 10.0 * (model.num_actions - 1 - a)
    for agent in agents.values():
        set_last_layer(agent, "online", up)
        set_last_layer(agent, "target", down)
    rewards, nxt, done = next_state_batch(model)
    masks = model.action_mask[nxt] if mask else np.ones((nxt.size, model.num_actions), dtype=bool)
    live = masks.any(axis=1) & ~done
    choice = np.where(masks, up, -np.inf).argmax(axis=1)  # the online network's pick
    ddqn = rewards + GAMMA * np.where(live, down[choice], 0.0)
    dqn = rewards + GAMMA * np.where(live, np.where(masks, down, -np.inf).max(axis=1, initial=-np.inf), 0.0)
    close(agents["ddqn"].target_values(rewards, nxt, done), ddqn)
    close(agents["dqn"].target_values(rewards, nxt, done), dqn)
    several = live & (masks.sum(axis=1) > 1)  # where the two picks can differ
    assert several.sum() > 10 and np.all(np.abs(ddqn - dqn)[several] > 1.0)
    assert (~live).sum() > 3
    # the learning step uses it on its minibatch
    seen = record_samples(agents["ddqn"].buffer)
    (term,) = agents["ddqn"].regressions()
    b = seen[0]
    m = model.action_mask[b["next_state"]] if mask else np.ones((b["next_state"].size, a.size), dtype=bool)
    pick = np.where(m, up, -np.inf).argmax(axis=1)
    close(term.targets, b["reward"] + GAMMA * np.where(~b["done"] & m.any(axis=1), down[pick], 0.0))


@backprops
@pytest.mark.parametrize("mask", [True, False])
def test_ddqn_target_on_state_dependent_networks(model, mask, backprop):
    """The same formula with online and target networks that disagree state by state."""
    agent = agent_with_data(model, "ddqn", mask=mask, backprop=backprop)
    state = agent.learner.state_dict()
    rng = np.random.default_rng(3)
    for which in ("online", "target"):
        for v in state[which].values():
            v += rng.normal(scale=0.5, size=v.shape).astype(np.float32)
        state[which]["4.weight"] *= np.float32(20.0)
    agent.learner.load_state_dict(state)
    rewards, nxt, done = next_state_batch(model)
    q_online, q_target = agent.q_values(nxt, "online"), agent.q_values(nxt, "target")
    masks = model.action_mask[nxt] if mask else np.ones_like(q_online, dtype=bool)
    live = masks.any(axis=1) & ~done
    choice = np.where(masks, q_online, -np.inf).argmax(axis=1)
    want = rewards + GAMMA * np.where(live, q_target[np.arange(nxt.size), choice], 0.0)
    close(agent.target_values(rewards, nxt, done), want)
    q_fn = lambda s: agent.q_values(s, "target")  # noqa: E731
    dqn = dqn_targets(rewards, nxt, done, q_fn, model, GAMMA, masked=mask)
    assert np.abs(want - dqn).max() > 1.0  # the networks do disagree here


# -- the greedy-action cache --------------------------------------------------------------------


@backprops
@pytest.mark.parametrize("name", ["dqn", "ddqn"])
def test_dqn_greedy_action_follows_loaded_weights(model, name, backprop):
    """Acting caches greedy actions per state between weight changes: a loaded snapshot
    that prefers another action must change the action."""
    agent = agent_with_data(model, name, backprop=backprop)
    s = int(np.flatnonzero(~model.terminal & (model.action_mask.sum(axis=1) > 1))[0])
    available = np.flatnonzero(model.action_mask[s])

    def preferring(action: int) -> dict:
        state = agent.state_dict()
        online = state["learner"]["online"]
        online["4.weight"][...] = 0.0
        online["4.bias"][...] = (np.arange(model.num_actions) == action) * 50.0
        return state

    agent.load_state_dict(preferring(int(available[0])))
    assert agent.greedy_action(s) == available[0]
    agent.load_state_dict(preferring(int(available[-1])))
    assert agent.greedy_action(s) == available[-1]


@backprops
@pytest.mark.parametrize("name", ["dqn", "ddqn", "dbql"])
def test_greedy_cache_is_dropped_when_weights_or_noise_change(model, name, backprop):
    agent = agent_with_data(model, name, backprop=backprop)
    s = int(np.flatnonzero(~model.terminal)[0])
    agent.greedy_action(s)
    assert s in agent.greedy_cache
    agent.learn()
    agent.greedy_action(s + 1)
    assert s not in agent.greedy_cache
    agent.greedy_action(s)
    agent.load_state_dict(agent.state_dict())
    agent.greedy_action(s + 1)
    assert s not in agent.greedy_cache
    noisy = build_agent(
        AGENTS[name](gamma=GAMMA, batch_size=16),
        model,
        1,
        np.random.default_rng(0),
        noisy=True,
        backprop=backprop,
    )
    noisy.greedy_action(s)
    noisy.resample_noise()
    noisy.greedy_action(s + 1)
    assert s not in noisy.greedy_cache


@pytest.mark.parametrize("name", ["dbql", "dqn"])
@backprops
def test_learning_diagnostics_are_the_steps_loss_error_value_and_gradient(model, name, backprop):
    """FitStats against torch autograd on the same batch: loss, mean |TD|, mean V / max Q, the
    gradient's norm; the episode's means, and NaN for an episode without a learning step."""
    agent = agent_with_data(model, name, backprop=backprop)
    reference = build_network(agent.spec)
    reference.load_state_dict(state_dict_tensors(agent.learner.parameters("online")))
    terms = agent.regressions()
    stats = agent.learner.fit(terms)
    (term,) = terms
    out = reference(torch.from_numpy(agent.features_of(term.states)))
    column = 0 if term.actions is None else torch.from_numpy(term.actions)
    prediction = out[torch.arange(term.states.size), column]
    y = torch.from_numpy(np.asarray(term.targets, dtype=np.float32))
    loss = ((prediction - y) ** 2).mean()
    loss.backward()
    prediction = prediction.detach()
    norm = torch.linalg.vector_norm(torch.cat([p.grad.reshape(-1) for p in reference.parameters()]))
    assert stats.loss == pytest.approx(loss.item(), rel=1e-4)
    assert stats.td_error == pytest.approx(float((prediction - y).abs().mean()), rel=1e-4)
    assert stats.value == pytest.approx(float(out.detach().max(dim=1).values.mean()), rel=1e-4, abs=1e-6)
    assert stats.target == pytest.approx(float(term.targets.mean()))
    assert stats.grad_norm == pytest.approx(float(norm), rel=1e-4)

    assert np.isnan(agent.episode_diagnostics()[:-1]).all()  # no step through learn() yet
    agent.learn()
    agent.learn()
    loss_, td, value, extrinsic, intrinsic, grad, fill = agent.episode_diagnostics()
    assert intrinsic == 0.0 and np.isfinite([loss_, td, value, extrinsic, grad]).all()
    assert fill == len(agent.buffer) == 200
    assert np.isnan(agent.episode_diagnostics()[:-1]).all()  # reset for the next episode


@backprops
def test_the_intrinsic_part_of_the_target_is_the_mean_bonus_it_scored(model, backprop):
    """With a bonus of 0.5 per transition, target_intrinsic is 0.5 and the extrinsic part is
    the rest of the mean target."""
    cfg = AGENTS["dbql_s"](gamma=GAMMA, batch_size=16)
    bonus = lambda s, a, s2: np.full(np.size(s), 0.5)  # noqa: E731
    agent = build_agent(cfg, model, 1, np.random.default_rng(0), bonus_fn=bonus, backprop=backprop)
    agent.buffer.load_state_dict(agent_with_data(model, "dbql_s", backprop=backprop).buffer.state_dict())
    agent.learn()
    _, _, _, extrinsic, intrinsic, _, _ = agent.episode_diagnostics()
    assert intrinsic == 0.5
    agent.rng = np.random.default_rng(5)
    (term,) = agent.regressions()
    agent.rng = np.random.default_rng(5)
    agent.learn()
    assert agent.episode_diagnostics()[3] == pytest.approx(term.targets.mean() - 0.5)
