"""Every exploration technique end to end (issue 8): one multirun on gridworld over all of
``conf/exploration/`` → ``dbql dsmc`` → ``dbql report``."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pandas as pd
import yaml

from dbql_cli.paths import CONF_DIR

REPO = Path(__file__).resolve().parents[1]
TECHNIQUES = ("egreedy", "noisynet", "icm", "rnd", "goexplore_icm", "goexplore_rnd")


def _dbql(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "dbql_cli.cli", *args], cwd=cwd, env=env, capture_output=True, text=True
    )


def test_every_technique_runs_through_run_dsmc_and_report(tmp_path):
    assert sorted(p.stem for p in (CONF_DIR / "exploration").glob("*.yaml")) == sorted(TECHNIQUES)
    sweep = tmp_path / "multirun"
    run = _dbql(
        "run", "-m", "env=gridworld", "agent=dbql", f"exploration={','.join(TECHNIQUES)}",
        "train.episodes=30", "train.checkpoint_every_episodes=15",
        "train.progress=none", f"hydra.sweep.dir={sweep}", cwd=tmp_path,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    dsmc = _dbql("dsmc", str(sweep), "--method", "exact", "--no-progress", cwd=tmp_path)
    assert dsmc.returncode == 0, dsmc.stderr[-2000:]
    rep = _dbql("report", str(sweep), cwd=tmp_path)
    assert rep.returncode == 0, rep.stderr[-2000:]
    assert f"{len(TECHNIQUES)} runs, 0 skipped" in rep.stdout
    jobs = sorted(p for p in sweep.iterdir() if (p / "episodes.csv").is_file())
    seen = set()
    for job in jobs:
        name = yaml.safe_load((job / "config.yaml").read_text())["exploration"]["name"]
        seen.add(name)
        episodes = pd.read_csv(job / "episodes.csv")
        assert len(episodes) == 30
        returned = episodes["returned"].sum()
        assert (returned > 0) == name.startswith("goexplore"), name
        assert (episodes["intrinsic_reward"].abs().sum() > 0) == (name in ("icm", "rnd") or returned > 0), (
            name
        )
        dsmc_rows = pd.read_csv(job / "dsmc.csv")
        exact = dsmc_rows[dsmc_rows["method"] == "exact"]
        assert sorted(set(exact["episode"].astype(int))) == [15, 30]
        assert exact["grp"].between(0, 1).all()
    assert seen == set(TECHNIQUES)
    learning = pd.read_csv(sweep / "report" / "tables" / "learning.csv")
    assert sorted(learning["exploration"]) == sorted(TECHNIQUES)
    assert (sweep / "report" / "report.html").is_file()
