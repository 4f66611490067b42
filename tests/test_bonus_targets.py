"""An intrinsic bonus (ICM/RND) enters every transition of a TD target, computed when the
target is computed (spec §4): expected targets at every DP level, sampled transitions, and
every step of an n-step window (not frozen when the window was stored)."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from test_targets import figure_4_2_model, random_value_net, value_function

from dbql_cli.agents import build_agent
from dbql_cli.agents.buffers import NStepBuffer, NStepWindow
from dbql_cli.agents.targets import dp_targets
from dbql_cli.config import DBQLSConfig, DQNConfig
from dbql_cli.envs.registry import load_model


class Bonus:
    """b(s, a, s') = scale·(0.5·a + 0.1·s'): changing ``scale`` is "the module learned"."""

    def __init__(self, scale: float = 1.0) -> None:
        self.scale = scale
        self.calls = 0

    def __call__(self, s: np.ndarray, a: np.ndarray, s2: np.ndarray) -> np.ndarray:
        self.calls += 1
        return self.scale * (0.5 * np.asarray(a, dtype=np.float64) + 0.1 * np.asarray(s2, dtype=np.float64))


def test_dp_target_with_a_bonus_by_hand():
    m = figure_4_2_model()  # state 0: a → s'=1 (p .01, r 100), s'=2 (p .99, r 1); a' → s'=3, 4 (p .5, r 10)
    q_a = 0.01 * (100 + 0.0 + 0.1) + 0.99 * (1 + 0.0 + 0.2)
    q_a2 = 0.5 * (10 + 0.5 + 0.3) + 0.5 * (10 + 0.5 + 0.4)
    for n in (1, 2):
        y = dp_targets(np.array([0]), lambda s: np.zeros(np.size(s)), m, 0.9, n, bonus_fn=Bonus())
        assert y[0] == pytest.approx(max(q_a, q_a2)) and q_a2 == pytest.approx(10.85)


def recursive_dp(model, s: int, k: int, value, gamma: float, bonus) -> float:
    """Independent oracle: the recursion of spec §3 over ``model.transitions`` with the bonus
    added to the reward of every (s, a, s') at every depth."""
    best = -np.inf
    for a, outcomes in model.transitions(s).items():
        q = 0.0
        for s2, p, r, terminal in outcomes:
            b = float(bonus(np.array([s]), np.array([a]), np.array([s2]))[0])
            cont = (
                0.0
                if terminal
                else (
                    value(np.array([s2]))[0]
                    if k == 1
                    else recursive_dp(model, s2, k - 1, value, gamma, bonus)
                )
            )
            q += p * (r + b + gamma * cont)
        best = max(best, q)
    return 0.0 if best == -np.inf else best


@pytest.mark.parametrize("n", [1, 2, 3])
def test_dp_target_with_a_bonus_at_every_level_equals_the_recursion(n):
    model = load_model("cdrive2")
    net = random_value_net(model, 0, torch.float64)
    value = value_function(net, model)
    states = np.random.default_rng(n).choice(np.flatnonzero(~model.terminal), size=8)
    batched = dp_targets(states, value, model, 0.9, n, bonus_fn=Bonus())
    expected = [recursive_dp(model, int(s), n, value, 0.9, Bonus()) for s in states]
    np.testing.assert_allclose(batched, expected, atol=1e-9)
    plain = dp_targets(states, value, model, 0.9, n)
    assert np.all(batched > plain)  # the bonus (> 0 here) is in it


def test_n_step_return_uses_the_bonus_at_learning_time():
    gamma, n = 0.5, 3
    window, buffer = NStepWindow(n, gamma), NStepBuffer(100, n, gamma)
    # one episode 10 → 11 → 12 → 13 → 14 (terminal), actions 1, 2, 3, 4, rewards 1, 2, 4, 8
    steps = [(10, 1, 1.0, 11), (11, 2, 2.0, 12), (12, 3, 4.0, 13), (13, 4, 8.0, 14)]
    for i, (s, a, r, s2) in enumerate(steps):
        for w in window.push(s, r, s2, i == len(steps) - 1, a):
            buffer.add_window(w)
    batch = {k: v[: len(buffer)] for k, v in buffer.data.items()}
    assert batch["state"].tolist() == [10, 11, 12, 13]
    bonus = Bonus(1.0)

    def by_hand(scale: float) -> list[float]:
        out = []
        for t in range(len(steps)):
            window_steps = steps[t : t + n]
            out.append(
                sum(
                    gamma**j * (r + scale * (0.5 * a + 0.1 * s2))
                    for j, (_, a, r, s2) in enumerate(window_steps)
                )
            )
        return out

    np.testing.assert_allclose(buffer.returns(batch), by_hand(0.0))  # no bonus: the plain R^n
    np.testing.assert_allclose(buffer.returns(batch, bonus), by_hand(1.0))
    bonus.scale = 3.0  # the module changed after the windows were stored
    np.testing.assert_allclose(buffer.returns(batch, bonus), by_hand(3.0))


def fill(agent, rewards_offset: float) -> None:
    rng = np.random.default_rng(4)
    model = agent.model
    for _episode in range(6):
        s = int(model.sample_initial(rng, 1)[0])
        for _step in range(12):
            actions = np.flatnonzero(model.action_mask[s])
            if actions.size == 0:
                break
            a = int(rng.choice(actions))
            s2 = int(model.step(np.array([s]), np.array([a]), rng)[0][0])
            r = float(rng.integers(-3, 4))
            agent.remember(s, a, r + rewards_offset, s2, bool(model.terminal[s2]))
            s = s2
            if model.terminal[s]:
                break
        agent.end_episode(s, bool(model.terminal[s]))


def loss(agent) -> float:
    """Σ mean((ŷ − y)²) of a fresh minibatch's terms under the online network."""
    total = 0.0
    for term in agent.regressions():
        out = agent.learner.outputs(agent.features_of(term.states))
        rows = np.arange(term.states.size)
        prediction = out[:, 0] if term.actions is None else out[rows, term.actions]
        total += float(np.mean((prediction - term.targets) ** 2))
    return total


@pytest.mark.parametrize("backprop", ["numba", "torch"])  # kernel and NumPy targets of dqn
@pytest.mark.parametrize(
    ("cfg_cls", "n"),
    [(DQNConfig, 1), (DBQLSConfig, 1), (DBQLSConfig, 3)],
    ids=["dqn", "dbql_s-n1", "dbql_s-n3"],
)
def test_sampled_and_n_step_targets_see_the_current_bonus(cfg_cls, n, backprop):
    """A constant bonus c set *after* the transitions were stored must give the same loss
    as storing r + c: it then entered the 1-step target and every step of every n-step
    window. (A buffer that froze R^n at insertion, when c was 0, fails this.)"""
    model = load_model("cdrive2")
    c = 1.5

    def agent(bonus_fn):  # the same initial weights and minibatches (one seed)
        cfg = cfg_cls(batch_size=64)
        return build_agent(cfg, model, n, np.random.default_rng(0), bonus_fn=bonus_fn, backprop=backprop)

    scale = {"c": 0.0}
    with_bonus = agent(lambda s, a, s2: np.full(np.size(s), scale["c"]))
    fill(with_bonus, 0.0)  # stored while the bonus was 0
    scale["c"] = c
    baked = agent(None)
    fill(baked, c)
    assert loss(with_bonus) == pytest.approx(loss(baked), rel=1e-6)
    scale["c"] = 0.0
    assert loss(with_bonus) != pytest.approx(loss(baked), rel=1e-3)
