"""`dbql run`: the run directory contract, determinism, resume, and SIGKILL safety."""

from __future__ import annotations

import copy
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numba
import pandas as pd
import pytest
import torch
import yaml
from omegaconf import OmegaConf

from dbql_cli import jobs
from dbql_cli.agents.base import DIAGNOSTICS
from dbql_cli.cli import main
from dbql_cli.compose import compose_config, to_config
from dbql_cli.nn.checkpoint import load_checkpoint
from dbql_cli.nn.kernels import kernel_cpu
from dbql_cli.paths import is_run_dir
from dbql_cli.train import COLUMNS, VERSIONED, Trainer

DBQL = [sys.executable, "-m", "dbql_cli.cli"]
FAST = ["env=cdrive2", "train.progress=none"]
# Columns that must be reproduced exactly (wall_time differs between runs).
REPRODUCIBLE = [c for c in COLUMNS if c != "wall_time"]


def run(*args: str) -> None:
    assert main(["run", *args]) == 0


def episodes(run_dir: Path) -> pd.DataFrame:
    return pd.read_csv(run_dir / "episodes.csv")


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def test_run_directory_contract(tmp_path):
    run(
        "env=cdrive2",
        "agent=dbql_dp",
        "n=2",
        "seed=3",
        "train.episodes=60",
        "train.checkpoint_every_episodes=25",
        "train.progress=none",
    )
    dirs = list(tmp_path.glob("outputs/runs/*/*/*/*"))
    assert len(dirs) == 1
    d = dirs[0]
    assert re.fullmatch(
        r"outputs/runs/cdrive2/dbql_dp-egreedy-n2/seed3/\d{4}-\d\d-\d\d_\d\d-\d\d-\d\d",
        str(d.relative_to(tmp_path)),
    )
    assert is_run_dir(d)

    config = yaml.safe_load((d / "config.yaml").read_text())
    assert {"env", "agent", "exploration", "n", "seed", "train"} <= set(config)
    assert config["agent"]["name"] == "dbql_dp" and config["n"] == 2 and config["env"]["name"] == "cdrive2"
    assert config["train"]["max_episode_steps"] == 100  # resolved interpolation

    df = episodes(d)
    assert list(df.columns) == list(COLUMNS)
    assert df["episode"].tolist() == list(range(1, 61))
    assert (df["global_step"] == df["length"].cumsum()).all()
    assert ((df["terminated"] + df["truncated"]) <= 1).all()
    assert (df["goal"] <= df["terminated"]).all()
    assert df["epsilon"].iloc[0] == 1.0 and df["epsilon"].iloc[1] == pytest.approx(0.999)
    assert df["wall_time"].is_monotonic_increasing

    names = sorted(p.name for p in (d / "checkpoints").iterdir())
    assert names == ["ckpt_0000025.pt", "ckpt_0000050.pt", "ckpt_0000060.pt"]
    raw = torch.load(d / "checkpoints" / "ckpt_0000050.pt", weights_only=True)
    assert raw["episode"] == 50 and raw["global_step"] == int(df["global_step"].iloc[49])
    assert (
        raw["agent"] == "dbql_dp"
        and raw["network"]["kind"] == "value"
        and raw["network"]["hidden"] == [64, 64]
    )
    assert raw["env"]["name"] == "cdrive2" and len(raw["feature_names"]) == raw["network"]["in_features"]
    assert raw["wall_time"] == pytest.approx(df["wall_time"].iloc[49], abs=1e-3)

    timers = json.loads((d / "timers.json").read_text())
    assert {"episode", "acting", "learning_step", "target", "backprop", "soft_update"} <= set(timers["means"])
    assert timers["counts"]["episode"] == 60 and timers["cache"]["misses"] > 0
    assert 0 < timers["cache"]["hit_rate"] < 1

    summary = json.loads((d / "summary.json").read_text())
    assert summary["status"] == "complete" and summary["episodes"] == 60
    assert summary["objective"] == pytest.approx(df["return"].tail(100).mean())
    assert summary["cpu"] == kernel_cpu() and summary["cpu"]  # the kernels' CPU, for reproducing
    assert summary["versions"]["numba"] == numba.__version__ and set(summary["versions"]) == set(VERSIONED)


