"""Run discovery, tidy frames and the skipped list (dbql_cli.report.load)."""

from __future__ import annotations

import numpy as np
import pytest
from report_fixtures import dsmc_rows, write_multirun, write_run

from dbql_cli.errors import DbqlError
from dbql_cli.report import load


def test_single_run_directory(tmp_path):
    run = write_run(tmp_path / "seed1" / "2026-12-14_10-00-00", [1.0, 2.0, 3.0])
    rs = load.load([run])
    assert len(rs.runs) == 1 and rs.skipped == []
    r = rs.runs.iloc[0]
    assert (r["env"], r["agent"], r["exploration"], r["n"], r["seed"]) == (
        "gridworld",
        "dbql",
        "egreedy",
        1,
        1,
    )
    assert r["run"] == "2026-12-14_10-00-00"
    assert r["variant"] == "dbql · egreedy · n=1"
    assert rs.episodes["return"].tolist() == [1.0, 2.0, 3.0]
    assert {"run", "env", "agent", "exploration", "n", "seed", "episode", "wall_time"} <= set(
        rs.episodes.columns
    )


def test_hydra_multirun_layout(tmp_path):
    jobs = [dict(returns=np.zeros(10), agent=a, seed=s) for a in ("dqn", "dbql") for s in (1, 2)]
    write_multirun(tmp_path / "multirun" / "2026-12-14" / "10-00-00", jobs)
    rs = load.load([tmp_path / "multirun"])
    assert len(rs.runs) == 4
    assert sorted(rs.runs["run"]) == [f"2026-12-14/10-00-00/{i}" for i in range(4)]
    assert set(rs.runs["agent"]) == {"dqn", "dbql"}
    assert rs.skipped == []  # .hydra/ is not mistaken for a run


def test_several_paths(tmp_path):
    write_run(tmp_path / "a" / "r", [1.0])
    write_run(tmp_path / "b" / "r", [2.0], seed=2)
    rs = load.load([tmp_path / "a", tmp_path / "b"])
    assert sorted(rs.runs["run"]) == ["a/r", "b/r"]


def test_broken_and_incomplete_runs_are_skipped_with_reasons(tmp_path):
    write_run(tmp_path / "good", [1.0, 2.0])
    write_run(tmp_path / "no_episodes", [1.0], episodes_csv=False)
    write_run(tmp_path / "running", [1.0], status="running")
    write_run(tmp_path / "no_summary", [1.0], status=None)
    bad = write_run(tmp_path / "bad_config", [1.0])
    (bad / "config.yaml").write_text("agent: [unclosed\n")
    noenv = write_run(tmp_path / "no_env", [1.0])
    (noenv / "config.yaml").write_text("agent: {name: dbql}\nseed: 1\n")
    garbage = write_run(tmp_path / "garbage_csv", [1.0])
    (garbage / "episodes.csv").write_text("foo,bar\n1,2\n")
    empty = write_run(tmp_path / "empty_csv", [1.0])
    (empty / "episodes.csv").write_text("")
    (tmp_path / "failed_job" / ".hydra").mkdir(parents=True)
    rs = load.load([tmp_path])
    assert rs.runs["run"].tolist() == ["good"]
    reasons = {s.path.rsplit("/", 1)[-1]: s.reason for s in rs.skipped}
    assert reasons["no_episodes"] == "no episodes.csv"
    assert "status 'running'" in reasons["running"]
    assert "no summary.json" in reasons["no_summary"]
    assert "unreadable config.yaml" in reasons["bad_config"]
    assert reasons["no_env"] == "config.yaml has no env.name"
    assert "has no column episode, return" in reasons["garbage_csv"]
    assert "unreadable episodes.csv" in reasons["empty_csv"]
    assert reasons["failed_job"] == "no config.yaml or episodes.csv"


def test_include_incomplete(tmp_path):
    write_run(tmp_path / "running", [1.0], status="running")
    rs = load.load([tmp_path], include_incomplete=True)
    assert rs.runs["status"].tolist() == ["running"]


