"""The thesis presets (conf/experiment/): their grids, budgets and scale knob; a preset
naming an agent or technique that does not exist yet; tiny end-to-end runs (run → dsmc →
report); resuming a whole multirun after a SIGKILL; the tuning study and its preset."""

from __future__ import annotations

import functools
import itertools
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pandas as pd
import pytest
import yaml

from dbql_cli import sweeps
from dbql_cli.cli import main
from dbql_cli.errors import DbqlError
from dbql_cli.paths import CONF_DIR
from dbql_cli.train import COLUMNS

REPO = Path(__file__).resolve().parents[1]
DBQL = [sys.executable, "-m", "dbql_cli.cli"]
REPRODUCIBLE = [c for c in COLUMNS if c != "wall_time"]

EXPLORATION_ENVS = ["elevators", "firewire", "blocksworld"]
# (cell name's agent part, exploration); dqn is the thesis's unmasked DQN, dqn_masked our extra cell
EXPLORATION_CELLS = [("dqn", "egreedy"), ("dqn_masked", "egreedy")] + [
    ("dbql", e) for e in ("egreedy", "noisynet", "icm", "rnd", "goexplore_icm", "goexplore_rnd")
]
NSTEP_CELLS = list(itertools.product(["cdrive", "racetrack"], ["dbql_dp", "dbql_m"], [1, 2, 3], [1, 2, 3]))


@pytest.fixture(autouse=True)
def _in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)


def exists(group: str, name: str) -> bool:
    return (CONF_DIR / group / f"{name}.yaml").is_file()


@functools.cache
def composed(*overrides: str) -> sweeps.Plan:
    """A preset's plan with every job composed, once per module (composing the 72 jobs of
    thesis_exploration takes seconds; several tests read the same plans)."""
    return sweeps.plan(list(overrides))


def cells(plan: sweeps.Plan) -> list[tuple]:
    return [job.cell for job in plan.jobs]


def overrides_of(job: list[str]) -> dict[str, str]:
    return dict(o.lstrip("+").split("=", 1) for o in job)


# -- grids -------------------------------------------------------------------------------------


def test_exploration_grid_is_the_thesis_cells_times_seeds():
    plan = sweeps.plan(["+experiment=thesis_exploration"], compose=False)
    assert plan.multirun and plan.is_grid and len(plan.job_overrides) == 3 * 8 * 3 == 72
    got = {(o["env"], o["experiment/cell"], int(o["seed"])) for o in map(overrides_of, plan.job_overrides)}
    want = {
        (env, f"{a}_{e}", seed)
        for env in EXPLORATION_ENVS
        for a, e in EXPLORATION_CELLS
        for seed in (1, 2, 3)
    }
    assert got == want
    # The cells that exist today, composed: DQN only with ε-greedy, 100,000 episodes, PET 1,000.
    present = [f"{a}_{e}" for a, e in EXPLORATION_CELLS if exists("exploration", e)]
    if len(present) == len(EXPLORATION_CELLS):  # all of them: the preset's own grid
        plan = composed("+experiment=thesis_exploration")
    else:
        plan = composed("+experiment=thesis_exploration", f"+experiment/cell={','.join(present)}")
    want_cells = [
        (env, a.removesuffix("_masked"), e, 1, seed)
        for env in EXPLORATION_ENVS
        for a, e in EXPLORATION_CELLS
        if f"{a}_{e}" in present
        for seed in (1, 2, 3)
    ]
    assert cells(plan) == want_cells
    # the thesis's DQN is MoGym's: unmasked; the masked DQN is the extra cell beside it
    masks = {
        (dict(o.split("=", 1) for o in job.overrides)["+experiment/cell"], job.config.agent.mask)
        for job in plan.jobs
        if job.cell[1] == "dqn"
    }
    assert masks == {("dqn_egreedy", False), ("dqn_masked_egreedy", True)}
    train = plan.jobs[0].config.train
    assert (train.episodes, train.checkpoint_every_episodes, train.seconds) == (100_000, 1000, None)


