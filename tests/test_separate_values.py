"""``exploration.separate_values`` (issue 21 item 7): an intrinsic value head beside the
extrinsic one. Each head's TD target is the reference target of its own rewards (the
environment's, or the bonus alone) bootstrapped from its own target network; acting follows
V_E + V_I (numba: one joint network); checkpoints and DSMC see V_E only."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dbql_cli.agents import build_agent
from dbql_cli.agents.targets import dp_targets, enumerate_paths, matrix_targets, path_bonus, sample_targets
from dbql_cli.compose import compose_config
from dbql_cli.config import AGENTS, ConfigError
from dbql_cli.envs.bellman import greedy_actions
from dbql_cli.envs.registry import load_model
from dbql_cli.errors import DbqlError
from dbql_cli.jobs import train_in_process
from dbql_cli.nn import kernels
from dbql_cli.nn.checkpoint import checkpoint_name
from dbql_cli.snapshot import SnapshotStore

GAMMA = 0.9
BACKPROPS = ("numba", "torch")


def bonus(s, a, s2):
    """A bonus that depends on the transition, so that a missing or extra one shows."""
    return 0.01 * (np.asarray(s2) % 7) + 0.001 * np.asarray(a)


@pytest.fixture(scope="module")
def model():
    return load_model("cdrive2")


def agent(model, name: str, backprop: str, n: int = 1):
    a = build_agent(
        AGENTS[name](gamma=GAMMA, batch_size=16), model, n, np.random.default_rng(0),
        bonus_fn=bonus, backprop=backprop, net_rng=np.random.default_rng(3), separate_values=True,
    )  # fmt: skip
    rng = np.random.default_rng(1)
    s = int(model.sample_initial_one(rng))
    for t in range(300):
        act = int(rng.choice(np.flatnonzero(model.action_mask[s])))
        s2, r = model.step_one(s, act, rng)
        done = bool(model.terminal[s2])
        a.remember(s, act, r, s2, done)
        if done or t % 10 == 9:
            a.end_episode(s2, done)
            s = int(model.sample_initial_one(rng))
        else:
            s = s2
    return a


def value_of(learner, agent_, which="target"):
    return lambda states: learner.outputs(agent_.features_of(states), which)[:, 0].astype(np.float64)


@pytest.mark.parametrize("backprop", BACKPROPS)
@pytest.mark.parametrize(
    "name, n", [("dbql", 1), ("dbql_dp", 2), ("dbql_s", 1), ("dbql_s", 3), ("dbql_m", 2)]
)
def test_each_head_regresses_on_its_own_rewards_and_target_network(model, name, n, backprop):
    a = agent(model, name, backprop, n)
    ext, intr = a.heads
    assert ext.learner is a.learner and intr.learner is a.intrinsic and ext.bonus_fn is None
    # (the extrinsic head: the env's rewards, no bonus; the intrinsic head: the bonus alone)
    for head, with_rewards, with_bonus in zip(a.heads, (True, False), (None, bonus), strict=True):
        a.head, a.rng = head, np.random.default_rng(9)
        terms = a.regressions()
        a.rng = np.random.default_rng(9)
        value = value_of(head.learner, a)
        if name in ("dbql", "dbql_dp"):
            states = a.buffer.sample_one(16, a.rng)
            expected = [
                dp_targets(states, value, model, GAMMA, n, bonus_fn=with_bonus, extrinsic=with_rewards)
            ]
        elif name == "dbql_m":
            states = a.buffer.sample_one(16, a.rng)
            paths = enumerate_paths(states, model, GAMMA, n, steps=True)
            extra = path_bonus(paths, bonus) if with_bonus is not None else None
            if not with_rewards:
                paths = paths._replace(ret=np.zeros(paths.ret.size))
            expected = [matrix_targets(paths, value, bonus=extra)]
        else:
            batch = a.buffer.sample(16, a.rng)
            r = batch["reward"] if with_rewards else np.zeros(16)
            if with_bonus is not None:
                r = r + bonus(batch["state"], batch["action"], batch["next_state"])
            expected = [sample_targets(r, batch["next_state"], batch["done"], value, GAMMA)]
            if n > 1:
                nb = a.nbuffer.sample(16, a.rng)
                ret = a.nbuffer.returns(nb, with_bonus, extrinsic=with_rewards)
                expected.append(
                    sample_targets(ret, nb["last_state"], nb["discount"] == 0, value, nb["discount"])
                )
        assert len(terms) == len(expected)
        for term, y in zip(terms, expected, strict=True):
            np.testing.assert_allclose(term.targets, y, rtol=1e-5, atol=1e-6)
    a.head = a.heads[0]
    # the two heads' targets differ (the bonus is not in the extrinsic one)
    a.rng = np.random.default_rng(9)
    y_ext = a.regressions()[0].targets
    a.head, a.rng = a.heads[1], np.random.default_rng(9)
    assert not np.allclose(y_ext, a.regressions()[0].targets)


@pytest.mark.parametrize("backprop", BACKPROPS)
def test_acting_follows_the_sum_of_both_heads(model, backprop):
    a = agent(model, "dbql", backprop)
    a.learn()  # both heads move
    for v in a.intrinsic.parameters("online").values():
        v *= 4.0  # a V_I large enough to change the greedy actions
    a.intrinsic.changed()
    states = np.flatnonzero(~model.terminal)
    both = lambda s: value_of(a.learner, a, "online")(s) + value_of(a.intrinsic, a, "online")(s)  # noqa: E731
    expected = greedy_actions(states, both, model, GAMMA)
    assert [a.compute_greedy_action(int(s)) for s in states] == expected.tolist()
    extrinsic_only = greedy_actions(states, value_of(a.learner, a, "online"), model, GAMMA)
    assert (expected != extrinsic_only).any()  # so that acting on V_E alone would fail
    if backprop == "numba":
        joint = kernels.mlp_forward(a.kernel_features[states], *a.acting_weights())[:, 0]
        np.testing.assert_allclose(joint, both(states), rtol=1e-5, atol=1e-6)


def test_a_run_checkpoints_the_extrinsic_network_and_resumes_both(tmp_path):
    run = tmp_path / "run"
    common = ["env=cdrive2", "agent=dbql", "exploration=icm", "exploration.separate_values=true"]
    summary = train_in_process([*common, "train.episodes=60", "train.checkpoint_every_episodes=30"], run)
    assert summary["implementation"]["acting"] == "numba"
    assert summary["implementation"]["decision_loop"] == "numba"
    snapshot = SnapshotStore(run / "resume", "state.pt").load()["agent"]
    assert {"learner", "intrinsic_learner"} <= set(snapshot)  # resume keeps both heads
    ckpt = torch.load(run / "checkpoints" / checkpoint_name(60), weights_only=True)
    online = snapshot["learner"]["online"]
    assert set(ckpt["state_dict"]) == set(online)
    for k, v in ckpt["state_dict"].items():  # the checkpoint is the extrinsic head
        np.testing.assert_array_equal(np.asarray(v), online[k])
    assert any(not np.array_equal(v, snapshot["intrinsic_learner"]["online"][k]) for k, v in online.items())


def test_separate_values_needs_a_value_agent_and_a_bonus():
    with pytest.raises(ConfigError, match="needs a value agent, not agent=dqn; allowed: dbql_s, dbql"):
        compose_config(["agent=dqn", "exploration=icm", "exploration.separate_values=true"])
    with pytest.raises(DbqlError, match="unknown config key 'exploration.separate_values'"):
        compose_config(["exploration=egreedy", "exploration.separate_values=true"])