def test_nan_rows_are_dropped_and_noted(tmp_path):
    run = write_run(tmp_path / "r", [1.0, 2.0, 3.0, 4.0])
    text = (run / "episodes.csv").read_text().splitlines()
    text[2] = "2,20,,10,0,1,0,0.9,0.0,0.02"  # no return
    text.append("5,50,nan,10,0,1,0,0.9,0.0,")  # NaN return, no wall time
    text.append("6,60,inf,10,0,1,0,0.9,0.0,0.06")
    (run / "episodes.csv").write_text("\n".join(text) + "\n")
    rs = load.load([tmp_path])
    assert rs.episodes["episode"].tolist() == [1, 3, 4]
    assert any("ignored 3 episodes.csv row(s)" in n for n in rs.notes)


def test_all_nan_run_is_skipped(tmp_path):
    run = write_run(tmp_path / "r", [1.0])
    (run / "episodes.csv").write_text("episode,return,wall_time\n1,,0.1\n2,nan,0.2\n")
    rs = load.load([tmp_path])
    assert rs.empty and rs.skipped[0].reason == "episodes.csv has no complete episode rows"


def test_a_header_only_episodes_csv_is_skipped(tmp_path):
    """A run killed before its first episode: the header alone (every column text-typed)."""
    run = write_run(tmp_path / "r", [1.0])
    header = (run / "episodes.csv").read_text().splitlines()[0]
    (run / "episodes.csv").write_text(header + "\n")
    write_run(tmp_path / "ok", [1.0, 2.0], seed=2)
    rs = load.load([tmp_path])
    assert [s.reason for s in rs.skipped] == ["episodes.csv has no complete episode rows"]
    assert sorted(rs.episodes["seed"].unique()) == [2]


def test_missing_dsmc_is_a_note_not_a_skip(tmp_path):
    write_run(tmp_path / "r", [1.0])
    rs = load.load([tmp_path])
    assert len(rs.runs) == 1 and rs.dsmc.empty
    assert any("no dsmc.csv" in n for n in rs.notes)


def test_dsmc_frame(tmp_path):
    rows = dsmc_rows([100, 200], [0.5, 0.6], [40.0, 50.0], optimal=(0.9, 80.0), horizon="inf")
    write_run(tmp_path / "r", [1.0], dsmc=rows)
    rs = load.load([tmp_path])
    # the optimal row has no checkpoint or episode and is kept
    assert rs.dsmc["method"].tolist() == ["optimal", "exact", "exact"]
    assert set(rs.dsmc["horizon"]) == {"inf"}
    assert rs.runs["dsmc_checkpoints"][0] == 2
    assert rs.notes == []


def test_cache_rate_without_lookups_is_not_zero(tmp_path):
    write_run(
        tmp_path / "a",
        [1.0],
        timers={"means": {"episode": 0.1}, "cache": {"hits": 0, "misses": 0, "hit_rate": 0.0}},
    )
    write_run(
        tmp_path / "b",
        [1.0],
        seed=2,
        timers={"means": {}, "cache": {"hits": 3, "misses": 1, "hit_rate": 0.75}},
    )
    rates = load.load([tmp_path]).runs["cache_hit_rate"].tolist()
    assert np.isnan(rates[0]) and rates[1] == 0.75


def test_broken_dsmc_is_ignored_with_a_note(tmp_path):
    run = write_run(tmp_path / "r", [1.0])
    (run / "dsmc.csv").write_text("checkpoint,episode\nx,1\n")
    rs = load.load([tmp_path])
    assert len(rs.runs) == 1 and rs.dsmc.empty
    assert any("dsmc.csv ignored" in n for n in rs.notes)


