"""`dbql run` on bad input: each error is one line naming what is allowed (exit code 2)."""

from __future__ import annotations

import pytest

from dbql_cli.cli import main
from dbql_cli.sweeps import plan


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def error_of(capsys, *args: str) -> str:
    code = main(["run", *args])
    err = capsys.readouterr().err.strip()
    assert code == 2, err
    assert len(err.splitlines()) == 1, err
    assert err.startswith("dbql: error: ")
    return err


@pytest.mark.parametrize(
    ("args", "expected"),
    [
        (["agent=dbql_dpp"], "unknown agent 'dbql_dpp'; allowed: dbql, dbql_dp, dbql_m, dbql_s, ddqn, dqn"),
        (["exploration=foo"], "unknown exploration 'foo'; allowed: egreedy"),
        (["env=nope"], "unknown env 'nope'; allowed: blocksworld, cdrive, cdrive2"),
        (["hydra/launcher=nope"], "unknown hydra/launcher 'nope'; allowed: basic, joblib"),
        (["n=0"], "invalid value n=0; allowed: an integer >= 1"),
        (["n=x"], "invalid value n='x'; allowed: an integer >= 1"),
        (["seed=-1"], "invalid value seed=-1; allowed: an integer >= 0"),
        (["agent.lr=-1"], "invalid value agent.lr=-1.0; allowed: a number > 0"),
        (["agent=dqn", "agent.tau=0"], "invalid value agent.tau=0.0; allowed: a number in (0, 1]"),
        (["agent.batch_size=2.5"], "invalid value agent.batch_size=2.5; allowed: an integer >= 1"),
        (["agent.hidden=[64,0]"], "invalid value agent.hidden=[64, 0]; allowed: an integer >= 1"),
        (["train.episodes=abc"], "invalid value train.episodes='abc'; allowed: an integer >= 1"),
        (["train.episodes=0"], "invalid value train.episodes=0; allowed: an integer >= 1"),
        (["train.objective=best"], "allowed: sma100_return, sma100_goal, mean_return"),
        (["train.progress=loud"], "allowed: auto, bar, log, none"),
        (["exploration.decay=1.5"], "invalid value exploration.decay=1.5; allowed: a number in [0, 1]"),
        (
            ["train.episodes=null"],
            "no budget: set at least one of train.episodes, train.steps, train.seconds",
        ),
        (
            ["train.episodez=3"],
            "unknown config key 'train.episodez'; keys of train: backprop, checkpoint_every_episodes",
        ),
        (["agent.momentum=3"], "unknown config key 'agent.momentum'; keys of agent=dbql: batch_size"),
        (  # the keys of the chosen technique, not of all of them (noisynet has no ε decay)
            ["exploration=noisynet", "exploration.decay=0.9"],
            "unknown config key 'exploration.decay'; keys of exploration=noisynet: name, resample, sigma0",
        ),
        (["agent=dbql", "n=2"], "invalid value n=2 for agent=dbql; allowed: 1 (use agent=dbql_dp"),
        (["agent=dqn", "n=3"], "invalid value n=3 for agent=dqn; allowed: 1"),
        (["agent.lr=[1"], "cannot parse the command line"),
    ],
)
def test_bad_config_is_one_line(capsys, args, expected):
    assert expected in error_of(capsys, *args)


def test_a_key_added_with_plus_plus_is_checked_like_any_other(capsys, tmp_path):
    """``++key=…`` force-adds a key to a structured section, which OmegaConf keeps as a
    plain attribute: a typo must still fail, in a single run and in every job of a sweep."""
    assert "unknown config key 'exploration.bogus'; keys of exploration=egreedy: decay" in error_of(
        capsys, "++exploration.bogus=1"
    )
    assert "unknown config key 'train.episodez'; keys of train: backprop" in error_of(
        capsys, "++train.episodez=3"
    )
    err = error_of(capsys, "-m", "exploration=icm,rnd", "++exploration.bogus=1")
    assert "unknown config key 'exploration.bogus'; keys of exploration=icm: beta" in err
    assert not (tmp_path / "multirun").exists() and not (tmp_path / "outputs").exists()


def test_a_key_of_a_swept_groups_options_is_given_with_plus_plus(capsys):
    """Hydra composes a multirun's base config without its swept groups (hydra#2888), so a
    key that only the swept options have is unknown there: the error says to use ``++``."""
    sweep = ["-m", "+experiment=thesis_exploration", "+experiment/cell=dbql_icm,dbql_rnd", "seed=1"]
    err = error_of(capsys, *sweep, "exploration.separate_values=true")
    assert err.endswith(
        "experiment/cell is swept: give a key of its options as ++exploration.separate_values=VALUE"
    )
    assert "is swept" not in error_of(capsys, "-m", "seed=1,2", "exploration.bogus=1")  # no group swept
    jobs = plan([*sweep[1:], "++exploration.separate_values=true"], multirun=True).jobs
    assert [(j.config.exploration.name, j.config.exploration.separate_values) for j in jobs] == [
        ("icm", True),
        ("rnd", True),
    ] * 3  # elevators, firewire, blocksworld


def test_resume_needs_a_run_directory(capsys, tmp_path):
    assert "no such directory" in error_of(capsys, "--resume", str(tmp_path / "missing"))
    (tmp_path / "empty").mkdir()
    assert "not a run directory (it needs config.yaml and episodes.csv)" in error_of(
        capsys, "--resume", str(tmp_path / "empty")
    )
    assert "--resume needs a run directory" in error_of(capsys, "--resume")
    assert "--resume needs a run directory" in error_of(capsys, "--resume", "seed=2")


def test_resume_of_a_run_without_hydra_overrides(capsys, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.yaml").write_text("seed: 1\n")
    (run / "episodes.csv").write_text("episode\n")
    assert ".hydra/overrides.yaml is missing" in error_of(capsys, "--resume", str(run))


def test_bad_input_leaves_no_run_directory(capsys, tmp_path):
    error_of(capsys, "n=0")
    error_of(capsys, "agent.lr=-1")
    assert not (tmp_path / "outputs").exists()
