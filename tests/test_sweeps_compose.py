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


@pytest.mark.parametrize(
    "args",
    [
        ["env=gridworld"],
        ["env=gridworld", "seed=1,2"],
        ["+experiment=thesis_nstep_episodes", "experiment.scale=0.01"],
        ["+experiment=thesis_tuning", "experiment.scale=0.01"],
        ["env=gridworld", "hydra.mode=MULTIRUN", "seed=1,2"],
    ],
    ids=lambda a: " ".join(a),
)
def test_the_planned_hydra_mode_is_what_hydra_computes(args):
    """run_app.hydra_reuses hands Hydra the plan's hydra.mode instead of letting it
    compose the config once more to read it (Hydra.get_mode): the same value."""
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.global_hydra import GlobalHydra

    from dbql_cli.paths import CONF_DIR
    from dbql_cli.run_app import hydra_reuses

    plan = sweeps.plan(args, compose=False)
    planned = plan.hydra_mode
    GlobalHydra.instance().clear()
    try:
        hydra = Hydra.create_main_hydra2("dbql run", create_config_search_path(str(CONF_DIR)))
        assert hydra.get_mode(config_name="config", overrides=list(args)) == planned
        with hydra_reuses(plan):
            assert hydra.get_mode(config_name="config", overrides=["agent=no_such_agent"]) == planned
        assert hydra.get_mode(config_name="config", overrides=["agent=no_such_agent"]) is None
    finally:
        GlobalHydra.instance().clear()


@pytest.mark.parametrize(
    "args",
    [
        ["env=gridworld", "agent=dqn", "seed=2", "hydra.run.dir=/tmp/x"],
        ["agent=dbql_dp", "n=2", "exploration=noisynet", "exploration.sigma0=0.2"],
        ["env=gridworld", "hydra.mode=RUN"],
    ],
    ids=lambda a: " ".join(a),
)
def test_hydra_reuses_the_plans_composition_for_a_single_run(args):
    """run_app.hydra_reuses hands Hydra's single run the plan's config instead of composing it
    again: what Hydra would compose (with the hydra.mode=RUN it adds when the config sets no
    mode), once; other compositions are Hydra's own."""
    from hydra._internal.hydra import Hydra
    from hydra._internal.utils import create_config_search_path
    from hydra.core.global_hydra import GlobalHydra
    from hydra.types import RunMode

    from dbql_cli.paths import CONF_DIR
    from dbql_cli.run_app import hydra_reuses

    plan = sweeps.plan(args, compose=False)
    overrides = list(args) + (["hydra.mode=RUN"] if plan.hydra_mode is None else [])
    GlobalHydra.instance().clear()
    try:
        hydra = Hydra.create_main_hydra2("dbql run", create_config_search_path(str(CONF_DIR)))

        def composed(overrides: list[str]) -> dict:
            cfg = hydra.compose_config("config", list(overrides), run_mode=RunMode.RUN)
            return OmegaConf.to_container(cfg, resolve=False)

        real = composed(overrides)
        with hydra_reuses(plan):
            assert hydra.get_mode(config_name="config", overrides=["agent=no_such_agent"]) == plan.hydra_mode
            assert composed(overrides) == real
            assert plan.hydra_config.hydra.mode == RunMode.RUN
            assert composed(overrides) == real  # composed anew: the plan's config is used once
            assert composed([*args, "seed=5"])["seed"] == 5
        assert composed(overrides) == real
    finally:
        GlobalHydra.instance().clear()
