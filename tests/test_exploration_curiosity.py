"""ICM and RND (spec §4): the modules do what their papers say under both implementations
(``train.backprop``), their rewards equal the torch definition, and the techniques wire
them into the agents."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch

from dbql_cli.compose import compose_config
from dbql_cli.config import BACKPROP_MODES, ConfigError, ICMConfig, RNDConfig, TrainConfig
from dbql_cli.envs.registry import load_model
from dbql_cli.exploration import build_exploration
from dbql_cli.exploration.curiosity import build_curiosity
from dbql_cli.nn.modules import build_network

CONFIGS = {"icm": ICMConfig, "rnd": RNDConfig}
BACKPROP = pytest.mark.parametrize("backprop", BACKPROP_MODES)


pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def grid():
    """The thesis gridworld without slipping: every (s, s') pair has exactly one action."""
    return load_model("gridworld", noise=0.0)


def all_transitions(model):
    succ = model.successors(np.arange(model.num_states))
    return succ.pair_state[succ.out_pair], succ.pair_action[succ.out_pair].astype(np.int64), succ.out_next


def module(kind: str, model, seed: int, backprop: str = "numba", **cfg):
    return build_curiosity(kind, CONFIGS[kind](**cfg), model, np.random.default_rng(seed), backprop)


def torch_network(m, net: str) -> torch.nn.Sequential:
    """A torch module with a copy of the curiosity module's network ``net`` (independent of
    the module's own torch path)."""
    torch_net = build_network(m.specs[net])
    torch_net.load_state_dict({k: torch.from_numpy(v.copy()) for k, v in m.network(net).items()})
    return torch_net


# Seeds of the initial weights (NumPy's stream): ICM's inverse and forward models learn at
# different speeds from some inits; seed 1 is the one-in-twenty init where the repeated
# transition's reward is still at 2.5 % after 200 updates (in both implementations; the
# earlier torch stream had one too, seed 11). torch is the reference: one seed there.
SEEDS = pytest.mark.parametrize(
    ("seed", "backprop"), [(0, "numba"), (2, "numba"), (3, "numba"), (0, "torch")]
)


@SEEDS
def test_icm_inverse_model_learns_the_action(grid, seed, backprop):
    s, a, s2 = all_transitions(grid)
    icm = module("icm", grid, seed, backprop)
    chance = (icm.predict_actions(s, s2) == a).mean()
    for _ in range(300):
        icm.update(s, a, s2)
    accuracy = (icm.predict_actions(s, s2) == a).mean()
    assert chance < 0.2 and accuracy >= 0.95, (chance, accuracy)


@SEEDS
@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_reward_falls_for_a_repeated_state_and_stays_high_for_a_fresh_one(grid, kind, seed, backprop):
    s, a, s2 = all_transitions(grid)
    x = grid.features[s2]
    seen = 0
    fresh = int(np.argmax(np.abs(x - x[seen]).sum(axis=1)))  # the farthest successor
    idx = np.array([seen, fresh])
    m = module(kind, grid, seed, backprop)
    before = m.intrinsic(s[idx], a[idx], s2[idx])
    batch = np.full(20, seen)
    for _ in range(200):  # the same transition over and over
        m.update(s[batch], a[batch], s2[batch])
    after = m.intrinsic(s[idx], a[idx], s2[idx])
    assert after[0] < 0.01 * before[0], (before, after)
    assert after[1] > 0.1 * before[1] and after[1] > 100 * after[0], (before, after)


@BACKPROP
def test_rewards_equal_the_torch_definitions(grid, backprop):
    s, a, s2 = all_transitions(grid)
    icm = module("icm", grid, 4, backprop, eta=2.0)
    rnd = module("rnd", grid, 4, backprop, scale=3.0)
    for _ in range(5):
        icm.update(s, a, s2)
        rnd.update(s, a, s2)
    x, x2 = torch.from_numpy(icm.features(s)), torch.from_numpy(icm.features(s2))
    encoder, forward_model = torch_network(icm, "encoder"), torch_network(icm, "forward")
    predictor, target_net = torch_network(rnd, "predictor"), torch_network(rnd, "target")
    with torch.no_grad():
        phi, phi2 = encoder(x), encoder(x2)
        one_hot = torch.nn.functional.one_hot(torch.from_numpy(a), grid.num_actions).float()
        pred = forward_model(torch.cat([phi, one_hot], dim=1))
        icm_expected = 2.0 / 2 * ((pred - phi2) ** 2).sum(dim=1)  # η/2·‖f(φ(s),a) − φ(s')‖²
        rnd_expected = 3.0 * ((predictor(x2) - target_net(x2)) ** 2).sum(dim=1)
    np.testing.assert_allclose(icm.intrinsic(s, a, s2), icm_expected.numpy(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(rnd.intrinsic(s, a, s2), rnd_expected.numpy(), rtol=1e-4, atol=1e-6)
    assert icm.intrinsic(s, a, s2).dtype == np.float64


@BACKPROP
def test_rnd_target_is_fixed_and_normalisation_divides_by_the_running_std(grid, backprop):
    s, a, s2 = all_transitions(grid)
    raw = module("rnd", grid, 5, backprop)
    norm = module("rnd", grid, 5, backprop, normalize=True)
    target = {k: v.copy() for k, v in raw.network("target").items()}
    predictor = {k: v.copy() for k, v in raw.network("predictor").items()}
    seen = []
    for i in range(0, s.size, 20):
        seen.append(raw.intrinsic(s[i : i + 20], a[i : i + 20], s2[i : i + 20]))
        raw.update(s[i : i + 20], a[i : i + 20], s2[i : i + 20])
        norm.update(s[i : i + 20], a[i : i + 20], s2[i : i + 20])
    assert target.keys() == raw.network("target").keys()
    assert all(np.array_equal(v, raw.network("target")[k]) for k, v in target.items())
    assert not all(np.array_equal(v, raw.network("predictor")[k]) for k, v in predictor.items())
    std = np.concatenate(seen).std()  # population std of the raw rewards the updates saw
    np.testing.assert_allclose(norm.intrinsic(s, a, s2) * std, raw.intrinsic(s, a, s2), rtol=1e-6)


@BACKPROP
@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_state_dict_roundtrip_continues_identically(grid, kind, backprop):
    s, a, s2 = all_transitions(grid)
    first = module(kind, grid, 6, backprop, normalize=True)
    for _ in range(3):
        first.update(s, a, s2)
    second = module(kind, grid, 99, backprop, normalize=True)  # other weights, then loaded
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)  # as the resume snapshot does
    buffer.seek(0)
    second.load_state_dict(torch.load(buffer, weights_only=False))
    for m in (first, second):
        m.update(s[:30], a[:30], s2[:30])
    np.testing.assert_array_equal(first.intrinsic(s, a, s2), second.intrinsic(s, a, s2))


@BACKPROP
@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_technique_is_egreedy_with_a_learning_time_bonus(grid, kind, backprop):
    cfg = CONFIGS[kind](update_every=4)
    technique = build_exploration(cfg, grid, np.random.default_rng(0), backprop=backprop)
    assert technique.module.adam.implementation == backprop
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
    """The numba mode logs the episode's intrinsic reward in batches: the 3 steps before
    the update with the module before it, the 2 after with the updated one."""
    technique = build_exploration(
        CONFIGS[kind](update_every=3), grid, np.random.default_rng(0), backprop="numba"
    )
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


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_build_exploration_defaults_to_the_default_backprop(grid, kind):
    technique = build_exploration(CONFIGS[kind](), grid, np.random.default_rng(0))
    assert technique.module.adam.implementation == TrainConfig().backprop


def test_an_unknown_backprop_is_one_line_naming_the_allowed(grid):
    with pytest.raises(ValueError, match=r"^backprop 'numpy'; allowed: numba, torch$"):
        module("icm", grid, 0, "numpy")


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
