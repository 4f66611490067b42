"""``dbql run ... dsmc.every_checkpoint=true``: each checkpoint is evaluated during
training; a later ``dbql dsmc`` finds nothing new; DSMC time is not training time."""

from __future__ import annotations

import pandas as pd
import pytest

from dbql_cli.cli import main


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def test_every_checkpoint_is_evaluated_during_training(tmp_path, capsys):
    args = ["env=gridworld", "agent=dbql", "train.episodes=60", "train.checkpoint_every_episodes=20"]
    assert (
        main(["run", *args, "train.progress=none", "dsmc.every_checkpoint=true", "dsmc.horizons=[20]"]) == 0
    )
    (run_dir,) = tmp_path.glob("outputs/runs/*/*/*/*")
    rows = pd.read_csv(run_dir / "dsmc.csv")
    evaluated = rows[~rows.method.isin(["optimal", "random"])]
    assert sorted(evaluated.checkpoint.unique()) == [f"ckpt_{e:07d}.pt" for e in (20, 40, 60)]
    assert set(evaluated.method) == {"exact", "smc"} and set(evaluated.horizon.astype(str)) == {"20"}
    assert (rows.method == "optimal").sum() == 1 and (rows.method == "random").sum() == 1
    # Exact and statistical agree within ε on every checkpoint.
    for _, group in evaluated.groupby("checkpoint"):
        grp = group.set_index("method").grp
        assert abs(grp["exact"] - grp["smc"]) <= 0.01
    # A checkpoint's wall time is that of its episode (episodes.csv rounds to ms).
    episodes = pd.read_csv(run_dir / "episodes.csv").set_index("episode")
    for _, row in evaluated.iterrows():
        assert row.wall_time == pytest.approx(episodes.wall_time[row.episode], abs=1e-3)
    before = (run_dir / "dsmc.csv").read_text()
    capsys.readouterr()
    assert main(["dsmc", str(run_dir), "--horizon", "20", "--no-progress"]) == 0
    assert (run_dir / "dsmc.csv").read_text() == before  # nothing new to evaluate


def test_invalid_dsmc_option_fails_before_training(tmp_path, capsys):
    assert main(["run", "env=gridworld", "dsmc.method=exakt"]) != 0
    err = capsys.readouterr().err
    assert "dsmc.method='exakt'" in err and "exact, smc, both" in err
    assert not list(tmp_path.glob("outputs/runs/*/*/*/*/episodes.csv"))
