"""Our decision MDPs against MoGym (momba.gym), the semantics the thesis used (spec §2).

For at least 200 decision states per model, reached by random walks in MoGym's own env,
the available actions and every action's outcome distribution (aggregated by
observation, as MoGym reports it) equal ours within 1e-9, and so do rewards and
termination. A chi-square test checks that our sampled successors follow the
probabilities.
"""

from __future__ import annotations

import random
import warnings

import numpy as np
import pytest
from momba import jani
from momba.gym import create_generic_env, generic
from scipy import stats

from dbql_cli.envs import registry
from dbql_cli.envs.compile import compile_with_index
from dbql_cli.envs.gym_env import DbqlEnv
from dbql_cli.envs.semantics import StateKeyer
from dbql_cli.errors import DbqlError

MODELS = [
    "elevators",
    "blocksworld",
    "cdrive",
    "cdrive2",
    "cdrive3",
    "firewire",
    "racetrack_mogym",
    "racetrack",
    "gridworld",
]
STATES_PER_MODEL = 200


def _available(name: str) -> None:
    """Skip only when the benchmark file is not there (as tests/test_envs_gym.py does): a
    crash in parsing, semantics or compilation must fail the test, not skip it."""
    try:
        registry.model_text(registry.env_config(name))
    except DbqlError as exc:
        if "not found" not in str(exc):
            raise
        pytest.skip(str(exc))