def test_where_filters(tmp_path):
    for env in ("cdrive", "racetrack"):
        for n in (1, 2, 3):
            write_run(tmp_path / f"{env}{n}", [1.0], env=env, n=n, extra_config={"agent.lr": 0.005 * n})
    assert len(load.load([tmp_path], [load.Filter.parse("env=cdrive")]).runs) == 3
    rs = load.load([tmp_path], [load.Filter.parse("env=cdrive"), load.Filter.parse("n=1,3")])
    assert sorted(rs.runs["n"]) == [1, 3] and rs.excluded == 4
    assert len(load.load([tmp_path], [load.Filter.parse("n!=1")]).runs) == 4
    assert len(load.load([tmp_path], [load.Filter.parse("agent.lr=0.01")]).runs) == 2
    assert load.load([tmp_path], [load.Filter.parse("nope=1")]).empty
    with pytest.raises(DbqlError):
        load.Filter.parse("env")


def test_runs_that_share_a_seed_and_differ_in_a_setting_are_two_configurations(tmp_path):
    write_run(tmp_path / "lr" / "a", [1.0], extra_config={"agent.lr": 0.001})
    write_run(tmp_path / "lr" / "b", [1.0], extra_config={"agent.lr": 0.01})
    want = ["dbql · egreedy · n=1 · agent.lr=0.001", "dbql · egreedy · n=1 · agent.lr=0.01"]
    for group_by in ([], ["agent.lr"]):  # told apart by themselves, as --group-by would
        rs = load.load([tmp_path / "lr"], group_by=group_by)
        assert sorted(rs.runs["variant"]) == want and not any("share a seed" in n for n in rs.notes)
        assert sorted(rs.episodes["variant"].unique()) == want
    other = tmp_path / "presets"  # another preset's runs differ in every budget: named by the preset
    for name, preset in (("p", "thesis_nstep_episodes"), ("q", "thesis_nstep_timeout")):
        budget = {
            "train.episodes": 10 if name == "p" else None,
            "train.seconds": None if name == "p" else 7.0,
        }
        write_run(other / name, [1.0], extra_config={"experiment.name": preset, **budget})
    assert sorted(load.load([other]).runs["variant"]) == [
        "dbql · egreedy · n=1 · experiment.name=thesis_nstep_episodes",
        "dbql · egreedy · n=1 · experiment.name=thesis_nstep_timeout",
    ]
    resumed = tmp_path / "resumed"  # a grid's resumed jobs: one configuration, not two
    for seed, separate, resume in ((1, False, False), (2, False, True), (1, True, False), (2, True, False)):
        write_run(resumed / f"{seed}{separate}", [1.0], seed=seed, extra_config={
            "exploration.separate_values": separate, "train.resume": resume, "train.progress": "log" if resume else "bar",
        })  # fmt: skip
    assert sorted(load.load([resumed]).runs["variant"]) == [
        f"dbql · egreedy · n=1 · exploration.separate_values={v}" for v in (False, False, True, True)
    ]
    write_run(tmp_path / "lr" / "c", [1.0], extra_config={"agent.lr": 0.01})  # a repeat of b
    rs = load.load([tmp_path / "lr"])
    assert sorted(rs.runs["variant"]) == [want[0], want[1], want[1]]
    assert any("share a seed" in n and "every setting" in n for n in rs.notes)


def test_report_directories_are_not_searched(tmp_path):
    write_run(tmp_path / "r", [1.0])
    rep = tmp_path / "report"
    rep.mkdir()
    (rep / load.REPORT_MARKER).write_text("")
    write_run(rep / "copy", [1.0])  # would be found if the report dir were searched
    assert len(load.load([tmp_path]).runs) == 1


def test_time_budget_marks_timeout_runs(tmp_path):
    write_run(tmp_path / "r", [1.0], extra_config={"train.seconds": 283})
    write_run(tmp_path / "s", [1.0], seed=2)
    runs = load.load([tmp_path]).runs.set_index("seed")
    assert bool(runs.loc[1, "timeout"]) and runs.loc[1, "time_budget"] == 283
    assert not bool(runs.loc[2, "timeout"])


def test_paths_that_do_not_exist(tmp_path):
    with pytest.raises(DbqlError, match="no such file"):
        load.load([tmp_path / "nope"])
    f = tmp_path / "file.txt"
    f.write_text("x")
    with pytest.raises(DbqlError, match="not a directory"):
        load.load([f])
