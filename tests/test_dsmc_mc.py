"""Exact evaluation vs a plain-Python Monte-Carlo loop over the Gymnasium env.

The loop shares no code with dbql_cli/dsmc or the batched greedy policy: it acts on each
observation with the network itself (DQN: masked argmax of Q; DBQL: argmax over
``env.transitions()`` of Σ p·[r + γ·V(s')]) and steps ``env.step`` one decision at a time.
"""

from __future__ import annotations

import math

import gymnasium as gym
import numpy as np
import pytest
import torch
from test_dsmc_fixtures import env_and_model, random_checkpoint, torch_threads, training_checkpoints

from dbql_cli.dsmc.bounds import clopper_pearson, hoeffding_halfwidth
from dbql_cli.dsmc.exact import exact, policy_actions
from dbql_cli.dsmc.policy import greedy_policy
from dbql_cli.envs import make_env
from dbql_cli.nn.modules import build_network

EPISODES = 2_000
DELTA = 1e-3  # per comparison; the test fails only on a real disagreement


def _acting(ckpt: dict, env: gym.Env):
    """obs → action, straight from the network (memoized per observation: deterministic)."""
    net = build_network(ckpt["network"])
    net.load_state_dict({k: torch.as_tensor(v) for k, v in ckpt["state_dict"].items()})  # NumPy in memory
    net.eval()
    gamma = float(ckpt["gamma"])
    features = env.unwrapped.model.features
    memo: dict[bytes, int] = {}

    def act(obs: np.ndarray, info: dict) -> int:
        key = obs.tobytes()
        if key not in memo:
            with torch.no_grad():
                if ckpt["network"]["kind"] == "q":
                    q = net(torch.as_tensor(obs)).numpy()
                    q = np.where(info["action_mask"], q, -np.inf)
                    memo[key] = int(np.argmax(q))
                else:
                    best, best_a = -math.inf, -1
                    for a, outcomes in sorted(env.unwrapped.transitions().items()):
                        total = 0.0
                        for nxt, p, r, terminal in outcomes:
                            v = 0.0 if terminal else float(net(torch.as_tensor(features[nxt]))[0])
                            total += p * (r + gamma * v)
                        if total > best:
                            best, best_a = total, a
                    memo[key] = best_a
        return memo[key]

    return act


def _monte_carlo(env: gym.Env, act, episodes: int, seed: int) -> tuple[int, float]:
    goals, total = 0, 0.0
    obs, info = env.reset(seed=seed)
    for _ in range(episodes):
        done = False
        while not done:
            obs, reward, terminated, truncated, info = env.step(act(obs, info))
            total += reward
            done = terminated or truncated
        goals += bool(terminated and info["is_goal"])
        obs, info = env.reset()
    return goals, total / episodes


CASES = [
    # (env, checkpoint, horizon) — gridworld untrained, as the issue asks: both kinds.
    ("gridworld", lambda: random_checkpoint("gridworld", "value", seed=0), 100),
    ("gridworld", lambda: random_checkpoint("gridworld", "q", seed=1), 100),
    # Untrained networks on gridworld never reach its goal, so add cases where GRP is in
    # (0, 1): a half-trained gridworld network at H = 16 and untrained ones on cdrive2.
    ("gridworld", lambda: training_checkpoints("gridworld", 0)[-1], 16),
    ("cdrive2", lambda: random_checkpoint("cdrive2", "q", seed=0), 100),
    ("cdrive2", lambda: random_checkpoint("cdrive2", "value", seed=2), 100),
]


@pytest.mark.parametrize("case", range(len(CASES)))
def test_exact_evaluation_matches_a_plain_monte_carlo_loop(case):
    name, make, horizon = CASES[case]
    _, model = env_and_model(name)
    with torch_threads(1):
        ckpt = make()
        ex = exact(model, policy_actions(model, greedy_policy(ckpt, model)), horizon)
        env = make_env(name, max_steps=horizon)
        goals, mean_return = _monte_carlo(env, _acting(ckpt, env), EPISODES, seed=100 + case)
    lo, hi = clopper_pearson(goals, EPISODES, DELTA)
    assert lo <= ex.grp <= hi, (goals / EPISODES, ex.grp)
    low, high = float(model.entry_reward.min()), float(model.entry_reward.max())
    assert abs(mean_return - ex.ret) <= hoeffding_halfwidth(EPISODES, DELTA, max(high, 0) - min(low, 0))
    if name == "gridworld" and horizon == 100:
        assert ex.grp == 0.0 and goals == 0  # the loop saw what exact evaluation says
