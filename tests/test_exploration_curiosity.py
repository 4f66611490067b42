"""ICM and RND (spec §4): the modules do what their papers say, their fast NumPy rewards
equal the torch definition, and the techniques wire them into the agents."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from dbql_cli.compose import compose_config
from dbql_cli.config import ConfigError, ICMConfig, RNDConfig
from dbql_cli.envs.registry import load_model
from dbql_cli.exploration import build_exploration
from dbql_cli.exploration.curiosity import build_curiosity

CONFIGS = {"icm": ICMConfig, "rnd": RNDConfig}


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def grid():
    """The thesis gridworld without slipping: every (s, s') pair has exactly one action."""
    return load_model("gridworld", noise=0.0)


def all_transitions(model):
    succ = model.successors(np.arange(model.num_states))
    return succ.pair_state[succ.out_pair], succ.pair_action[succ.out_pair].astype(np.int64), succ.out_next


def module(kind: str, model, seed: int, backprop: str = "numpy", **cfg):
    return build_curiosity(kind, CONFIGS[kind](**cfg), model, torch.Generator().manual_seed(seed), backprop)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_icm_inverse_model_learns_the_action(grid, seed):
    s, a, s2 = all_transitions(grid)
    icm = module("icm", grid, seed)
    chance = (icm.predict_actions(s, s2) == a).mean()
    for _ in range(300):
        icm.update(s, a, s2)
    accuracy = (icm.predict_actions(s, s2) == a).mean()
    assert chance < 0.2 and accuracy >= 0.95, (chance, accuracy)


@pytest.mark.parametrize("kind", ["icm", "rnd"])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_reward_falls_for_a_repeated_state_and_stays_high_for_a_fresh_one(grid, kind, seed):
    s, a, s2 = all_transitions(grid)
    x = grid.features[s2]
    seen = 0
    fresh = int(np.argmax(np.abs(x - x[seen]).sum(axis=1)))  # the farthest successor
    idx = np.array([seen, fresh])
    m = module(kind, grid, seed)
    before = m.intrinsic(s[idx], a[idx], s2[idx])
    batch = np.full(20, seen)
    for _ in range(200):  # the same transition over and over
        m.update(s[batch], a[batch], s2[batch])
    after = m.intrinsic(s[idx], a[idx], s2[idx])
    assert after[0] < 0.01 * before[0], (before, after)
    assert after[1] > 0.1 * before[1] and after[1] > 100 * after[0], (before, after)


def test_numpy_rewards_equal_the_torch_definitions(grid):
    s, a, s2 = all_transitions(grid)
    icm = module("icm", grid, 4, eta=2.0)
    rnd = module("rnd", grid, 4, scale=3.0)
    for _ in range(5):
        icm.update(s, a, s2)
        rnd.update(s, a, s2)
    x, x2 = torch.from_numpy(icm.features(s)), torch.from_numpy(icm.features(s2))
    with torch.no_grad():
        phi, phi2 = icm.encoder(x), icm.encoder(x2)
        one_hot = torch.nn.functional.one_hot(torch.from_numpy(a), grid.num_actions).float()
        pred = icm.forward_model(torch.cat([phi, one_hot], dim=1))
        icm_expected = 2.0 / 2 * ((pred - phi2) ** 2).sum(dim=1)  # η/2·‖f(φ(s),a) − φ(s')‖²
        rnd_expected = 3.0 * ((rnd.predictor(x2) - rnd.target_net(x2)) ** 2).sum(dim=1)
    np.testing.assert_allclose(icm.intrinsic(s, a, s2), icm_expected.numpy(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(rnd.intrinsic(s, a, s2), rnd_expected.numpy(), rtol=1e-4, atol=1e-6)
    assert icm.intrinsic(s, a, s2).dtype == np.float64


def test_rnd_target_is_fixed_and_normalisation_divides_by_the_running_std(grid):
    s, a, s2 = all_transitions(grid)
    raw = module("rnd", grid, 5)
    norm = module("rnd", grid, 5, normalize=True)
    target = [p.clone() for p in raw.target_net.parameters()]
    seen = []
    for i in range(0, s.size, 20):
        seen.append(raw.intrinsic(s[i : i + 20], a[i : i + 20], s2[i : i + 20]))
        raw.update(s[i : i + 20], a[i : i + 20], s2[i : i + 20])
        norm.update(s[i : i + 20], a[i : i + 20], s2[i : i + 20])
    assert all(torch.equal(p, q) for p, q in zip(target, raw.target_net.parameters()))
    std = np.concatenate(seen).std()  # population std of the raw rewards the updates saw
    np.testing.assert_allclose(norm.intrinsic(s, a, s2) * std, raw.intrinsic(s, a, s2), rtol=1e-6)


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_state_dict_roundtrip_continues_identically(grid, kind):
    s, a, s2 = all_transitions(grid)
    first = module(kind, grid, 6, normalize=True)
    for _ in range(3):
        first.update(s, a, s2)
    second = module(kind, grid, 99, normalize=True)  # other weights, then loaded
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)  # as the resume snapshot does
    buffer.seek(0)
    second.load_state_dict(torch.load(buffer, weights_only=False))
    for m in (first, second):
        m.update(s[:30], a[:30], s2[:30])
    np.testing.assert_array_equal(first.intrinsic(s, a, s2), second.intrinsic(s, a, s2))


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_technique_is_egreedy_with_a_learning_time_bonus(grid, kind):
    cfg = CONFIGS[kind](update_every=4)
    technique = build_exploration(cfg, grid, np.random.default_rng(0))
    assert technique.epsilon == 1.0 and not technique.noisy
    assert technique.bonus_fn == technique.module.intrinsic  # what the agent gets
    s, a, s2 = all_transitions(grid)
    technique.defer = False  # the reward of each step from observe (Go-Explore's mode)
    r = [technique.observe(int(s[i]), int(a[i]), 0.0, int(s2[i]), False) for i in range(3)]
    # no update yet (float32 rows: one row or three round differently)
    np.testing.assert_allclose(r, technique.module.intrinsic(s[:3], a[:3], s2[:3]), rtol=1e-6)
    before = technique.module.intrinsic(s, a, s2)
    technique.observe(int(s[3]), int(a[3]), 0.0, int(s2[3]), False)  # the 4th: one update
    assert not np.allclose(technique.module.intrinsic(s, a, s2), before)
    technique.end_episode()
    assert technique.epsilon == pytest.approx(0.999)
    assert technique.episode_intrinsic() == 0.0  # all returned by observe


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_batched_log_scores_each_step_with_the_module_it_saw(grid, kind):
    """The default (NumPy) mode logs the episode's intrinsic reward in batches: the 3
    steps before the update with the module before it, the 2 after with the updated one."""
    technique = build_exploration(CONFIGS[kind](update_every=3), grid, np.random.default_rng(0))
    assert technique.defer
    s, a, s2 = all_transitions(grid)
    technique.start_episode(int(s[0]))
    first = technique.module.intrinsic(s[:3], a[:3], s2[:3]).sum()
    returned = [technique.observe(int(s[i]), int(a[i]), 0.0, int(s2[i]), False) for i in range(3)]
    second = technique.module.intrinsic(s[3:5], a[3:5], s2[3:5]).sum()  # after the update
    returned += [technique.observe(int(s[i]), int(a[i]), 0.0, int(s2[i]), False) for i in (3, 4)]
    technique.end_episode()
    assert returned == [0.0] * 5
    assert technique.episode_intrinsic() == pytest.approx(first + second, rel=1e-6)
    assert first + second != pytest.approx(technique.module.intrinsic(s[:5], a[:5], s2[:5]).sum(), rel=1e-4)


@pytest.mark.parametrize(
    ("override", "message"),
    [
        ("exploration.beta=1.5", r"invalid value exploration.beta=1.5; allowed: a number in \[0, 1\]"),
        ("exploration.eta=0", r"invalid value exploration.eta=0.0; allowed: a number > 0"),
        ("exploration.update_every=0", r"invalid value exploration.update_every=0; allowed: an integer >= 1"),
    ],
)
def test_out_of_range_values_fail_with_one_line(override, message):
    with pytest.raises(ConfigError, match=message):
        compose_config(["env=gridworld", "exploration=icm", override])


def test_spec_defaults():
    icm, _ = compose_config(["env=gridworld", "exploration=icm"])
    rnd, _ = compose_config(["env=gridworld", "exploration=rnd"])
    e = icm.exploration
    assert (e.eta, e.beta, e.lr, e.start, e.end, e.decay) == (1.0, 0.25, 0.005, 1.0, 0.1, 0.999)
    assert rnd.exploration.lr == 0.005 and rnd.exploration.normalize is False
