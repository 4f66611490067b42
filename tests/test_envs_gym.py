"""The Gymnasium API, determinism, the batch API and the on-the-fly backend."""

from __future__ import annotations

import warnings

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from session_cache import INDEXED_MODELS, compiled_with_index

import dbql_cli.envs  # noqa: F401  (registers dbql/... ids)
from dbql_cli.envs import registry
from dbql_cli.envs.lazy import LazyModel
from dbql_cli.envs.vector import BatchEnv
from dbql_cli.errors import DbqlError


def _available(name: str) -> None:
    """Skip only when the env's model file is not on this machine; any other error of the
    model (a checksum, a parse error) fails the test."""
    cfg = registry.env_config(name)
    if cfg.file is not None:
        try:
            registry.find_model_file(cfg)
        except DbqlError as exc:
            pytest.skip(str(exc))
    registry.model_text(cfg)


@pytest.mark.parametrize("name", registry.env_names())
def test_check_env_passes_for_every_registered_env(name):
    _available(name)
    if name in INDEXED_MODELS:  # compiled once this session, for the MoGym oracles too
        compiled_with_index(name)
    gym_id = registry.env_config(name).gym_id
    env = gym.make(gym_id)
    with warnings.catch_warnings():
        warnings.simplefilter("error", category=UserWarning)  # checker warnings fail
        check_env(env.unwrapped, skip_render_check=True)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs)
    assert info["action_mask"].shape == (env.action_space.n,)
    assert info["action_mask"].any()


def _trajectory(env, seed: int, steps: int = 300) -> list[tuple]:
    obs, info = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(steps):
        action = int(rng.choice(np.flatnonzero(info["action_mask"])))
        obs, reward, terminated, truncated, info = env.step(action)
        out.append((action, tuple(obs), reward, terminated, truncated))
        if terminated or truncated:
            obs, info = env.reset()
    return out


@pytest.mark.parametrize("name", ["gridworld", "cdrive2", "racetrack"])
def test_same_seed_same_trajectory(name):
    _available(name)
    a, b = dbql_cli.envs.make_env(name), dbql_cli.envs.make_env(name)
    assert _trajectory(a, 11) == _trajectory(b, 11)
    assert _trajectory(a, 11) != _trajectory(a, 12)


def test_episode_truncates_after_max_steps_and_terminal_rewards():
    env = dbql_cli.envs.make_env("cdrive2", max_steps=3)
    model = env.model
    for seed in range(20):
        obs, info = env.reset(seed=seed)
        for t in range(1, 4):
            obs, reward, terminated, truncated, info = env.step(int(np.flatnonzero(info["action_mask"])[0]))
            assert reward == (100.0 if model.goal[env.state] else -20.0 if model.terminal[env.state] else 0.0)
            assert terminated == bool(model.terminal[env.state])
            if terminated:
                break
            assert truncated == (t == 3)


@pytest.mark.parametrize("backend", ["compiled", "onthefly"])
def test_invalid_action_leaves_state_unchanged(backend):
    """momba.gym semantics: same state and observation, the invalid-action reward (momba's
    default -100), and the decision counts toward the step limit."""
    env = dbql_cli.envs.make_env("gridworld", backend=backend, max_steps=2)
    obs, info = env.reset(seed=0)
    invalid = int(np.flatnonzero(~info["action_mask"])[0])
    before = env.state
    obs2, reward, terminated, truncated, info = env.step(invalid)
    assert env.state == before and np.array_equal(obs2, obs) and info["invalid_action"]
    assert reward == -100.0 and not terminated and not truncated
    _, reward, terminated, truncated, _ = env.step(invalid)
    assert reward == -100.0 and not terminated and truncated  # 2 decisions = T


def test_gym_make_passes_env_options():
    env = gym.make("dbql/Gridworld-v0", invalid_action_reward=-20, max_steps=7)
    assert env.unwrapped.invalid_action_reward == -20.0 and env.unwrapped.max_steps == 7
    _, info = env.reset(seed=0)
    _, reward, *_ = env.step(int(np.flatnonzero(~info["action_mask"])[0]))
    assert reward == -20.0
    with pytest.raises(DbqlError, match="invalid_action_rewrd"):
        gym.make("dbql/Gridworld-v0", invalid_action_rewrd=-20)


def test_transitions_exposed_for_dbql():
    env = dbql_cli.envs.make_env("cdrive2")
    env.reset(seed=0)
    t = env.unwrapped.transitions()
    assert sorted(t) == sorted(np.flatnonzero(env.action_mask).tolist())
    for outcomes in t.values():
        assert sum(p for _, p, _, _ in outcomes) == pytest.approx(1.0)
    succ = env.successors(np.array([env.state, env.state]))
    assert succ.pair_state.tolist().count(0) == len(t)
    assert np.allclose(np.bincount(succ.out_pair, succ.out_prob), 1.0)


