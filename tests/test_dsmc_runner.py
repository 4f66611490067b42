"""`dbql dsmc` over run directories: discovery, incrementality, parallelism, bad input."""

from __future__ import annotations

import contextlib
import os
import subprocess
import sys
from pathlib import Path

import pytest
from test_dsmc_fixtures import env_and_model, make_run, random_checkpoint, read_csv, training_checkpoints

from dbql_cli.cli import main
from dbql_cli.dsmc.runner import DsmcOptions, evaluate_checkpoint, parse_horizon, run_dsmc
from dbql_cli.errors import DbqlError

REPO = Path(__file__).resolve().parents[1]
FAST = ["--eps-grp", "0.05", "--eps-return", "5"]  # 1,063 runs: these tests check plumbing


def _dbql(*args: str, cwd: Path) -> subprocess.CompletedProcess:
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    return subprocess.run(
        [sys.executable, "-m", "dbql_cli.cli", *args], cwd=cwd, env=env, capture_output=True, text=True
    )


@pytest.fixture(scope="module")
def multirun(tmp_path_factory) -> Path:
    """Six real `dbql run` jobs (2 agents × 3 seeds, 3 checkpoints each) of one sweep."""
    root = tmp_path_factory.mktemp("multirun")
    with contextlib.chdir(root):
        assert main([
            "run", "-m", "env=cdrive2", "agent=dbql,dqn", "seed=1,2,3", "train.episodes=60",
            "train.checkpoint_every_episodes=20", "train.progress=none", f"hydra.sweep.dir={root / 'sweep'}",
        ]) == 0  # fmt: skip
    return root / "sweep"


def test_multirun_is_evaluated_completely_then_nothing_new(multirun, capsys):
    # A `dbql dsmc` process with two (forked) workers; then, in this process, nothing is new.
    out = _dbql("dsmc", str(multirun), *FAST, "--jobs", "2", cwd=multirun)
    assert out.returncode == 0, out.stderr
    runs = sorted(p.parent for p in multirun.glob("*/episodes.csv"))
    assert len(runs) == 6
    for run in runs:
        rows = read_csv(run / "dsmc.csv")
        ckpts = sorted(p.name for p in (run / "checkpoints").glob("ckpt_*.pt"))
        assert len(ckpts) == 3
        got = {(r["checkpoint"], r["method"], r["horizon"]) for r in rows}
        want = {(c, m, h) for c in ckpts for m in ("exact", "smc") for h in ("100", "inf")}
        refs = {("", m, h) for m in ("optimal", "random") for h in ("100", "inf")}
        assert got == want | refs
        for r in rows:
            assert r["episode"] and r["global_step"] if r["method"] not in ("optimal", "random") else True
        exact = {(r["checkpoint"], r["horizon"]): r for r in rows if r["method"] == "exact"}
        for r in rows:
            if r["method"] == "smc":
                e = exact[(r["checkpoint"], r["horizon"])]
                assert abs(float(r["grp"]) - float(e["grp"])) <= 0.05
                assert abs(float(r["return"]) - float(e["return"])) <= 5
                assert int(r["n_runs"]) == 1_063
    before = {run: (run / "dsmc.csv").read_bytes() for run in runs}
    capsys.readouterr()
    assert main(["dsmc", str(multirun), *FAST, "--no-progress"]) == 0
    assert "0 checkpoint(s) evaluated, 18 already done, 0 failed; 0 row(s)" in capsys.readouterr().out
    assert {run: (run / "dsmc.csv").read_bytes() for run in runs} == before


def test_a_path_without_runs_is_a_one_line_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["dsmc", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert err.startswith("dbql: error: no runs under") and err.count("\n") == 1
    assert main(["dsmc", str(tmp_path / "nope")]) == 2
    assert "does not exist" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["dsmc", str(tmp_path), "--horizon", "soon"])


