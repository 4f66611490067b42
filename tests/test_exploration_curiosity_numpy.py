"""The curiosity modules' NumPy update (train.backprop=numpy): hand-written gradients equal
torch autograd's of the same loss, and NumPy updates track the torch updates."""

from __future__ import annotations

import copy
import io

import numpy as np
import pytest
import torch
from test_exploration_curiosity import all_transitions, module

from dbql_cli.envs.registry import load_model
from dbql_cli.exploration import build_exploration
from dbql_cli.run_app import compose_config

pytestmark = pytest.mark.usefixtures("one_torch_thread")


@pytest.fixture(scope="module")
def grid():
    return load_model("gridworld", noise=0.0)


def batches(model, count, size=20, seed=0):
    """``count`` minibatches of transitions, with repeats (as a training run has)."""
    s, a, s2 = all_transitions(model)
    rng = np.random.default_rng(seed)
    for _ in range(count):
        i = rng.integers(s.size, size=size)
        yield s[i], a[i], s2[i]


def autograd(m, s, a, s2) -> list[np.ndarray]:
    """torch autograd's gradient of the module's ``loss`` (the torch path's definition)."""
    params = m.trained_parameters()
    for p in params:
        p.grad = None
    x, x2 = torch.from_numpy(m.features(s)), torch.from_numpy(m.features(s2))
    m.loss(x, torch.from_numpy(a), x2).backward()
    grads = [p.grad.numpy().copy() for p in params]
    for p in params:
        p.grad = None
    return grads


@pytest.mark.parametrize(("kind", "cfg"), [("icm", {}), ("icm", {"beta": 0.8}), ("rnd", {"scale": 2.0})])
def test_numpy_gradients_equal_autograd(grid, kind, cfg):
    m = module(kind, grid, 3, **cfg)
    for s, a, s2 in batches(grid, 5, seed=1):  # away from the initial weights
        m.update(s, a, s2)
    for s, a, s2 in batches(grid, 3, size=25, seed=2):
        expected = autograd(m, s, a, s2)
        ours = m.gradients(m.features(s), a, m.features(s2))
        assert len(ours) == len(expected) == len(m.trained_parameters())
        for g, e, p in zip(ours, expected, m.trained_parameters(), strict=True):
            assert g.shape == tuple(p.shape)
            np.testing.assert_allclose(g, e, rtol=1e-4, atol=1e-6)
            assert np.abs(e).sum() > 0  # every parameter has a gradient to compare


@pytest.mark.parametrize(
    ("kind", "cfg"), [("icm", {}), ("icm", {"normalize": True}), ("rnd", {}), ("rnd", {"normalize": True})]
)
def test_update_returns_the_batchs_rewards_before_its_step(grid, kind, cfg):
    """update() hands back the intrinsic rewards intrinsic() gave its batch just before the
    step (the logged column of the steps it trains on), read off the step's forward pass;
    with normalize, divided by the statistics before the batch joins them."""
    m = module(kind, grid, 5, **cfg)
    for s, a, s2 in batches(grid, 6, seed=4):
        before = m.intrinsic(s, a, s2)
        std = m.reward_std.std
        returned = m.update(s, a, s2)
        np.testing.assert_allclose(returned, before, rtol=1e-5, atol=1e-9)
        assert not np.allclose(m.intrinsic(s, a, s2), before, rtol=1e-5)  # the step changed them
        if cfg:
            assert m.reward_std.std != std and m.reward_std.count > 0


def test_icm_encoder_gradient_has_both_heads_and_no_forward_term_through_s_next(grid):
    """β = 1 (forward loss only): the encoder still gets dφ(s) from the forward model,
    but φ(s') is the detached target, so only the rows of s are reached."""
    m = module("icm", grid, 4, beta=1.0)
    s, a, s2 = next(batches(grid, 1, seed=3))
    ours = m.gradients(m.features(s), a, m.features(s2))
    expected = autograd(m, s, a, s2)
    for g, e in zip(ours, expected, strict=True):
        np.testing.assert_allclose(g, e, rtol=1e-4, atol=1e-6)
    n_encoder = len(list(m.encoder.parameters()))
    assert all(np.abs(g).sum() > 0 for g in ours[:n_encoder])
    n_inverse = len(list(m.inverse.parameters()))
    assert all(np.abs(g).sum() == 0 for g in ours[n_encoder : n_encoder + n_inverse])


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_numpy_updates_track_torch_updates(grid, kind):
    ours, theirs = module(kind, grid, 5, "numpy"), module(kind, grid, 5, "torch")
    for p, q in zip(ours.trained_parameters(), theirs.trained_parameters(), strict=True):
        assert torch.equal(p, q)  # same initial weights from the same generator
    initial = [p.detach().clone() for p in theirs.trained_parameters()]
    for s, a, s2 in batches(grid, 20, seed=4):
        ours.update(s, a, s2)
        theirs.update(s, a, s2)
    moved = 0.0
    for p, q, p0 in zip(ours.trained_parameters(), theirs.trained_parameters(), initial, strict=True):
        np.testing.assert_allclose(p.detach().numpy(), q.detach().numpy(), rtol=1e-4, atol=1e-5)
        moved = max(moved, float((q.detach() - p0).abs().max()))
    assert moved > 0.05  # 20 Adam steps of lr 0.005 moved the weights: the check has teeth
    s, a, s2 = all_transitions(grid)
    np.testing.assert_allclose(ours.intrinsic(s, a, s2), theirs.intrinsic(s, a, s2), rtol=1e-3, atol=1e-6)
    # the optimizer's state is torch's: same format, same step count, close moments
    mine, torch_state = ours.optimizer.state_dict()["state"], theirs.optimizer.state_dict()["state"]
    assert mine.keys() == torch_state.keys()
    for key in mine:
        assert mine[key]["step"].dtype == torch_state[key]["step"].dtype
        assert float(mine[key]["step"]) == float(torch_state[key]["step"]) == 20.0
        np.testing.assert_allclose(
            mine[key]["exp_avg"].numpy(), torch_state[key]["exp_avg"].numpy(), rtol=1e-3, atol=1e-6
        )


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_rewards_follow_the_numpy_updates(grid, kind):
    """The reward views were taken after flattening: they see every NumPy Adam step."""
    m = module(kind, grid, 6)
    s, a, s2 = all_transitions(grid)
    before = m.intrinsic(s, a, s2)
    step = next(batches(grid, 1, seed=5))
    m.update(*step)
    after = m.intrinsic(s, a, s2)
    assert not np.array_equal(before, after)
    assert m._adam.flat.intact()
    # and equal the torch networks' rewards on the updated weights
    reference = module(kind, grid, 6, "torch")
    for name, net in m.networks().items():
        reference.networks()[name].load_state_dict(net.state_dict())
    np.testing.assert_array_equal(after, reference.intrinsic(s, a, s2))
    assert m.intrinsic_one(int(s[7]), int(a[7]), int(s2[7])) == pytest.approx(after[7], rel=1e-5)


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_snapshots_move_between_backprop_modes(grid, kind):
    """One snapshot format: a torch-mode state continues under NumPy like under torch."""
    first = module(kind, grid, 7, "torch", normalize=True)
    for s, a, s2 in batches(grid, 3, seed=6):
        first.update(s, a, s2)
    buffer = io.BytesIO()
    torch.save(first.state_dict(), buffer)
    continued = {}
    for mode in ("numpy", "torch"):
        buffer.seek(0)
        m = module(kind, grid, 99, mode, normalize=True)
        m.load_state_dict(torch.load(buffer, weights_only=False))
        for s, a, s2 in batches(grid, 5, seed=7):
            m.update(s, a, s2)
        continued[mode] = m
    s, a, s2 = all_transitions(grid)
    np.testing.assert_allclose(
        continued["numpy"].intrinsic(s, a, s2), continued["torch"].intrinsic(s, a, s2), rtol=1e-3, atol=1e-6
    )
    assert float(continued["numpy"].optimizer.state_dict()["state"][0]["step"]) == 8.0