def test_kernel_cpu_is_numbas_target(monkeypatch):
    monkeypatch.setattr(numba.config, "CPU_NAME", "generic")
    assert kernel_cpu() == "generic"


def test_multirun_job_directories(tmp_path):
    run("-m", *FAST, "train.episodes=5", "seed=1,2")
    jobs = sorted(p for p in tmp_path.glob("outputs/multirun/*/*/*") if p.is_dir())
    assert [j.name for j in jobs] == ["0", "1"]
    assert re.fullmatch(
        r"\d{4}-\d\d-\d\d/\d\d-\d\d-\d\d", str(jobs[0].parent.relative_to(tmp_path / "outputs/multirun"))
    )
    assert all(is_run_dir(j) for j in jobs)
    assert [yaml.safe_load((j / "config.yaml").read_text())["seed"] for j in jobs] == [1, 2]


def test_same_command_gives_identical_returns(tmp_path):
    # The real command line, twice, in fresh processes.
    args = ["run", *FAST, "agent=dbql_dp", "n=2", "train.episodes=150"]
    env = os.environ | {"PYTHONHASHSEED": "random"}
    for name in ("a", "b"):
        subprocess.run([*DBQL, *args, f"hydra.run.dir={name}"], check=True, env=env, capture_output=True)
    a, b = (episodes(tmp_path / n) for n in "ab")
    cpus = {json.loads((tmp_path / n / "summary.json").read_text())["cpu"] for n in "ab"}
    assert len(cpus) == 1  # same seed, same returns: on the same CPU (docs/internals.md)
    assert a["return"].to_numpy().tobytes() == b["return"].to_numpy().tobytes()
    pd.testing.assert_frame_equal(a[REPRODUCIBLE], b[REPRODUCIBLE])
    c_args = [*FAST, "agent=dbql_dp", "n=2", "train.episodes=150", "seed=2", "hydra.run.dir=c"]
    run(*c_args)
    assert not episodes(tmp_path / "c")["return"].equals(a["return"])  # the seed matters


AGENT_ARGS = [
    ["agent=dqn"],
    ["agent=dbql_s"],
    ["agent=dbql_s", "n=3"],
    ["agent=dbql"],
    ["agent=dbql_dp", "n=2"],
    ["agent=dbql_m", "n=2"],
]
#: (overrides, episodes): egreedy on cdrive2, and every exploration × every agent on the
#: gridworld (short: noise generators, curiosity modules and their optimizers must resume).
RESUME_CASES = [
    ([*FAST, *a], 300)
    for a in (
        ["agent=dbql_dp", "n=2"],
        ["agent=dqn"],
        ["agent=dqn", "agent.mask=false"],
        ["agent=dbql_s", "n=3"],
        ["agent=dbql_m", "n=3"],
    )
] + [
    (["env=gridworld", "train.progress=none", f"exploration={x}", *a], 16)
    for x in ("noisynet", "icm", "rnd")
    for a in AGENT_ARGS
]


@pytest.mark.parametrize(
    ("overrides", "total"),
    RESUME_CASES,
    ids=[" ".join(o[2:] if "env=gridworld" in o else o[1:]) for o, _ in RESUME_CASES],
)
def test_resume_reproduces_the_uninterrupted_run(tmp_path, overrides, total):
    half = total // 2
    common = [*overrides, f"train.checkpoint_every_episodes={max(total // 8, 1)}"]
    if "env=gridworld" not in overrides:  # `dbql run` and `dbql run --resume`
        run(*common, f"train.episodes={total}", "hydra.run.dir=whole")
        run(*common, f"train.episodes={half}", "hydra.run.dir=half")
        assert main(["run", "--resume", str(tmp_path / "half"), f"train.episodes={total}"]) == 0
    else:  # the techniques' state: composed once, each part trained as `dbql run` trains its job
        _, cfg = compose_config(common)
        for run_dir, episodes_, resume in (
            ("whole", total, False),
            ("half", half, False),
            ("half", total, True),
        ):
            part = copy.deepcopy(cfg)
            part.train.episodes, part.train.resume = episodes_, resume
            jobs.train(part, to_config(part), tmp_path / run_dir, "none")
    whole, resumed = episodes(tmp_path / "whole"), episodes(tmp_path / "half")
    assert len(resumed) == total
    pd.testing.assert_frame_equal(whole[REPRODUCIBLE], resumed[REPRODUCIBLE])
    assert resumed["wall_time"].iloc[half] >= resumed["wall_time"].iloc[half - 1]  # time continues
    ckpts = sorted(p.name for p in (tmp_path / "whole" / "checkpoints").iterdir())
    # the same checkpoints, plus the one at the end of the first part's budget
    assert sorted(p.name for p in (tmp_path / "half" / "checkpoints").iterdir()) == sorted(
        {*ckpts, f"ckpt_{half:07d}.pt"}
    )
    for name in ckpts:  # same networks at every checkpoint
        a = load_checkpoint(tmp_path / "whole" / "checkpoints" / name)["state_dict"]
        b = load_checkpoint(tmp_path / "half" / "checkpoints" / name)["state_dict"]
        assert all(torch.equal(a[k], b[k]) for k in a)


