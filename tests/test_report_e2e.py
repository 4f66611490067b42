"""A real multirun → `dbql dsmc` → `dbql report`: every figure, table and page is there.

2 agents × 2 seeds on gridworld, 200 episodes, a checkpoint every 50 episodes, exact and
statistical DSMC. (Both commands exist: a missing one fails these tests, it does not skip them.)
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
from pathlib import Path

import pandas as pd
import pytest
from PIL import Image

REPO = Path(__file__).resolve().parents[1]


def _dbql(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "dbql_cli.cli", *args], cwd=cwd, env=env, capture_output=True, text=True
    )


@pytest.fixture(scope="module")
def report(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("e2e")
    sweep = root / "multirun" / "2026-12-14" / "10-00-00"
    run = _dbql(
        "run", "-m", "env=gridworld", "agent=dqn,dbql", "seed=1,2", "train.episodes=200",
        "train.checkpoint_every_episodes=50", "train.progress=none", f"hydra.sweep.dir={sweep}", cwd=root,
    )  # fmt: skip
    assert run.returncode == 0, run.stderr[-2000:]
    dsmc = _dbql("dsmc", str(sweep), "--no-progress", "--eps-grp", "0.05", "--eps-return", "5", cwd=root)
    assert dsmc.returncode == 0, dsmc.stderr[-2000:]
    rep = _dbql("report", str(sweep), cwd=root)
    assert rep.returncode == 0, rep.stderr[-2000:]
    assert "4 runs, 0 skipped" in rep.stdout
    return sweep / "report"


def test_every_figure_exists_and_is_a_valid_image(report):
    pngs = sorted((report / "figures").glob("*.png"))
    # training x2 axes, DSMC return and GRP x2 axes, timers (one n per agent: no by-n figures)
    assert [p.stem for p in pngs] == sorted(
        [f"training-gridworld-{x}" for x in ("episodes", "time")]
        + [f"dsmc-{m}-gridworld-{x}" for m in ("return", "grp") for x in ("episodes", "time")]
        + ["timers-gridworld"]
    )
    for png in pngs:
        with Image.open(png) as im:
            im.verify()
        pdf = png.with_suffix(".pdf").read_bytes()
        assert pdf.startswith(b"%PDF-") and b"%%EOF" in pdf[-64:]


def test_tables_parse_and_hold_every_configuration(report):
    t = report / "tables"
    learning = pd.read_csv(t / "learning.csv")
    assert sorted(learning["agent"]) == ["dbql", "dqn"] and set(learning["seeds"]) == {2}
    dsmc = pd.read_csv(t / "dsmc.csv")
    assert sorted(dsmc["agent"]) == ["dbql", "dqn"]
    assert set(dsmc["horizon"].astype(str)) == {"100"}  # the run's step limit T, shown with every number
    assert (dsmc["method"] == "exact").all() and (dsmc["checkpoints"] == 4).all()
    assert (dsmc["optimal_grp"] > 0).all()
    assert ((dsmc["final_grp"] >= 0) & (dsmc["final_grp"] <= 1)).all()
    runs = pd.read_csv(t / "runs.csv")
    assert len(runs) == 4 and (runs["dsmc_checkpoints"] == 4).all()
    for name in ("learning", "dsmc", "timers"):
        md = (t / f"{name}.md").read_text()
        rows = [ln for ln in md.splitlines() if ln.startswith("|")]
        assert len(rows) == 2 + 2 and len({ln.count("|") for ln in rows}) == 1
        tex = (t / f"{name}.tex").read_text()
        assert "\\begin{tabular}" in tex and tex.count("\\\\") == 1 + 2


def test_report_html_references_everything(report):
    page = (report / "report.html").read_text()
    for png in (report / "figures").glob("*.png"):
        assert f'data-file="figures/{png.name}"' in page and f'href="figures/{png.stem}.pdf"' in page
    assert len(re.findall(r'<img src="data:image/png;base64,', page)) == 7
    for table in (report / "tables").iterdir():
        assert f"tables/{table.name}" in page
    assert "H = 100 decisions" in page and "dbql report " in page