@pytest.mark.parametrize("technique", ["icm", "rnd", "goexplore_icm", "goexplore_rnd"])
@pytest.mark.parametrize("mode", ["numpy", "torch"])
def test_techniques_give_train_backprop_to_their_module(grid, technique, mode):
    cfg, _ = compose_config(["env=gridworld", f"exploration={technique}", f"train.backprop={mode}"])
    built = build_exploration(cfg.exploration, grid, np.random.default_rng(0), None, cfg.train.backprop)
    assert built.module.backprop == mode
    assert hasattr(built.module, "_adam") == (mode == "numpy")


def test_unknown_backprop_is_rejected(grid):
    with pytest.raises(ValueError, match="allowed: numba, numpy, torch"):
        module("icm", grid, 0, "jax")


@pytest.mark.parametrize("kind", ["icm", "rnd"])
def test_intrinsic_one_reuses_a_reward_only_until_the_weights_change(grid, kind):
    s, a, s2 = all_transitions(grid)
    picks = [int(i) for i in np.random.default_rng(9).integers(s.size, size=12)] * 2  # with repeats
    m = module(kind, grid, 8, normalize=True)

    def ones():
        return [m.intrinsic_one(int(s[i]), int(a[i]), int(s2[i])) for i in picks]

    def fresh():  # raw_one computes from the current weights; intrinsic's normalisation
        return [m.raw_one(int(s[i]), int(a[i]), int(s2[i])) / m.reward_std.std for i in picks]

    before = ones()
    assert before == fresh()
    np.testing.assert_allclose(before, m.intrinsic(s[picks], a[picks], s2[picks]), rtol=1e-5)
    snapshot = copy.deepcopy(m.state_dict())  # state_dict shares the parameters
    m.update(*next(batches(grid, 1, seed=8)))
    after = ones()
    assert after == fresh() and after != before
    m.load_state_dict(snapshot)
    assert ones() == before


@pytest.mark.parametrize("technique", ["icm", "rnd"])
def test_batched_intrinsic_log_equals_the_per_step_one(tmp_path, technique):
    """With train.backprop=numpy the ``intrinsic_reward`` column is computed in batches
    (before each module update and at the episode's end): the same numbers as one call
    per step up to float32 rounding, and nothing else in the run changes."""
    import pandas as pd
    from omegaconf import OmegaConf

    from dbql_cli.run_app import compose_config
    from dbql_cli.train import Trainer

    frames = []
    for defer in (True, False):
        obj, cfg = compose_config(
            ["env=gridworld", "agent=dbql", f"exploration={technique}", "train.episodes=40", "seed=2"]
        )
        trainer = Trainer(
            obj,
            tmp_path / f"defer{defer}",
            env_dict=OmegaConf.to_container(cfg.env, resolve=True),
            config_text=OmegaConf.to_yaml(cfg, resolve=True),
            progress="none",
        )
        assert trainer.exploration.defer  # the default in NumPy mode
        trainer.exploration.defer = defer
        trainer.run()
        frames.append(pd.read_csv(tmp_path / f"defer{defer}" / "episodes.csv"))
    batched, per_step = frames
    assert (per_step["intrinsic_reward"] > 0).all()
    np.testing.assert_allclose(batched["intrinsic_reward"], per_step["intrinsic_reward"], rtol=1e-5)
    others = [c for c in batched.columns if c not in ("intrinsic_reward", "wall_time")]
    pd.testing.assert_frame_equal(batched[others], per_step[others])