def test_bad_checkpoints_are_reported_skipped_and_the_others_evaluated(tmp_path, capsys):
    good = [
        random_checkpoint("cdrive2", "q", seed=0, episode=10),
        random_checkpoint("cdrive2", "q", seed=1, episode=30),
    ]
    run = make_run(tmp_path / "run", "cdrive2", good)
    (run / "checkpoints" / "ckpt_0000020.pt").write_bytes(b"not a checkpoint")
    foreign = random_checkpoint("cdrive2", "q", seed=2, episode=40)
    foreign["env"] = {**foreign["env"], "name": "gone", "file": "/nonexistent/gone.jani", "url": None}
    from dbql_cli.nn.checkpoint import save_checkpoint

    save_checkpoint(run / "checkpoints" / "ckpt_0000040.pt", foreign)
    code = main(["dsmc", str(run), "--method", "exact", "--no-progress", "-j", "1"])
    err = capsys.readouterr().err
    assert code == 1  # something failed
    assert "ckpt_0000020.pt: cannot load checkpoint" in err
    assert "ckpt_0000040.pt: cannot rebuild env 'gone'" in err and "does not exist" in err
    rows = read_csv(run / "dsmc.csv")
    assert {r["checkpoint"] for r in rows} == {"", "ckpt_0000010.pt", "ckpt_0000030.pt"}
    # Fixed and re-run: only the missing checkpoint is evaluated, nothing is lost.
    save_checkpoint(run / "checkpoints" / "ckpt_0000020.pt", random_checkpoint("cdrive2", episode=20))
    (run / "checkpoints" / "ckpt_0000040.pt").unlink()
    summary = run_dsmc([run], DsmcOptions(jobs=1, method="exact"), progress=False)
    assert summary.ok and summary.evaluated == 1 and summary.skipped == 2
    assert {r["checkpoint"] for r in read_csv(run / "dsmc.csv")} == {
        "",
        *(f"ckpt_00000{e}.pt" for e in (10, 20, 30)),
    }


def test_a_run_whose_env_cannot_be_rebuilt(tmp_path):
    run = make_run(tmp_path / "run", "cdrive2", [random_checkpoint("cdrive2", episode=1)])
    text = (run / "config.yaml").read_text().replace("file: cdrive.2.jani", "file: /nonexistent/x.jani")
    (run / "config.yaml").write_text(text)
    other = make_run(tmp_path / "other", "cdrive2", [random_checkpoint("cdrive2", episode=1)])
    summary = run_dsmc([tmp_path], DsmcOptions(jobs=1, method="exact"), progress=False)
    assert not summary.ok and summary.evaluated == 2  # the checkpoint carries its own env
    assert any("optimal reference" in f and "cannot rebuild env" in f for f in summary.failures)
    (run / "config.yaml").write_text("env: [unclosed")
    summary = run_dsmc([run, other], DsmcOptions(jobs=1, method="exact", force=True), progress=False)
    assert summary.failures and "config.yaml" in summary.failures[0] and summary.evaluated == 1


def test_earlier_rows_are_never_lost(tmp_path):
    run = make_run(tmp_path / "run", "cdrive2", [random_checkpoint("cdrive2", episode=5)])
    # A row of a checkpoint deleted since, with a column a newer dbql might write.
    (run / "dsmc.csv").write_text(
        "checkpoint,episode,method,horizon,grp,note\nckpt_0000001.pt,1,exact,100,0.5,keep me\n"
    )
    run_dsmc([run], DsmcOptions(jobs=1, method="exact", horizons=[100]), progress=False)
    rows = read_csv(run / "dsmc.csv")
    old = [r for r in rows if r["checkpoint"] == "ckpt_0000001.pt"]
    assert len(old) == 1 and old[0]["note"] == "keep me" and old[0]["grp"] == "0.5"
    first = next(r for r in rows if r["checkpoint"] == "ckpt_0000005.pt")
    # --force replaces exactly the recomputed rows.
    run_dsmc([run], DsmcOptions(jobs=1, method="exact", horizons=[100], force=True), progress=False)
    rows = read_csv(run / "dsmc.csv")
    assert [r["checkpoint"] for r in rows].count("ckpt_0000005.pt") == 1 and len(
        rows
    ) == 4  # + optimal, random
    assert next(r for r in rows if r["checkpoint"] == "ckpt_0000005.pt")["grp"] == first["grp"]
    # An unreadable dsmc.csv is reported and left exactly as it is.
    (run / "dsmc.csv").write_bytes(b"\xff\xfe\x00garbage")
    summary = run_dsmc([run], DsmcOptions(jobs=1, method="exact", horizons=[100]), progress=False)
    assert not summary.ok and "not touching it" in summary.failures[0]
    assert (run / "dsmc.csv").read_bytes() == b"\xff\xfe\x00garbage"