def test_nstep_grids_and_budgets():
    for name in ("thesis_nstep_episodes", "thesis_nstep_timeout"):
        plan = sweeps.plan([f"+experiment={name}"], compose=False)
        assert len(plan.job_overrides) == 36
    agents = [a for a in ("dbql_dp", "dbql_m") if exists("agent", a)]
    if len(agents) == 2:  # both: the preset's own grid
        episodes = composed("+experiment=thesis_nstep_episodes")
    else:
        episodes = composed("+experiment=thesis_nstep_episodes", f"agent={','.join(agents)}")
    assert sorted(cells(episodes)) == sorted(
        (env, agent, "egreedy", n, seed) for env, agent, n, seed in NSTEP_CELLS if agent in agents
    )
    t = episodes.jobs[0].config.train
    assert (t.episodes, t.checkpoint_every_episodes, t.seconds) == (10_000, 500, None)
    timeout = sweeps.plan(
        ["+experiment=thesis_nstep_timeout", f"agent={','.join(agents)}", "experiment.scale=0.1"]
    )
    assert sorted(cells(timeout)) == sorted(cells(episodes))
    budgets = {
        job.cell[0]: (
            job.config.train.episodes,
            job.config.train.seconds,
            job.config.train.checkpoint_every_seconds,
        )
        for job in timeout.jobs
    }
    # Thesis l. 753 / Fig. 6.4: 283 s / 1404 s, a policy every 11 s / 56 s; here × 0.1.
    assert budgets["cdrive"] == (None, pytest.approx(28.3), pytest.approx(1.1))
    assert budgets["racetrack"] == (None, pytest.approx(140.4), pytest.approx(5.6))


def test_scale_shrinks_budgets_proportionally_and_is_validated(capsys):
    plan = sweeps.plan(
        ["+experiment=thesis_exploration", "+experiment/cell=dqn_egreedy", "experiment.scale=0.05"]
    )
    assert {(j.config.train.episodes, j.config.train.checkpoint_every_episodes) for j in plan.jobs} == {
        (5000, 50)
    }
    assert (
        sweeps.plan(["+experiment=thesis_tuning", "experiment.scale=0.05"]).jobs[0].config.train.steps == 5000
    )
    for bad in ("0", "-1", "abc"):
        code = main(
            [
                "run",
                "--dry-run",
                "+experiment=thesis_nstep_episodes",
                "agent=dbql_dp",
                f"experiment.scale={bad}",
            ]
        )
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1
        assert "invalid value experiment.scale=" in err and "allowed: a number > 0" in err


