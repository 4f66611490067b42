"""Composition outside the command line (dbql_cli.compose) and how the job plan uses it:
a job's config equals its own Hydra composition, and a single run composes once before
Hydra starts; `dbql run` imports no training code (torch, numba) before it trains."""

from __future__ import annotations

import subprocess
import sys

import pytest
from omegaconf import OmegaConf

from dbql_cli import compose, sweeps

OVERRIDES = [
    [],
    ["env=gridworld", "agent=dqn", "seed=3", "train.episodes=7"],
    ["agent=dbql_dp", "n=2", "exploration=noisynet", "exploration.sigma0=0.2"],
    ["+experiment=thesis_nstep_episodes", "experiment.scale=0.01", "hydra.run.dir=/tmp/x"],
]


@pytest.mark.parametrize("overrides", OVERRIDES, ids=lambda o: " ".join(o) or "defaults")
def test_job_config_is_the_composition_without_hydra(overrides):
    with_hydra = compose.compose_dict(overrides, hydra_config=True)
    assert "hydra" in with_hydra
    assert OmegaConf.to_yaml(compose.job_config(with_hydra)) == OmegaConf.to_yaml(
        compose.compose_dict(overrides)
    )
    assert "hydra" in with_hydra  # the argument is left as it was


def _counting(monkeypatch) -> list[list[str]]:
    calls: list[list[str]] = []
    real = sweeps.compose_dict

    def counted(overrides, **kwargs):
        calls.append(list(overrides))
        return real(overrides, **kwargs)

    monkeypatch.setattr(sweeps, "compose_dict", counted)
    return calls


def test_a_single_run_is_composed_once_before_hydra(monkeypatch):
    calls = _counting(monkeypatch)
    plan = sweeps.plan(["env=gridworld", "agent=dqn", "seed=2"])
    assert len(calls) == 1
    (job,) = plan.jobs
    assert (job.config.env.name, job.config.agent.name, job.config.seed) == ("gridworld", "dqn", 2)


def test_a_value_sweep_shares_the_base_composition(monkeypatch):
    calls = _counting(monkeypatch)
    plan = sweeps.plan(["env=gridworld", "seed=1,2,3", "n=1"], multirun=True)
    assert [job.config.seed for job in plan.jobs] == [1, 2, 3]
    assert len(calls) == 1
    calls.clear()
    plan = sweeps.plan(["env=gridworld", "agent=dqn,dbql"], multirun=True)
    assert [job.config.agent.name for job in plan.jobs] == ["dqn", "dbql"]
    assert len(calls) == 3  # Hydra's settings, then one per group choice


def test_merge_overrides_replaces_the_same_keys():
    saved = ["env=elevators", "+agent.lr=0.1", "seed=1"]
    assert compose.merge_overrides(saved, ["seed=2", "agent.lr=0.2"]) == [
        "env=elevators",
        "seed=2",
        "agent.lr=0.2",
    ]


def test_planning_and_bad_input_import_no_training_code():
    """`dbql run --dry-run` and a rejected config never import torch, numba or the trainer."""
    code = (
        "import sys\n"
        "from dbql_cli.cli import main\n"
        "assert main(['run', '--dry-run', 'env=gridworld', 'agent=dqn']) == 0\n"
        "assert main(['run', 'agent=no_such_agent']) == 2\n"
        "heavy = sorted(m for m in ('torch', 'numba', 'dbql_cli.train', 'pandas', 'matplotlib', 'optuna')"
        " if m in sys.modules)\n"
        "print('heavy:', heavy)\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert "heavy: []" in out.stdout, out.stdout + out.stderr