def test_train_resume_true_continues_the_latest_run_of_the_config(tmp_path):
    run(*FAST, "train.episodes=20")
    first = list(tmp_path.glob("outputs/runs/*/*/*/*"))
    run(*FAST, "train.episodes=30", "train.resume=true")
    assert list(tmp_path.glob("outputs/runs/*/*/*/*")) == first
    assert len(episodes(first[0])) == 30


def test_a_run_directory_is_not_overwritten(tmp_path, capsys):
    run(*FAST, "train.episodes=5", "hydra.run.dir=r")
    assert main(["run", *FAST, "train.episodes=5", "hydra.run.dir=r"]) == 2
    assert "already holds a run" in capsys.readouterr().err
    assert len(episodes(tmp_path / "r")) == 5


def test_a_snapshot_of_0_1_0_is_refused_in_one_line_and_the_run_kept(tmp_path, capsys):
    from dbql_cli.snapshot import SnapshotStore
    from dbql_cli.train import SNAPSHOT

    run(*FAST, "train.episodes=5", "hydra.run.dir=r")
    store = SnapshotStore(tmp_path / "r" / SNAPSHOT.parent, SNAPSHOT.name)
    snap = store.load()
    snap["agent"] = {
        "online": {},
        "target": {},
        "optimizer": {},
        "buffer": snap["agent"]["buffer"],
    }  # 0.1.0's keys
    store.save(snap)
    before = (tmp_path / "r" / "episodes.csv").read_text()
    assert main(["run", "--resume", str(tmp_path / "r"), "train.episodes=10"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert any("written by dbql 0.1.0" in line for line in err), err
    assert (tmp_path / "r" / "episodes.csv").read_text() == before


def test_sigkill_leaves_valid_files_and_resume_recovers(tmp_path):
    args = [
        *FAST,
        "agent=dbql",
        "train.episodes=1000",
        "train.checkpoint_every_episodes=100",
        "train.flush_every_seconds=0.05",
    ]
    run(*args, "hydra.run.dir=whole")
    proc = subprocess.Popen(
        [*DBQL, "run", *args, "hydra.run.dir=killed"], stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    killed = tmp_path / "killed"
    deadline = time.monotonic() + 120
    while not (killed / "checkpoints" / "ckpt_0000300.pt").exists() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"

    df = episodes(killed)  # parseable, complete rows only
    learned = list(DIAGNOSTICS[:-1])  # empty for an episode without a learning step
    assert list(df.columns) == list(COLUMNS) and df.drop(columns=learned).notna().all().all()
    assert df["episode"].tolist() == list(range(1, len(df) + 1))
    for ckpt in (killed / "checkpoints").iterdir():
        assert load_checkpoint(ckpt)["episode"] == int(ckpt.stem.split("_")[1])
    assert json.loads((killed / "summary.json").read_text())["status"] == "running"
    assert main(["run", "--resume", str(killed)]) == 0
    assert not list(killed.rglob(".*.tmp"))  # a killed writer's temporary files are cleaned up
    pd.testing.assert_frame_equal(episodes(tmp_path / "whole")[REPRODUCIBLE], episodes(killed)[REPRODUCIBLE])


def test_optuna_sweeper_optimises_the_returned_objective(tmp_path):
    pytest.importorskip("hydra_plugins.hydra_optuna_sweeper")
    run(
        "-m",
        *FAST,
        "train.episodes=30",
        "hydra/sweeper=optuna",
        "hydra.sweeper.n_trials=2",
        "hydra.sweeper.direction=maximize",
        "agent.lr=interval(0.001,0.01)",
    )
    sweep = next(tmp_path.glob("outputs/multirun/*/*"))
    best = yaml.safe_load((sweep / "optimization_results.yaml").read_text())["best_value"]
    objectives = [
        json.loads((j / "summary.json").read_text())["objective"] for j in sweep.iterdir() if j.is_dir()
    ]
    assert len(objectives) == 2 and best == pytest.approx(max(objectives))


def test_budgets_and_time_based_checkpoints(tmp_path):
    run(*FAST, "train.episodes=null", "train.steps=100", "hydra.run.dir=steps")
    df = episodes(tmp_path / "steps")
    assert df["global_step"].iloc[-1] >= 100 > df["global_step"].iloc[-2]  # stops at an episode's end

    run(*FAST, "train.episodes=null", "train.seconds=0.3", "hydra.run.dir=seconds")
    df = episodes(tmp_path / "seconds")
    assert df["wall_time"].iloc[-1] >= 0.3 >= df["wall_time"].iloc[-2]  # (the CSV rounds to ms)

    run(
        *FAST,
        "train.episodes=4",
        "train.checkpoint_every_episodes=null",
        "train.checkpoint_every_seconds=1e-9",
        "hydra.run.dir=t",
    )
    assert sorted(p.name for p in (tmp_path / "t" / "checkpoints").iterdir()) == [
        f"ckpt_000000{i}.pt" for i in range(1, 5)
    ]


def test_a_run_flushes_subnormals_unless_told_not_to(tmp_path):
    """Adam's moments of rarely-nonzero gradients decay through the float32 subnormal range,
    where arithmetic is ~20× slower. train.flush_denormals (default true) flushes them: in
    the numba Adam kernel (the agent's and the curiosity module's), and as the thread's
    FTZ/DAZ flags with train.backprop=torch; false keeps subnormals."""

    def trainer(*overrides: str) -> Trainer:
        obj, cfg = compose_config(["env=gridworld", "exploration=icm", "train.progress=none", *overrides])
        return Trainer(
            obj, tmp_path / str(len(list(tmp_path.iterdir()))), env_dict=OmegaConf.to_container(cfg.env)
        )

    on, off = trainer(), trainer("train.flush_denormals=false")
    assert on.agent.learner.adam.flush and on.exploration.module.adam.flush
    assert not off.agent.learner.adam.flush and not off.exploration.module.adam.flush
    subnormal = torch.tensor([1e-39], dtype=torch.float32)
    try:
        trainer("train.backprop=torch")
        assert (subnormal * 1.0).item() == 0.0  # flushed
        assert (torch.tensor([1e-37]) * 1.0).item() != 0.0  # normals stay
        trainer("train.backprop=torch", "train.flush_denormals=false")
        assert (subnormal * 1.0).item() == subnormal.item()
    finally:
        torch.set_flush_denormal(False)


def test_a_run_limits_numpys_blas_threads_like_torchs(tmp_path):
    """Jobs run one per core; OpenBLAS would start a thread per core in each of them, and
    those threads spin beside the parallel job (measured: 2 parallel racetrack runs took
    31–34 s instead of 6–9 s). A run applies train.torch_threads to NumPy's BLAS too."""
    from threadpoolctl import threadpool_info, threadpool_limits

    from dbql_cli.jobs import train_in_process

    def blas_threads() -> set[int]:
        return {i["num_threads"] for i in threadpool_info() if i["user_api"] == "blas"}

    with threadpool_limits(limits=None):  # restore the process's setting afterwards
        for threads in (1, 2):
            train_in_process(
                ["env=gridworld", "train.episodes=2", f"train.torch_threads={threads}"],
                tmp_path / f"t{threads}",
            )
            assert blas_threads() == {threads}