def test_evaluate_checkpoint_for_the_training_hook(tmp_path):
    ckpts = training_checkpoints("cdrive2", 0)[:2]
    dsmc = {
        "every_checkpoint": True,
        "method": "both",
        "horizons": [10, "inf"],
        "eps_grp": 0.05,
        "eps_return": 5,
    }
    run = make_run(tmp_path / "run", "cdrive2", ckpts, dsmc=dsmc)
    path = run / "checkpoints" / f"ckpt_{ckpts[1]['episode']:07d}.pt"
    rows = evaluate_checkpoint(run, path, model=env_and_model("cdrive2")[1])
    assert {(r["method"], r["horizon"]) for r in rows} == {
        (m, h) for m in ("exact", "smc") for h in ("10", "inf")
    }
    assert all(r["checkpoint"] == path.name for r in rows)
    assert evaluate_checkpoint(run, path) == []  # already done
    csv_rows = read_csv(run / "dsmc.csv")
    assert {r["checkpoint"] for r in csv_rows} == {"", path.name}  # only that checkpoint, plus the reference
    with pytest.raises(DbqlError, match="does not exist"):
        evaluate_checkpoint(run, run / "checkpoints" / "ckpt_9999999.pt")
    with pytest.raises(DbqlError, match="invalid dsmc method"):
        evaluate_checkpoint(run, path, {"method": "guess"})


def test_sequential_and_horizon_options_through_the_cli(tmp_path, capsys):
    run = make_run(tmp_path / "run", "cdrive2", [random_checkpoint("cdrive2", "q", seed=0, episode=1)])
    code = main(["dsmc", str(run), "--method", "smc", "--sequential", "--horizon", "5,20", "--horizon", "inf",
                 "--eps-return", "none", "--no-progress", "-j", "1"])  # fmt: skip
    assert code == 0, capsys.readouterr().err
    rows = [r for r in read_csv(run / "dsmc.csv") if r["method"] == "smc"]
    assert sorted(r["horizon"] for r in rows) == ["20", "5", "inf"]
    assert all(int(r["n_runs"]) <= 22_165 and r["eps_return"] == "" for r in rows)
    assert parse_horizon("inf") is None and parse_horizon(" 7 ") == 7
    with pytest.raises(DbqlError):
        parse_horizon(0)


def test_defaults_come_from_each_runs_dsmc_section_and_flags_override_them(tmp_path, capsys):
    ckpt = [random_checkpoint("cdrive2", "q", seed=0, episode=1)]
    # Two runs with their own options: one exact only at horizon 7; one SMC at horizon 9.
    a = make_run(
        tmp_path / "a", "cdrive2", ckpt, dsmc={"method": "exact", "horizons": [7], "every_checkpoint": False}
    )
    b = make_run(
        tmp_path / "b", "cdrive2", ckpt,
        dsmc={"method": "smc", "horizons": [9], "eps_grp": 0.1, "eps_return": None, "seed": 3},
    )  # fmt: skip
    assert main(["dsmc", str(tmp_path), "--no-progress", "-j", "1"]) == 0, capsys.readouterr().err
    rows_a = [r for r in read_csv(a / "dsmc.csv") if r["method"] not in ("optimal", "random")]
    rows_b = [r for r in read_csv(b / "dsmc.csv") if r["method"] not in ("optimal", "random")]
    assert [(r["method"], r["horizon"]) for r in rows_a] == [("exact", "7")]
    assert [(r["method"], r["horizon"], r["eps"], r["eps_return"]) for r in rows_b] == [
        ("smc", "9", "0.1", "")
    ]
    assert int(rows_b[0]["n_runs"]) == 185  # ⌈ln(2/0.05) / (2·0.1²)⌉: the run's ε, not the default 0.01
    # A flag overrides the run's section (here: its horizons), the rest still comes from it.
    assert main(["dsmc", str(a), "--horizon", "5", "--no-progress", "-j", "1"]) == 0
    assert sorted(
        (r["method"], r["horizon"])
        for r in read_csv(a / "dsmc.csv")
        if r["method"] not in ("optimal", "random")
    ) == [
        ("exact", "5"),
        ("exact", "7"),
    ]
    # A run without a dsmc section: the built-in defaults (both methods, T and inf).
    c = make_run(tmp_path / "c", "cdrive2", ckpt)
    assert main(["dsmc", str(c), *FAST, "--no-progress", "-j", "1"]) == 0
    assert {r["method"] for r in read_csv(c / "dsmc.csv")} == {"exact", "smc", "optimal", "random"}


def test_an_invalid_dsmc_section_fails_that_run_only(tmp_path, capsys):
    ckpt = [random_checkpoint("cdrive2", "q", seed=0, episode=1)]
    make_run(tmp_path / "bad", "cdrive2", ckpt, dsmc={"method": "guess"})
    good = make_run(tmp_path / "good", "cdrive2", ckpt, dsmc={"method": "exact", "horizons": [3]})
    assert main(["dsmc", str(tmp_path), "--no-progress", "-j", "1"]) == 1
    err = capsys.readouterr().err
    assert "bad/config.yaml dsmc section: invalid dsmc method 'guess'" in err
    assert {r["horizon"] for r in read_csv(good / "dsmc.csv") if r["method"] == "exact"} == {"3"}