def test_batch_env_matches_single_env_statistics():
    model = registry.load_model("cdrive2")
    batch = BatchEnv(model, 4096, max_steps=100, seed=5)
    batch.reset()
    goal = np.zeros(batch.n, dtype=bool)
    while not batch.done.all():
        states, rewards, terminated, truncated = batch.step(batch.random_actions())
        goal |= terminated & model.goal[states]
    # The exact value of the uniformly random policy, by value iteration on the chain.
    from dbql_cli.envs.optimal import entry_values, initial_value, pair_values

    r = entry_values(model, "goal")
    v = np.zeros(model.num_states)
    counts = np.diff(model.state_ptr)
    for _ in range(100):
        q = pair_values(model, r, v)
        v = np.where(
            counts > 0,
            np.bincount(model.pair_state, q, minlength=model.num_states) / np.maximum(counts, 1),
            0,
        )
    exact = initial_value(model, v)
    assert goal.mean() == pytest.approx(exact, abs=4 * np.sqrt(exact * (1 - exact) / batch.n) + 1e-9)


@pytest.mark.parametrize("name", ["cdrive3", "gridworld"])
def test_onthefly_backend_equals_compiled(name):
    cfg = registry.env_config(name)
    compiled, index = compiled_with_index(name)
    lazy = LazyModel(registry.momba_semantics(cfg))
    to_compiled = {}
    rng = np.random.default_rng(0)
    for s in lazy.sample_initial(rng, 20):
        to_compiled[int(s)] = index[_key_of(lazy, int(s))]
    frontier = list(to_compiled)
    while frontier:
        s = frontier.pop()
        cs = to_compiled[s]
        np.testing.assert_array_equal(lazy.observe(np.array([s]))[0], compiled.features[cs])
        assert lazy.is_terminal(np.array([s]))[0] == compiled.terminal[cs]
        np.testing.assert_array_equal(lazy.masks(np.array([s]))[0], compiled.action_mask[cs])
        ct = compiled.transitions(cs)
        for action, outcomes in lazy.transitions(s).items():
            mapped = {}
            for n, p, r, term in outcomes:
                if n not in to_compiled:
                    to_compiled[n] = index[_key_of(lazy, n)]
                    frontier.append(n)
                mapped[to_compiled[n]] = (pytest.approx(p, abs=1e-12), r, term)
            assert mapped == {n: (p, r, t) for n, p, r, t in ct[action]}
    assert len(to_compiled) == compiled.num_states


def _key_of(lazy: LazyModel, s: int):
    return next(k for k, i in lazy._b.index.items() if i == s)


def test_auto_backend_falls_back_to_onthefly_above_state_limit(tmp_path, monkeypatch):
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path))  # not compiled before (a cached model would be used)
    built = registry.build(registry.env_config("cdrive3", state_limit=10))
    assert built.model.backend == "onthefly"
    env = dbql_cli.envs.DbqlEnv(built.model)
    _, info = env.reset(seed=0)
    env.step(int(np.flatnonzero(info["action_mask"])[0]))
    with pytest.raises(DbqlError, match="more than 10"):
        registry.build(registry.env_config("cdrive3", state_limit=10, backend="compiled"))


@pytest.mark.parametrize("name", ["gridworld", "cdrive2", "racetrack"])
def test_fast_compiled_step_path_equals_generic_path(name):
    """DbqlEnv's list-based path for compiled models against its array-based generic path
    (used by the on-the-fly backend): same observations, rewards, flags, infos, draws."""
    fast = dbql_cli.envs.make_env(name, max_steps=30)
    slow = dbql_cli.envs.DbqlEnv(fast.model, 30)
    slow._compiled = False  # force the generic path
    pick = np.random.default_rng(3)
    for episode in range(60):
        seed = episode if episode % 3 == 0 else None
        (o1, i1), (o2, i2) = fast.reset(seed=seed), slow.reset(seed=seed)
        np.testing.assert_array_equal(o1, o2)
        assert i1["state"] == i2["state"]
        for _ in range(40):
            mask = i1["action_mask"]
            valid = pick.random() < 0.9
            action = (
                int(pick.choice(np.flatnonzero(mask))) if valid else int(pick.integers(fast.action_space.n))
            )
            x, y = fast.step(action), slow.step(action)
            np.testing.assert_array_equal(x[0], y[0])
            assert x[0].dtype == y[0].dtype == np.float32
            assert x[1:4] == y[1:4]
            assert x[4].keys() == y[4].keys() and x[4]["state"] == y[4]["state"]
            np.testing.assert_array_equal(x[4]["action_mask"], y[4]["action_mask"])
            i1 = x[4]
            if x[2] or x[3]:
                break
    assert fast.np_random.random() == slow.np_random.random()


def test_step_one_equals_batched_step():
    model = registry.load_model("cdrive3")
    states = np.flatnonzero(~model.terminal)
    actions = np.array([model.pair_action[model.state_ptr[s]] for s in states])
    nxt, rew = model.step(states, actions, np.random.default_rng(9))
    rng = np.random.default_rng(9)
    one = [model.step_one(int(s), int(a), rng) for s, a in zip(states, actions)]
    assert [n for n, _ in one] == nxt.tolist()
    assert [r for _, r in one] == rew.tolist()
