"""Checkpoint save/load and the greedy policy that `dbql dsmc` uses."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest
import torch

from dbql_cli.dsmc.policy import greedy_policy
from dbql_cli.envs.registry import load_model
from dbql_cli.errors import DbqlError
from dbql_cli.nn.checkpoint import load_checkpoint, make_checkpoint, save_checkpoint
from dbql_cli.nn.modules import build_network
from dbql_cli.nn.networks import init_parameters, network_spec


@pytest.fixture(scope="module")
def cdrive2():
    return load_model("cdrive2")


def _checkpoint(model, kind: str, seed: int = 0) -> tuple[dict, torch.nn.Module]:
    out = 1 if kind == "value" else model.num_actions
    spec = network_spec(kind, model.num_features, out)
    params = init_parameters(spec, np.random.default_rng(seed))
    net = build_network(spec)
    net.load_state_dict({k: torch.from_numpy(v) for k, v in params.items()})
    return make_checkpoint(
        episode=5,
        global_step=123,
        wall_time=1.5,
        agent="dbql" if kind == "value" else "dqn",
        network=spec,
        gamma=0.99,
        state=params,
        feature_names=model.feature_names,
        env={"name": "cdrive2"},
    ), net


def test_roundtrip_weights_only(tmp_path, cdrive2):
    ckpt, net = _checkpoint(cdrive2, "value")
    # the state may be NumPy arrays (the learners' parameters) or tensors (a torch module's)
    fields = ("episode", "global_step", "wall_time", "agent", "network", "gamma", "feature_names", "env")
    from_tensors = make_checkpoint(**{k: ckpt[k] for k in fields}, state=net.state_dict())["state_dict"]
    assert from_tensors.keys() == ckpt["state_dict"].keys()
    assert all(np.array_equal(from_tensors[k], v) for k, v in ckpt["state_dict"].items())
    path = tmp_path / "checkpoints" / "ckpt_0000005.pt"
    save_checkpoint(path, ckpt)
    raw = torch.load(path, weights_only=True)
    assert raw["episode"] == 5 and raw["network"]["kind"] == "value"
    loaded = load_checkpoint(path)
    assert loaded["feature_names"] == cdrive2.feature_names
    for k, v in ckpt["state_dict"].items():  # written without torch, read back as tensors
        assert isinstance(loaded["state_dict"][k], torch.Tensor)
        assert np.array_equal(loaded["state_dict"][k].numpy(), v)


def test_value_policy_matches_brute_force(cdrive2):
    ckpt, net = _checkpoint(cdrive2, "value", seed=3)
    policy = greedy_policy(ckpt, cdrive2)
    states = np.arange(cdrive2.num_states)
    actions = policy(states)
    with torch.no_grad():
        v = net(torch.from_numpy(cdrive2.features)).squeeze(-1).double().numpy()
    for s in states:
        t = cdrive2.transitions(int(s))
        if not t:
            assert actions[s] == -1
            continue
        q = {
            a: sum(p * (r + (0.0 if term else 0.99 * v[n])) for n, p, r, term in outs)
            for a, outs in t.items()
        }
        best = max(q.values())
        assert q[int(actions[s])] == pytest.approx(best, abs=1e-9)
        assert cdrive2.action_mask[s, actions[s]]


def test_q_policy_is_masked_argmax(cdrive2):
    ckpt, net = _checkpoint(cdrive2, "q", seed=4)
    actions = greedy_policy(ckpt, cdrive2)(np.arange(cdrive2.num_states))
    with torch.no_grad():
        q = net(torch.from_numpy(cdrive2.features)).numpy()
    for s in range(cdrive2.num_states):
        mask = cdrive2.action_mask[s]
        if not mask.any():
            assert actions[s] == -1
        else:
            assert mask[actions[s]] and q[s, actions[s]] == q[s][mask].max()


def test_policy_rejects_other_observation_layout(cdrive2):
    ckpt, _ = _checkpoint(cdrive2, "value")
    ckpt["feature_names"] = ["x"]
    with pytest.raises(DbqlError, match="observation layout"):
        greedy_policy(ckpt, cdrive2)


@pytest.mark.parametrize("content", [None, b"", b"not a zip file at all", "foreign"])
def test_load_checkpoint_errors_are_one_line(tmp_path, content):
    path = tmp_path / "ckpt.pt"
    if content == "foreign":
        torch.save({"weights": torch.zeros(2)}, path)
    elif content is not None:
        path.write_bytes(content)
    with pytest.raises(DbqlError) as info:
        load_checkpoint(path)
    assert "\n" not in str(info.value) and str(path) in str(info.value)


def test_checkpoint_file_is_what_torch_save_writes(tmp_path):
    # written without torch (nn/checkpoint.py), read by torch.load as if torch.save wrote it
    rng = np.random.default_rng(1)
    obj = {
        "ints": [0, -(2**31), 2**31, 2**40, -(2**70)],
        "plain": (1.5, float("inf"), "héllo", None, True, False, {"nested": []}),
        "scalar": np.float64(0.25),  # a NumPy scalar is stored as its Python value
        "state_dict": {
            "w": rng.standard_normal((3, 4)).astype(np.float32),
            "transposed": rng.standard_normal((4, 3)).T,  # not C-contiguous: copied
            "zero_d": np.array(7, dtype=np.int64),
            "empty": np.zeros((0, 5), dtype=np.float32),
            "flags": np.array([True, False]),
            "bytes": np.arange(5, dtype=np.uint8),
        },
    }
    from dbql_cli.nn.checkpoint import torch_file_bytes

    (tmp_path / "ours.pt").write_bytes(torch_file_bytes(obj))
    expected = {
        **obj,
        "scalar": 0.25,
        "state_dict": {k: torch.tensor(v).contiguous() for k, v in obj["state_dict"].items()},
    }
    torch.save(expected, tmp_path / "theirs.pt")
    for mmap in (False, True):
        ours = torch.load(tmp_path / "ours.pt", weights_only=True, mmap=mmap)
        theirs = torch.load(tmp_path / "theirs.pt", weights_only=True, mmap=mmap)
        assert {k: v for k, v in ours.items() if k != "state_dict"} == {
            k: v for k, v in theirs.items() if k != "state_dict"
        }
        assert ours["state_dict"].keys() == theirs["state_dict"].keys()
        for k, v in theirs["state_dict"].items():
            got = ours["state_dict"][k]
            assert got.dtype == v.dtype and got.shape == v.shape and got.is_contiguous()
            assert torch.equal(got, v), k
    with pytest.raises(TypeError, match="cannot hold set"):
        torch_file_bytes({"bad": {1, 2}})


def test_a_numba_run_never_imports_torch(tmp_path):
    # torch's import is 2 s of a job's start-up: checkpoints and resume snapshots need none
    code = (
        "import sys\n"
        "from dbql_cli.jobs import train_in_process\n"
        f"train_in_process(['env=cdrive2', 'agent=dbql', 'train.episodes=20', 'train.checkpoint_every_episodes=10'], {str(tmp_path / 'run')!r})\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
        "assert 'momba' not in sys.modules, 'momba was imported (the model is cached)'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True, timeout=300)
    assert len(list((tmp_path / "run" / "checkpoints").glob("ckpt_*.pt"))) == 2
    assert load_checkpoint(tmp_path / "run" / "checkpoints" / "ckpt_0000020.pt")["episode"] == 20
