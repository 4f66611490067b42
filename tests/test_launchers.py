"""Multiruns through Hydra's launchers: joblib (the local default), submitit (Slurm's
launcher, tested through ``submitit_local``) and Ray (a local instance). Each must give
the same run directories as joblib, file for file, and the same returns; the TensorBoard
tracker's child process (forked by each job) writes them under every launcher.

The cluster launchers are optional installs (``pip install -e '.[slurm]'`` / ``'.[ray]'``;
``make install`` installs both, so CI runs these tests).
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
import session_cache

# make test's --dist loadgroup: these tests run on the worker that builds what they read (built_once)
pytestmark = pytest.mark.xdist_group("launchers-joblib")

REPO = Path(__file__).resolve().parents[1]
SWEEP = [
    "env=cdrive2", "agent=dbql", "seed=1,2", "train.episodes=20", "train.checkpoint_every_episodes=10",
    "train.progress=none", "logger=[csv,tensorboard]",
]  # fmt: skip


def _multirun(root: Path, name: str, *launcher: str) -> Path:
    sweep = root / name
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    out = subprocess.run(
        [sys.executable, "-m", "dbql_cli.cli", "run", "-m", *SWEEP, f"hydra.sweep.dir={sweep}", *launcher],
        cwd=root, env=env, capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert out.returncode == 0, out.stderr[-3000:]
    return sweep


def _layout(sweep: Path) -> dict[str, set[str]]:
    """Each job directory's files (the resume snapshot's internals aside), by job."""
    jobs = sorted(p for p in sweep.iterdir() if p.is_dir() and not p.name.startswith("."))
    return {
        job.name: {
            # (an event file's name holds its time, host and process)
            "tb/events" if p.parent.name == "tb" else str(p.relative_to(job))
            for p in job.rglob("*")
            if p.is_file() and "resume" not in p.relative_to(job).parts
        }
        | ({"resume/state.pt"} if (job / "resume" / "state.pt").is_file() else set())
        for job in jobs
    }


def _returns(sweep: Path) -> dict[str, list[float]]:
    """Each job's returns, from episodes.csv, checked against its TensorBoard events."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    out = {}
    for job in _layout(sweep):
        out[job] = pd.read_csv(sweep / job / "episodes.csv")["return"].tolist()
        events = EventAccumulator(str(sweep / job / "tb"), size_guidance={"scalars": 0})
        events.Reload()
        assert [e.value for e in events.Scalars("train/return")] == pytest.approx(out[job])
    return out


def _joblib_multirun(root: Path) -> None:
    sweep = _multirun(root, "joblib", "hydra/launcher=joblib", "hydra.launcher.n_jobs=2")
    layout = _layout(sweep)
    assert sorted(layout) == ["0", "1"] and (sweep / "multirun.yaml").is_file()
    assert {"config.yaml", "episodes.csv", "summary.json", "checkpoints/ckpt_0000020.pt"} <= layout["0"]


@pytest.fixture(scope="module")
def joblib_sweep() -> Path:
    """The reference: joblib's multirun, made once per session (session_cache.built_once:
    this module's tests may run on both xdist workers; each writes its own sweep under
    its tmp_path and only reads this one)."""
    return session_cache.built_once("launchers-joblib", _joblib_multirun) / "joblib"


def test_submitit_local_gives_joblibs_run_directories(joblib_sweep, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_submitit_launcher")
    sweep = _multirun(tmp_path, "submitit", "hydra/launcher=submitit_local")
    assert _layout(sweep) == _layout(joblib_sweep)
    assert (sweep / "multirun.yaml").is_file()
    assert _returns(sweep) == _returns(joblib_sweep)


def test_ray_local_instance_gives_joblibs_run_directories(joblib_sweep, tmp_path):
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    # A local instance on loopback only: two CPUs, no dashboard.
    sweep = _multirun(
        tmp_path, "ray", "hydra/launcher=ray", "+hydra.launcher.ray.init.num_cpus=2",
        "+hydra.launcher.ray.init.include_dashboard=false",
    )  # fmt: skip
    assert _layout(sweep) == _layout(joblib_sweep)
    assert (sweep / "multirun.yaml").is_file()
    assert _returns(sweep) == _returns(joblib_sweep)


RAY_HEAD = """
import sys, ray
ctx = ray.init(num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1")
print(ctx.address_info["gcs_address"], flush=True)
try:
    sys.stdin.read()  # until the test closes our stdin
finally:
    ray.shutdown()
"""


def test_ray_attaches_to_a_running_cluster(joblib_sweep, tmp_path):
    """hydra/launcher=ray_attach hydra.launcher.ray.init.address=…: the jobs run on a Ray
    instance started by another process (here a local one, standing in for a cluster)."""
    pytest.importorskip("hydra_plugins.hydra_ray_launcher")
    head = subprocess.Popen(
        [sys.executable, "-c", RAY_HEAD], stdin=subprocess.PIPE, stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL, text=True,
    )  # fmt: skip
    try:
        address = head.stdout.readline().strip()
        assert address, "the Ray head did not start"
        sweep = _multirun(
            tmp_path,
            "ray_attach",
            "hydra/launcher=ray_attach",
            f"hydra.launcher.ray.init.address={address}",
        )
    finally:
        head.stdin.close()  # the head shuts its instance down
        head.wait(timeout=60)
    assert _layout(sweep) == _layout(joblib_sweep)
    assert _returns(sweep) == _returns(joblib_sweep)
