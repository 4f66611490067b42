"""Learning: DBQL and 2-step DBQL_DP learn gridworld and cdrive2 (fixed seed); the matrix
agent DBQL_M^2 learns both and DBQL_S with n = 1 and n = 3 learns gridworld, each for 3
seeds; Double DQN learns cdrive2 for 3 seeds under both implementations; DQN runs.

Thresholds sit between the uniformly random policy and the optimum (expected return of
the initial state within 100 decisions, +100 goal / −20 bad): gridworld random 27.9,
optimal 100; cdrive2 random 36.9, optimal 85.7 (ε = 0.1 around the optimal policy:
≈ 80.7). ε decays ×0.99 per episode (instead of the thesis's ×0.999) so that the
agents exploit within the test's budget; the SMA-100 return is that of training
episodes, still with ε = 0.1 exploration.
"""

from __future__ import annotations

import pytest

from dbql_cli.jobs import train_in_process

# (env, episodes, threshold for the SMA-100 training return)
ENVS = {"gridworld": (1500, 60.0), "cdrive2": (800, 65.0)}
LEARNERS = {"dbql": ["agent=dbql"], "dbql_dp2": ["agent=dbql_dp", "n=2"]}


#: (agent overrides, env, episodes, threshold), learnt for seeds 1, 2, 3. Budgets from
#: measured runs: all three seeds above 88 at these budgets (dbql_s n=1 is the slowest
#: learner: SMA 32–84 at 1,000 episodes, 95–100 at 1,500).
THREE_SEEDS = {
    "dbql_m2-gridworld": (["agent=dbql_m", "n=2"], "gridworld", 600, 60.0),
    "dbql_m2-cdrive2": (["agent=dbql_m", "n=2"], "cdrive2", 500, 65.0),
    "dbql_s1-gridworld": (["agent=dbql_s", "n=1"], "gridworld", 1500, 60.0),
    "dbql_s3-gridworld": (["agent=dbql_s", "n=3"], "gridworld", 700, 60.0),
}


#: Double DQN (agent=ddqn, its default agent.lr=0.001) learns cdrive2 under both
#: implementations, 3 seeds each (measured: SMA-100 82.0–84.4 at 800 episodes; with the
#: rewards zeroed in its target 4 of the 6 fail). The elevators claim, exact GRP 1.0 within
#: 10,000 episodes, is measured at full scale in docs/extending.md.
DDQN = (["agent=ddqn"], "cdrive2", 800, 65.0)


def train(tmp_path, env: str, agent: list[str], episodes: int, seed: int = 1) -> dict:
    overrides = [f"env={env}", *agent, f"seed={seed}", f"train.episodes={episodes}", "exploration.decay=0.99"]
    return train_in_process(overrides, tmp_path / "run")


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("case", sorted(THREE_SEEDS))
def test_learns_for_three_seeds(tmp_path, case, seed):
    agent, env, episodes, threshold = THREE_SEEDS[case]
    summary = train(tmp_path, env, agent, episodes, seed)
    assert summary["sma100_return"] > threshold, summary


@pytest.mark.parametrize("seed", [1, 2, 3])
@pytest.mark.parametrize("backprop", ["numba", "torch"])
def test_ddqn_learns_for_three_seeds_under_both_implementations(tmp_path, backprop, seed):
    agent, env, episodes, threshold = DDQN
    summary = train(tmp_path, env, [*agent, f"train.backprop={backprop}"], episodes, seed)
    assert summary["implementation"]["learning_step"] == backprop
    assert summary["sma100_return"] > threshold, summary


@pytest.mark.parametrize("env", sorted(ENVS))
@pytest.mark.parametrize("learner", sorted(LEARNERS))
def test_dbql_learns(tmp_path, env, learner):
    episodes, threshold = ENVS[env]
    summary = train(tmp_path, env, LEARNERS[learner], episodes)
    assert summary["episodes"] == episodes
    assert summary["sma100_return"] > threshold, summary


@pytest.mark.parametrize("env", sorted(ENVS))
def test_dqn_runs(tmp_path, env):
    summary = train(tmp_path, env, ["agent=dqn"], 200)
    assert summary["status"] == "complete" and summary["episodes"] == 200
    assert summary["sma100_return"] is not None
