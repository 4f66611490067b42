"""MoGym's DQN, ``agent=dqn agent.mask=false``: all |A| actions, an unavailable one costs
``env.invalid_action_reward``, counts toward T and leaves the state unchanged — in the
training loop, the replay buffer, exploration and dsmc."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from omegaconf import OmegaConf

from dbql_cli.agents import DQN
from dbql_cli.compose import compose_config
from dbql_cli.config import AGENTS, EGreedyConfig
from dbql_cli.dsmc.exact import exact
from dbql_cli.dsmc.policy import greedy_policy
from dbql_cli.dsmc.runner import evaluate_checkpoint
from dbql_cli.dsmc.selfloops import invalid_choices, with_self_loops
from dbql_cli.dsmc.smc import smc
from dbql_cli.envs import DbqlEnv
from dbql_cli.envs.bellman import greedy_actions
from dbql_cli.envs.optimal import optimal_values
from dbql_cli.envs.registry import load_model
from dbql_cli.exploration.egreedy import EGreedy
from dbql_cli.jobs import train_in_process
from dbql_cli.nn.checkpoint import load_checkpoint
from dbql_cli.train import Stepper, Trainer


@pytest.fixture(scope="module")
def model():
    return load_model("cdrive2")  # 45 edge actions, 1–2 available per state


def unavailable(model, s: int) -> int:
    return int(np.flatnonzero(~model.action_mask[s])[0])


def test_stepper_invalid_action_keeps_the_state_and_draws_nothing(model):
    rng = np.random.default_rng(0)
    stepper = Stepper(model, rng, invalid_action_reward=-7.0)
    s = int(model.init_states[0])
    before = rng.bit_generator.state
    assert stepper.step(s, unavailable(model, s)) == (s, -7.0)
    assert rng.bit_generator.state == before  # the env's random stream is untouched


def test_loop_and_replay_with_invalid_actions(tmp_path, monkeypatch, model):
    """A greedy policy that always picks an unavailable action: every episode lasts T
    decisions, each with the configured reward, and the buffer holds self-loops (the Python
    loop: the compiled one does not see the patched rule)."""
    monkeypatch.setattr(DQN, "greedy_action", lambda self, s: unavailable(self.model, s))
    overrides = [
        "train.compiled_loop=false",
        "env=cdrive2",
        "env.max_steps=5",
        "env.invalid_action_reward=-7",
        "agent=dqn",
        "agent.mask=false",
        "exploration.start=0",
        "exploration.end=0",
        "train.episodes=4",
        "train.progress=none",
    ]
    obj, cfg = compose_config(overrides)
    trainer = Trainer(obj, tmp_path / "run", env_dict=OmegaConf.to_container(cfg.env, resolve=True))
    trainer.run()
    df = pd.read_csv(tmp_path / "run" / "episodes.csv")
    assert (df["length"] == 5).all() and df["truncated"].all() and not df["terminated"].any()
    assert (df["return"] == -35.0).all()
    data, size = trainer.agent.buffer.data, len(trainer.agent.buffer)
    assert size == 20
    assert (data["state"][:size] == data["next_state"][:size]).all()
    assert (data["reward"][:size] == -7.0).all() and not data["done"][:size].any()


@pytest.mark.parametrize("mask", [True, False])
def test_random_actions_come_from_the_agents_action_set(model, mask):
    agent = DQN(AGENTS["dqn"](mask=mask), model, 1, np.random.default_rng(0))
    explore = EGreedy(EGreedyConfig(start=1.0, end=1.0), model, np.random.default_rng(0))
    s = int(model.init_states[0])
    draws = {explore.select_action(agent, s) for _ in range(400)}
    available = set(np.flatnonzero(model.action_mask[s]).tolist())
    if mask:
        assert draws == available
    else:
        assert len(draws - available) > 10 and draws <= set(range(model.num_actions))


def test_exact_smc_and_the_env_agree_on_policies_with_invalid_actions(model):
    rng = np.random.default_rng(3)
    optimal = optimal_values(model, "goal")
    # The greedy policy of the optimal values (via the model), invalid in a fifth of the states.
    actions = greedy_actions(np.arange(model.num_states), lambda s: optimal[s], model, 1.0)
    corrupt = ~model.terminal & (rng.random(model.num_states) < 0.2)
    corrupt[model.init_states] = False
    for s in np.flatnonzero(corrupt):
        actions[s] = unavailable(model, int(s))
    assert invalid_choices(model, actions).size > 0
    looped = with_self_loops(model, actions)
    for s in range(model.num_states):  # the original pairs are untouched
        t = looped.transitions(s)
        for a, outcomes in model.transitions(s).items():
            assert t[a] == outcomes
    h = 100
    ex = exact(looped, actions, h)
    est = smc(looped, actions, h, seed=1).estimate
    assert est.grp_low <= ex.grp <= est.grp_high
    # The Gymnasium env (momba.gym semantics) simulated with the same policy.
    env = DbqlEnv(model, h)
    goals = 0
    runs = 4000
    env.reset(seed=5)
    for _ in range(runs):
        env.reset()
        terminated = truncated = False
        while not (terminated or truncated):
            _, _, terminated, truncated, info = env.step(int(actions[env.state]))
        goals += bool(info["is_goal"])
    assert abs(goals / runs - ex.grp) < 4 * np.sqrt(ex.grp * (1 - ex.grp) / runs) + 1e-9
    assert 0.0 < ex.grp < 1.0  # some runs get stuck in a self-loop, some reach the goal


def test_dsmc_of_an_unmasked_dqn_checkpoint(tmp_path, model):
    train_in_process(
        ["env=cdrive2", "agent=dqn", "agent.mask=false", "train.episodes=30", "seed=2"], tmp_path / "run"
    )
    ckpt_path = sorted((tmp_path / "run" / "checkpoints").iterdir())[-1]
    ckpt = load_checkpoint(ckpt_path)
    assert ckpt["network"]["masked"] is False
    actions = greedy_policy(ckpt, model)(np.flatnonzero(~model.terminal))
    assert (~model.action_mask[np.flatnonzero(~model.terminal), actions]).any()  # it does pick some
    rows = evaluate_checkpoint(
        tmp_path / "run", ckpt_path, {"method": "both", "horizons": [100, "inf"], "eps_grp": 0.05}
    )
    by = {(r["method"], r["horizon"]): r for r in rows}
    for h in ("100", "inf"):
        assert by[("smc", h)]["grp_low"] <= by[("exact", h)]["grp"] <= by[("smc", h)]["grp_high"]


def test_masked_and_unmasked_dqn_differ_where_most_actions_are_unavailable(tmp_path):
    """cdrive2: 1–2 of 45 actions available. Unmasked, ε-greedy mostly draws invalid
    actions (−100 each, no progress); masked DQN reaches the goal in most episodes."""
    for seed in (1, 2, 3):
        result = {}
        for mask in ("true", "false"):
            run = tmp_path / f"{mask}{seed}"
            train_in_process(
                ["env=cdrive2", "agent=dqn", f"agent.mask={mask}", "train.episodes=100", f"seed={seed}"], run
            )
            result[mask] = pd.read_csv(run / "episodes.csv")
        masked, unmasked = result["true"], result["false"]
        assert masked["goal"].mean() > 0.3 > 0.1 > unmasked["goal"].mean()
        assert unmasked["return"].mean() < -1000 < 0 < masked["return"].mean()