def _ours_and_mogym(name: str):
    cfg = registry.env_config(name)
    _available(name)
    sem = registry.momba_semantics(cfg)
    model, index = registry_cached_compile(cfg, sem)
    text, _ = registry.model_text(cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        network = jani.load_model(text)
    instance = next(
        i
        for i in network.instances
        if i.automaton is not None and (cfg.automaton in (None, i.automaton.name))
    )
    mogym = create_generic_env(
        network,
        instance,
        sem.objective and (cfg.property or next(iter(network.ctx.properties))),
        parameters=dict(cfg.parameters) or None,
        rewards=generic.Rewards(
            goal_reached=cfg.goal_reward, dead_end=cfg.bad_reward, step_taken=0, invalid_action=0
        ),
    )
    return sem, model, index, mogym


_COMPILED: dict[str, tuple] = {}


def registry_cached_compile(cfg, sem):
    if cfg.name not in _COMPILED:
        _COMPILED[cfg.name] = compile_with_index(sem)
    return _COMPILED[cfg.name]


def _ours_by_observation(model, state: int) -> dict[int, dict[tuple, tuple[float, float]]]:
    result = {}
    for action, outcomes in model.transitions(state).items():
        merged: dict[tuple, list[float]] = {}
        for nxt, prob, reward, _ in outcomes:
            key = tuple(float(x) for x in model.features[nxt])
            entry = merged.setdefault(key, [0.0, reward])
            entry[0] += prob
            assert entry[1] == reward  # same observation, same reward
        result[action] = {k: (v[0], v[1]) for k, v in merged.items()}
    return result


@pytest.mark.parametrize("name", MODELS)
def test_transitions_equal_mogym_on_random_states(name):
    """Random exploration driven by MoGym's own explorer: pick a random discovered state,
    compare T(s) and MoGym's sampled step, then discover the successors with MoGym's own collapsing."""
    sem, model, index, mogym = _ours_and_mogym(name)
    mogym_key = StateKeyer(mogym.explorer._ctx.explorer._compiled.translation)
    random.seed(1234)  # momba.gym draws from Python's global `random`
    non_terminal = int((~model.terminal).sum())
    target = min(STATES_PER_MODEL, non_terminal)
    mogym.reset()
    discovered = {index[mogym_key(mogym.explorer.state._state)]: mogym.explorer.fork()}
    frontier = list(discovered)
    checked = 0
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        while frontier and checked < target:
            ours = frontier.pop(random.randrange(len(frontier)))
            explorer = discovered[ours]
            assert bool(model.terminal[ours]) == explorer.has_terminated
            if explorer.has_terminated:
                continue
            checked += 1
            mask = np.asarray(explorer.available_actions, dtype=bool)
            np.testing.assert_array_equal(model.action_mask[ours], mask)
            expected = _ours_by_observation(model, ours)
            got = {t.action: t.destinations for t in explorer.available_transitions}
            assert sorted(got) == sorted(expected)
            for action, destinations in got.items():
                theirs = {tuple(float(x) for x in d.state): (d.probability, d.reward) for d in destinations}
                assert sorted(theirs) == sorted(expected[action])
                for key, (p, r) in theirs.items():
                    assert p == pytest.approx(expected[action][key][0], abs=1e-9)
                    assert r == expected[action][key][1]
            for action in np.flatnonzero(mask).tolist():
                successors = [n for n, *_ in model.transitions(ours)[action]]
                fork = explorer.fork()  # MoGym's sampled step lands on one of our outcomes
                reward = fork.step(action)
                reached = index[mogym_key(fork.state._state)]
                assert reached in successors
                assert reward == model.entry_reward[reached]
            # Discover all successors with MoGym's own collapsing of uncontrolled steps.
            for transition in explorer.state.transitions:
                for destination in transition.destinations.support:
                    for final in explorer._explore_successors(destination.state):
                        reached = index[mogym_key(final._state)]
                        if reached not in discovered:
                            discovered[reached] = generic.GenericExplorer(_ctx=explorer._ctx, _state=final)
                            frontier.append(reached)
    assert checked == target


@pytest.mark.parametrize("name", ["cdrive2", "firewire", "gridworld"])
def test_sampled_successors_follow_probabilities(name):
    cfg = registry.env_config(name)
    _available(name)
    model = registry.build(cfg).model
    env = DbqlEnv(model, max_steps=10**6)
    env.reset(seed=7)
    multi = np.flatnonzero(np.diff(model.pair_ptr) >= 2)[:5]
    assert multi.size > 0
    for pair in multi:
        state, action = int(model.pair_state[pair]), int(model.pair_action[pair])
        lo, hi = model.pair_ptr[pair], model.pair_ptr[pair + 1]
        counts = dict.fromkeys(model.out_next[lo:hi].tolist(), 0)
        for _ in range(4000):
            env.state, env.steps = state, 0
            env.step(action)
            counts[env.state] += 1
        observed = np.array([counts[n] for n in model.out_next[lo:hi]])
        expected = model.out_prob[lo:hi] * observed.sum()
        assert stats.chisquare(observed, expected).pvalue > 1e-4


def test_mogym_sampler_is_biased_and_ours_is_not():
    """momba 0.6.12's ``Distribution.pick`` draws ``randint(0, D)`` (both ends), so an
    outcome of probability 0.9 listed first is drawn with 10/11 ≈ 0.909. MoGym's sampled
    dynamics therefore differ from the model; ours follow it (documented in the README)."""
    from fractions import Fraction

    from momba.utils.distribution import Distribution

    random.seed(5)
    dist = Distribution({"a": Fraction(9, 10), "b": Fraction(1, 10)})
    draws = 20000
    freq = sum(dist.pick() == "a" for _ in range(draws)) / draws
    assert freq == pytest.approx(10 / 11, abs=0.006)
    assert abs(freq - 0.9) > 0.004
    model = registry.load_model("cdrive2")
    pair = int(
        np.flatnonzero(np.isclose(model.out_prob[model.pair_ptr[:-1]], 0.9) & (np.diff(model.pair_ptr) == 2))[
            0
        ]
    )
    states = np.full(draws, model.pair_state[pair])
    actions = np.full(draws, model.pair_action[pair])
    nxt, _ = model.step(states, actions, np.random.default_rng(5))
    ours = np.mean(nxt == model.out_next[model.pair_ptr[pair]])
    assert ours == pytest.approx(0.9, abs=0.006)


def _outcome(fn) -> str:
    try:
        fn()
    except RuntimeError:
        return "error"
    except pytest.skip.Exception:
        return "skipped"
    return "ok"


def test_a_crash_building_the_model_fails_instead_of_skipping(monkeypatch):
    """Only a missing model file may skip an oracle test (issue 11, item 5)."""

    def boom(*_args, **_kwargs):
        raise RuntimeError("a bug in the semantics")

    monkeypatch.setattr(registry, "momba_semantics", boom)
    assert _outcome(lambda: _ours_and_mogym("gridworld")) == "error"
    monkeypatch.setattr(registry, "build", boom)
    assert _outcome(lambda: test_sampled_successors_follow_probabilities("gridworld")) == "error"
    # ... while a missing benchmark file still skips
    monkeypatch.setenv("DBQL_MODEL_PATH", "/nonexistent")
    assert _outcome(lambda: _available("elevators")) == "skipped"