def test_a_preset_naming_a_missing_agent_or_technique_fails_in_one_line_before_any_job(capsys):
    missing = [("agent", "dbql_m")] if not exists("agent", "dbql_m") else []
    missing += [("exploration", e) for _, e in EXPLORATION_CELLS if not exists("exploration", e)]
    for preset, group in (("thesis_nstep_episodes", "agent"), ("thesis_exploration", "exploration")):
        names = [name for g, name in missing if g == group]
        if not names:  # everything exists (merged): the whole grid composes
            assert len(composed(f"+experiment={preset}").jobs) in (36, 72)
            continue
        code = main(["run", "-m", f"+experiment={preset}", "experiment.scale=0.001"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and len(err.splitlines()) == 1, err
        assert err.startswith(f"dbql: error: +experiment={preset}: unknown {group} '{names[0]}'; allowed:")
        assert not Path("outputs").exists()  # failed before the first job
    # Named on the command line, too.
    with pytest.raises(DbqlError, match="unknown exploration 'no_such_technique'"):
        sweeps.plan(["+experiment=thesis_exploration", "exploration=no_such_technique"])


def test_dry_run_lists_every_job(capsys):
    assert (
        main(
            [
                "run",
                "--dry-run",
                "+experiment=thesis_nstep_episodes",
                "agent=dbql_dp",
                "experiment.scale=0.05",
            ]
        )
        == 0
    )
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("dbql run: 18 job(s) in outputs/multirun/thesis_nstep_episodes/")
    assert out[2] == "0  cdrive  dbql_dp  egreedy  1  1  500 episodes  env=cdrive agent=dbql_dp n=1 seed=1"
    assert main(["run", "--dry-run", "+experiment=thesis_tuning"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith("dbql run: an Optuna search, 20 trials in outputs/multirun/thesis_tuning/")
    assert out[2] == "0  racetrack  dqn  egreedy  1  1  100000 steps × seeds 1,2,3  "
    assert not Path("outputs").exists()


# -- end to end at a tiny scale ------------------------------------------------------------------


def test_presets_end_to_end_at_a_tiny_scale(tmp_path, capsys):
    """run -m +experiment=… experiment.scale=… → dsmc → report, on the small envs and the
    cells that exist today (in-process launcher: the launchers have their own tests; a few
    checkpoints per run, since the scaled cadences are checked above)."""
    common = ["hydra/launcher=basic", "train.progress=none"]
    sweeps_run = {
        "thesis_exploration": (
            [
                "+experiment/cell=dqn_egreedy,dbql_egreedy",
                "env=cdrive2",
                "seed=1",
                "experiment.scale=0.0003",
                "train.checkpoint_every_episodes=10",
            ],
            [("cdrive2", "dqn", "egreedy", 1, 1), ("cdrive2", "dbql", "egreedy", 1, 1)],
        ),
        "thesis_nstep_episodes": (
            [
                "agent=dbql_dp",
                "env=cdrive2",
                "n=1,2",
                "seed=1",
                "experiment.scale=0.004",
                "train.checkpoint_every_episodes=20",
            ],
            [("cdrive2", "dbql_dp", "egreedy", 1, 1), ("cdrive2", "dbql_dp", "egreedy", 2, 1)],
        ),
        "thesis_nstep_timeout": (
            [
                "agent=dbql_dp",
                "+experiment/timeout=cdrive",
                "n=1",
                "seed=1,2",
                "experiment.scale=0.001",
                "train.checkpoint_every_seconds=0.1",
            ],
            [("cdrive", "dbql_dp", "egreedy", 1, 1), ("cdrive", "dbql_dp", "egreedy", 1, 2)],
        ),
    }
    for preset, (overrides, want) in sweeps_run.items():
        sweep = tmp_path / preset
        args = [f"+experiment={preset}", *overrides, *common, f"hydra.sweep.dir={sweep}"]
        assert main(["run", *args]) == 0  # the cells that ran: their config.yaml, below
        runs = sorted(p for p in sweep.iterdir() if p.is_dir())
        assert [r.name for r in runs] == [str(i) for i in range(len(want))]
        for run, cell in zip(runs, want):
            cfg = yaml.safe_load((run / "config.yaml").read_text())
            assert (
                cfg["env"]["name"],
                cfg["agent"]["name"],
                cfg["exploration"]["name"],
                cfg["n"],
                cfg["seed"],
            ) == cell
            assert cfg["experiment"]["name"] == preset
            assert json.loads((run / "summary.json").read_text())["status"] == "complete"
    timeout_run = tmp_path / "thesis_nstep_timeout" / "0"
    assert pd.read_csv(timeout_run / "episodes.csv")["wall_time"].iloc[-1] >= 0.283  # 283 s × 0.001
    assert (
        main(["dsmc", str(tmp_path), "--method", "exact", "--horizon", "inf", "--no-progress", "-j", "1"])
        == 0
    )
    assert main(["report", str(tmp_path), "-q", "--figures", "none", "--out", str(tmp_path / "tables")]) == 0
    assert "6 runs, 0 skipped" in capsys.readouterr().out
    # The time-budget runs' figures, every one drawn: the only real runs with checkpoints by
    # seconds (other episodes per seed). The episode-checkpoint runs' figures are drawn from
    # real runs by test_report_e2e.py (the same kinds; ~1 s each as PNG; PDFs: test_report_cli.py).
    report = tmp_path / "report"
    assert (
        main(["report", str(tmp_path), "-q", "--where", "env=cdrive", "--out", str(report), "--no-pdf"]) == 0
    )
    assert "2 runs, 0 skipped" in capsys.readouterr().out
    assert "could not be drawn" not in (report / "report.html").read_text()
    assert sorted(p.stem for p in (report / "figures").glob("*.png")) == sorted(
        [
            f"{kind}-cdrive-{x}"
            for kind in ("training", "dsmc-return", "dsmc-grp")
            for x in ("episodes", "time")
        ]
        + [f"{kind}-cdrive" for kind in ("iqm", "profile", "timers", "diagnostics")]
    )


# -- resume a whole multirun ----------------------------------------------------------------------

SWEEP = [
    "env=cdrive2", "agent=dbql", "seed=1,2,3", "train.episodes=300", "train.checkpoint_every_episodes=50",
    "train.flush_every_seconds=0.05", "train.progress=none",
]  # fmt: skip


def test_multirun_resume_after_sigkill_equals_the_uninterrupted_multirun(tmp_path):
    assert main(["run", "-m", *SWEEP, f"hydra.sweep.dir={tmp_path / 'whole'}"]) == 0
    killed = tmp_path / "killed"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [*DBQL, "run", "-m", *SWEEP, f"hydra.sweep.dir={killed}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not (killed / "1" / "checkpoints" / "ckpt_0000100.pt").exists() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)  # the launcher and everything it started
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the multirun finished before it could be killed"
    status = {
        p.name: json.loads((p / "summary.json").read_text())["status"] for p in killed.iterdir() if p.is_dir()
    }
    assert status == {"0": "complete", "1": "running"}  # job 2 never started
    done_before = (killed / "0" / "episodes.csv").stat().st_mtime_ns

    assert main(["run", "--resume", str(killed)]) == 0
    assert (killed / "0" / "episodes.csv").stat().st_mtime_ns == done_before  # complete: skipped
    for job in ("0", "1", "2"):
        whole = pd.read_csv(tmp_path / "whole" / job / "episodes.csv")
        resumed = pd.read_csv(killed / job / "episodes.csv")
        assert resumed["return"].to_numpy().tobytes() == whole["return"].to_numpy().tobytes()
        pd.testing.assert_frame_equal(whole[REPRODUCIBLE], resumed[REPRODUCIBLE])
        assert json.loads((killed / job / "summary.json").read_text())["status"] == "complete"


def test_resume_of_a_directory_without_runs_is_one_line(tmp_path, capsys):
    (tmp_path / "sweep").mkdir()
    (tmp_path / "sweep" / "multirun.yaml").write_text(": not yaml : [")
    assert main(["run", "--resume", str(tmp_path / "sweep")]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and "cannot resume" in err


# -- tuning ----------------------------------------------------------------------------------------

TUNING = [
    "+experiment=thesis_tuning", "env=cdrive2", "experiment.scale=0.002", "train.seeds=[1,2]",
    "hydra/launcher=basic", "hydra.sweeper.n_jobs=1", "train.progress=none",
]  # fmt: skip


def test_tuning_objective_is_the_seed_mean_and_the_best_config_is_a_preset(tmp_path, capsys):
    sweep = tmp_path / "tuning"
    assert main(["run", *TUNING, "hydra.sweeper.n_trials=2", f"hydra.sweep.dir={sweep}"]) == 0
    results = yaml.safe_load((sweep / "optimization_results.yaml").read_text())
    trials = []
    for job in sorted(p for p in sweep.iterdir() if p.name.isdigit()):
        record = json.loads((job / "objective.json").read_text())
        per_seed = [json.loads((job / f"seed{s}" / "summary.json").read_text())["objective"] for s in (1, 2)]
        assert record["seeds"] == [1, 2] and record["objectives"] == per_seed
        assert record["objective"] == pytest.approx(sum(per_seed) / 2)
        trials.append(record["objective"])
    assert len(trials) == 2 and results["best_value"] == pytest.approx(max(trials))
    preset = sweep / "best" / "agent" / "dqn_tuned.yaml"
    tuned = yaml.safe_load(preset.read_text())
    assert {k: tuned[k.split(".")[1]] for k in results["best_params"] if k.startswith("agent.")} == {
        k: v for k, v in results["best_params"].items() if k.startswith("agent.")
    }
    # dsmc and report find the runs inside the trials (seed<k>/).
    assert (
        main(["dsmc", str(sweep), "--method", "exact", "--horizon", "inf", "--no-progress", "-j", "1"]) == 0
    )
    capsys.readouterr()
    assert main(["report", str(sweep), "-q", "--figures", "none"]) == 0
    assert "4 runs, 0 skipped" in capsys.readouterr().out
    # The preset is ready to use.
    assert main(["run", f"agent={preset}", "env=cdrive2", "train.episodes=3", "hydra.run.dir=tuned"]) == 0
    used = yaml.safe_load((tmp_path / "tuned" / "config.yaml").read_text())["agent"]
    assert used["lr"] == tuned["lr"] and used["batch_size"] == tuned["batch_size"]


def test_tuning_resumes_after_sigkill(tmp_path, capsys):
    sweep = tmp_path / "tuning"
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(
        [*DBQL, "run", *TUNING, "hydra.sweeper.n_trials=3", f"hydra.sweep.dir={sweep}"],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, env=env, start_new_session=True,
    )  # fmt: skip
    deadline = time.monotonic() + 120
    while not (sweep / "1" / "seed1" / "summary.json").exists() and proc.poll() is None:
        assert time.monotonic() < deadline
        time.sleep(0.01)
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the study finished before it could be killed"
    assert not (sweep / "optimization_results.yaml").exists()

    assert main(["run", "--resume", str(sweep)]) == 0
    import optuna

    study = optuna.load_study(study_name="thesis_tuning", storage=f"sqlite:///{sweep / 'optuna.db'}")
    states = [t.state.name for t in study.trials]
    assert states.count("COMPLETE") == 3 and set(states) <= {"COMPLETE", "FAIL"}
    jobs = sorted(int(p.name) for p in sweep.iterdir() if p.name.isdigit())
    assert jobs == list(range(len(jobs))) and len(jobs) == 3 + states.count("FAIL")  # new dirs, none reused
    assert (sweep / "best" / "agent" / "dqn_tuned.yaml").is_file()
    capsys.readouterr()
    assert main(["run", "--resume", str(sweep)]) == 2
    assert "all 3 trials of study 'thesis_tuning' are complete" in capsys.readouterr().err
