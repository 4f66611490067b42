"""Our decision MDPs against MoGym (momba.gym), the semantics the thesis used (spec §2).

For at least 200 decision states per model, reached by random walks in MoGym's own env,
the available actions and every action's outcome distribution (aggregated by
observation, as MoGym reports it) equal ours within 1e-9, and so do rewards and
termination. A chi-square test checks that our sampled successors follow the
probabilities.
"""

from __future__ import annotations

import math
import random
import warnings
from fractions import Fraction

import numpy as np
import pytest
from momba import jani
from momba.gym import create_generic_env, generic
from scipy import stats
from session_cache import compiled_with_index

from dbql_cli.envs import registry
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
    model, index = compiled_with_index(name)  # compiled this session (once, shared with the other tests)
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


def _memoize_mogym_exploration(monkeypatch, mogym) -> None:
    """MoGym explores the uncontrolled steps after a destination anew each time (momba's
    exploration cache is off, dbql_cli/envs/semantics.py), for T(s) and again for the discovery
    below. ``_explore_successors`` is a function of the engine state's value, so it is memoized
    by that value as momba's engine sees it (every variable, transient ones too, and every raw
    location; not dbql's StateKeyer, which the test checks): racetrack_mogym 30 -> 12 s CPU."""
    translation = mogym.explorer._ctx.explorer._compiled.translation
    tables = (translation.declarations.globals_table, *translation.declarations.locals_table.values())
    variables = [d.identifier for table in tables for d in table.values()]
    instances = list(translation.instance_names.values())
    explore, memo = generic.GenericExplorer._explore_successors, {}

    def memoized(self, state):
        raw = state._state
        key = tuple(repr(raw.get_global_value(v)) for v in variables)
        key += tuple(raw.get_location_of(i) for i in instances)
        if key not in memo:
            memo[key] = explore(self, state)
        return memo[key]

    monkeypatch.setattr(generic.GenericExplorer, "_explore_successors", memoized)


@pytest.mark.parametrize("name", MODELS)
def test_transitions_equal_mogym_on_random_states(name, monkeypatch):
    """Random exploration driven by MoGym's own explorer: pick a random discovered state,
    compare T(s) and MoGym's sampled step, then discover the successors with MoGym's own collapsing."""
    sem, model, index, mogym = _ours_and_mogym(name)
    _memoize_mogym_exploration(monkeypatch, mogym)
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


def _mogym_edges(mogym, want, limit: int = 3000):
    """The first momba.gym edge distribution (``Transition.destinations``, built from the
    engine's floats) whose probabilities in momba's order satisfy ``want``."""
    key = StateKeyer(mogym.explorer._ctx.explorer._compiled.translation)
    mogym.reset()
    start = mogym.explorer.state
    frontier, seen = [start], {key(start._state)}
    while frontier and len(seen) < limit:
        state = frontier.pop(0)
        for t in state.transitions:
            dist = t.destinations
            probs = [float(dist.get_probability(x)) for x in dist.support]
            if want(probs):
                return dist
            for x in dist.support:
                k = key(x.state._state)
                if k not in seen:
                    seen.add(k)
                    frontier.append(x.state)
    raise AssertionError("no such edge in the first states")


def _pick_frequency(dist, draws: int, seed: int) -> float:
    random.seed(seed)  # momba draws from Python's global `random`
    first = dist.support[0]
    return sum(dist.pick() == first for _ in range(draws)) / draws


def test_mogym_sampler_is_biased_on_dyadic_edges_and_ours_is_not():
    """momba 0.6.12's ``Distribution.pick`` (momba/utils/distribution.py, lines 60-72) draws
    ``randint(0, D) / D``, both ends included, and momba.gym builds every distribution from
    the engine's floats (momba/engine/explore.py, lines 183-190). So a 1/2 : 1/2 edge, as in
    elevators (the float 0.5 is exactly 1/2: D = 2), is sampled 2/3 : 1/3, through momba.gym's
    own step path (momba/gym/generic.py, lines 408 and 552: ``destinations.pick()``)."""
    _, model, _, mogym = _ours_and_mogym("elevators")
    dist = _mogym_edges(mogym, lambda p: p == [0.5, 0.5])
    assert max(dist.get_probability(x).denominator for x in dist.support) == 2
    assert _pick_frequency(dist, 20000, seed=5) == pytest.approx(2 / 3, abs=0.01)
    # ours: a 1/2 : 1/2 pair of elevators is sampled 1/2 : 1/2
    pair = int(
        np.flatnonzero((np.diff(model.pair_ptr) == 2) & (model.out_prob[model.pair_ptr[:-1]] == 0.5))[0]
    )
    states = np.full(20000, model.pair_state[pair])
    nxt, _ = model.step(states, np.full(20000, model.pair_action[pair]), np.random.default_rng(5))
    assert np.mean(nxt == model.out_next[model.pair_ptr[pair]]) == pytest.approx(0.5, abs=0.01)


def test_mogym_samples_a_float_probability_like_0_9_without_bias():
    """The README once said a 0.9 outcome is drawn with 10/11. Not through momba.gym: the
    engine's float 0.9 becomes ``Fraction(0.9)`` with denominator 2^53 or more, so the
    ``randint(0, D)`` bias is about 1e-17 (env cdrive2 = cdrive.2.jani: 0.9 / 0.1 edges)."""
    _, _, _, mogym = _ours_and_mogym("cdrive2")
    dist = _mogym_edges(mogym, lambda p: len(p) == 2 and abs(p[0] - 0.9) < 1e-12)
    d = max(dist.get_probability(x).denominator for x in dist.support)
    assert d >= 2**53
    p = dist.get_probability(dist.support[0])
    picked = Fraction(math.floor(p * d) + 1, d + 1)  # outcomes m/D <= p, of D + 1
    assert abs(picked - p) < 1e-15
    assert _pick_frequency(dist, 20000, seed=5) == pytest.approx(0.9, abs=0.006)  # 10/11 = 0.909 is out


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
