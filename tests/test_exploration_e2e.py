"""Every exploration technique end to end (issue 8): one multirun on gridworld over all of
``conf/exploration/`` → ``dbql dsmc`` → ``dbql report``."""

from __future__ import annotations

import pandas as pd
import yaml

from dbql_cli.cli import main
from dbql_cli.paths import CONF_DIR

TECHNIQUES = ("egreedy", "noisynet", "icm", "rnd", "goexplore_icm", "goexplore_rnd")


def test_every_technique_runs_through_run_dsmc_and_report(tmp_path, monkeypatch, capsys):
    """The commands in this process (the `dbql` process is tested by test_cli_exit.py and
    test_launchers.py); dsmc with -j 1, since in a process that has loaded torch its
    workers would be spawned. The report's tables and page, without figures: every
    technique's curves, legend and colour are drawn by test_report_palette.py."""
    assert sorted(p.stem for p in (CONF_DIR / "exploration").glob("*.yaml")) == sorted(TECHNIQUES)
    monkeypatch.chdir(tmp_path)
    sweep = tmp_path / "multirun"
    assert main([
        "run", "-m", "env=gridworld", "agent=dbql", f"exploration={','.join(TECHNIQUES)}",
        "train.episodes=30", "train.checkpoint_every_episodes=15",
        "train.progress=none", f"hydra.sweep.dir={sweep}",
    ]) == 0  # fmt: skip
    assert main(["dsmc", str(sweep), "--method", "exact", "--no-progress", "-j", "1"]) == 0
    capsys.readouterr()
    assert main(["report", str(sweep), "--figures", "none"]) == 0
    assert f"{len(TECHNIQUES)} runs, 0 skipped" in capsys.readouterr().out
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
