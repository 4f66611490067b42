"""Every cell of a comparison runs on the same implementation (issue 20): the n-step
presets' cells all on numba (acting, target, learning step, decision loop), checked in
summary.json of a short run of each cell kind; a preset whose cells would mix
implementations refuses to start in one line."""

from __future__ import annotations

import json

import pytest

from dbql_cli import run_app, sweeps
from dbql_cli.errors import DbqlError
from dbql_cli.jobs import train_in_process

PARTS = ("acting", "target", "learning_step", "decision_loop")


def test_every_nstep_cell_runs_every_part_compiled(tmp_path):
    plan = sweeps.plan(["+experiment=thesis_nstep_timeout"], multirun=True)
    assert len(plan.jobs) == 36
    cells = {job.cell[:4]: job for job in plan.jobs if job.config.seed == 1}
    assert len(cells) == 12 and {c[1] for c in cells} == {"dbql_dp", "dbql_m"}
    sweeps.check_implementations(plan)  # the preset starts
    for (env, agent, _, n), job in sorted(cells.items()):
        run_dir = tmp_path / f"{env}-{agent}-{n}"
        # the job's own overrides, a short budget instead of the preset's seconds
        short = [
            *job.overrides,
            "+experiment=thesis_nstep_timeout",
            "train.seconds=null",
            "train.episodes=40",
        ]
        summary = train_in_process(
            [*short, "train.checkpoint_every_seconds=null", "train.progress=none"], run_dir
        )
        implementation = summary["implementation"]
        assert all(implementation[part] == "numba" for part in PARTS), (env, agent, n, implementation)
        assert json.loads((run_dir / "summary.json").read_text())["implementation"] == implementation


def test_a_preset_whose_cells_mix_implementations_refuses_to_start(tmp_path):
    args = ["-m", "+experiment=thesis_nstep_episodes", "env=cdrive2", "train.backprop=numba,torch"]
    with pytest.raises(DbqlError) as info:
        run_app.main([*args, f"hydra.sweep.dir={tmp_path / 'sweep'}"])
    message = str(info.value)
    assert "\n" not in message and "experiment.allow_mixed=true" in message
    odd = "acting on reference, target on reference, learning_step on torch, decision_loop on python"
    assert f"cdrive2/dbql_m/egreedy/n=3 train.backprop=torch run {odd}" in message
    assert "cdrive2/dbql_dp/egreedy/n=1 train.backprop=torch" in message
    assert "the other cells acting on numba, target on numba, learning_step on numba" in message
    assert not (tmp_path / "sweep").exists()  # nothing started
    # allowed on request: the plan passes the check (the jobs themselves are not run here)
    plan = sweeps.plan([*args[1:], "experiment.allow_mixed=true"], multirun=True)
    sweeps.check_implementations(plan)
