"""Multiruns before Hydra launches them: :func:`plan` lists and composes the basic sweeper's
jobs in its order (job ``k`` of a resumed multirun is job ``k`` of the original), so a bad
job fails at start-up, not hours later; ``--dry-run`` prints it.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import re
from pathlib import Path
from typing import Any

from hydra.errors import HydraException
from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from . import config as schema
from .compose import MULTIRUN_FILE, compose_dict, explain, job_config, override_key, relaunch, to_config
from .errors import DbqlError

log = logging.getLogger("dbql.run")

BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
CELL_KEYS = ("env", "+experiment/timeout", "agent", "exploration", "n")  # named by Job.cell


@dataclasses.dataclass
class Job:
    """One job: its sweep overrides (what distinguishes it) and its validated config."""

    num: int
    overrides: list[str]
    config: schema.Config

    @property
    def cell(self) -> tuple[str, str, str, int, int]:
        """(env, agent, exploration, n, seed), the identity of a run in reports."""
        c = self.config
        return (c.env.name, c.agent.name, c.exploration.name, c.n, c.seed)


@dataclasses.dataclass
class Plan:
    multirun: bool
    sweeper: str  # the sweeper's _target_
    sweep_dir: str
    job_overrides: list[list[str]]  # each job's full task overrides, in launch order
    jobs: list[Job]  # composed (basic sweeper: every job; other sweepers: the base config)
    n_trials: int | None  # other sweepers (Optuna): how many trials they will run
    hydra_overrides: list[str]  # what hydra_config was composed of (the non-sweep overrides)
    hydra_config: DictConfig  # their composition with the hydra node (run_app.hydra_reuses)
    hydra_mode: Any  # the composed hydra.mode (a RunMode, None if the config sets none)

    @property
    def is_grid(self) -> bool:
        return self.sweeper == BASIC_SWEEPER


def _split(job: list[str], parser: Any) -> tuple[tuple[str, ...], list[Any]]:
    """(the overrides that choose what is composed, the plain values such as ``seed=2``, parsed)."""
    from .paths import CONF_DIR

    groups = {p.name for p in CONF_DIR.iterdir() if p.is_dir()}
    structure, values = [], []
    for override in parser.parse_overrides(job):
        key = override.key_or_group
        plain = (
            not (override.is_add() or override.is_delete() or override.is_force_add())
            and key.split(".")[0] not in (*groups, "hydra")
            and override.package is None
        )
        (values if plain and "/" not in key else structure).append(override)
    return tuple(o.input_line for o in structure), values


def _compose_job(job: list[str], composed: dict[tuple[str, ...], DictConfig], parser: Any) -> DictConfig:
    """The job's config: jobs differing only in plain values share one (slow) Hydra composition,
    the values set on a copy."""
    key, values = _split(job, parser)
    if key not in composed:
        composed[key] = compose_dict(list(key))
    cfg = copy.deepcopy(composed[key])
    for override in values:
        try:
            OmegaConf.update(cfg, override.key_or_group, override.value(), merge=True)
        except OmegaConfBaseException:  # e.g. an unknown key: Hydra's own message
            return compose_dict(job)
    return cfg


def _chooses_a_config(override: Any) -> bool:
    """Whether an override selects a config group's option (``agent=dqn``, ``+experiment/cell=…``)."""
    from .paths import CONF_DIR

    key = override.key_or_group
    return "/" in key or (CONF_DIR / key).is_dir()


def _is_hydra(override: str) -> bool:
    """An override of Hydra's own settings, except the one that changes what a job composes."""
    key = override_key(override)
    return (key == "hydra" or key.startswith(("hydra.", "hydra/"))) and key != "hydra.searchpath"


def plan(overrides: list[str], multirun: bool = False, compose: bool = True) -> Plan:
    """The jobs of ``dbql run [-m] <overrides>``, composed and validated unless not ``compose``;
    a one-line :class:`DbqlError` naming the first job that does not compose."""
    from hydra.core.override_parser.overrides_parser import OverridesParser
    from hydra.types import RunMode

    parser = OverridesParser.create()
    try:
        parsed = parser.parse_overrides(overrides)
    except HydraException as exc:
        raise DbqlError(explain(exc)) from None
    base = [o.input_line for o in parsed if not o.is_sweep_override()]
    try:
        hcfg = compose_dict(base, hydra_config=True)
    except DbqlError as exc:
        swept = [o.key_or_group for o in parsed if o.is_sweep_override() and _chooses_a_config(o)]
        unknown = re.match(r"unknown config key '([^']+)'", str(exc))
        if not (swept and unknown):
            raise
        # Hydra composes a multirun's base config without the swept groups (hydra#2888).
        raise DbqlError(
            f"{exc}; {', '.join(swept)} is swept: give a key of its options as ++{unknown[1]}=VALUE"
        ) from None
    multirun = multirun or hcfg.hydra.mode == RunMode.MULTIRUN
    sweeper = str(hcfg.hydra.sweeper._target_)
    preset = OmegaConf.select(hcfg, "experiment.name")
    label = f"+experiment={preset}: " if preset else ""
    sweep_dir = str(OmegaConf.select(hcfg, "hydra.sweep.dir", default=""))
    base_job = [o for o in base if not _is_hydra(o)]
    if not multirun or sweeper != BASIC_SWEEPER:
        # one config: a single run, or an optuna search's base (each trial checks its numbers)
        job_lists = [base_job]
    else:
        from hydra._internal.core_plugins.basic_sweeper import BasicSweeper

        params = hcfg.hydra.sweeper.get("params") or {}
        lines = [f"{k}={v}" for k, v in params.items()] + list(overrides)
        try:
            batches = BasicSweeper.split_arguments(parser.parse_overrides(lines), None)
        except HydraException as exc:
            raise DbqlError(f"{label}{explain(exc)}") from None
        job_lists = [[o for o in job if not _is_hydra(o)] for job in batches[0]]
    sweep_keys = {o.get_key_element() for o in parsed if o.is_sweep_override()}
    sweep_keys |= {str(k) for k in (hcfg.hydra.sweeper.get("params") or {})}
    jobs: list[Job] = []
    n_trials = OmegaConf.select(hcfg, "hydra.sweeper.n_trials", default=None)
    if not compose:
        return Plan(multirun, sweeper, sweep_dir, job_lists, jobs, n_trials, base, hcfg, hcfg.hydra.mode)
    base_cfg = job_config(hcfg)  # the base job's, from the composition made for Hydra's settings
    composed = {_split(base_job, parser)[0]: base_cfg}
    for num, job in enumerate(job_lists):
        distinct = [o for o in job if o.split("=", 1)[0] in sweep_keys]
        try:
            cfg = base_cfg if job == base_job else _compose_job(job, composed, parser)
            jobs.append(Job(num, distinct, to_config(cfg)))
        except DbqlError as exc:
            where = f" (job {num}: {' '.join(distinct)})" if len(job_lists) > 1 else ""
            raise DbqlError(f"{label}{exc}{where}") from None
    return Plan(multirun, sweeper, sweep_dir, job_lists, jobs, n_trials, base, hcfg, hcfg.hydra.mode)


def check_implementations(p: Plan) -> None:
    """A preset's grid compares its cells: refuse (one line naming them) when some would run
    a part on another implementation than the rest, unless ``experiment.allow_mixed``."""
    jobs = [j for j in p.jobs if j.config.experiment.name and not j.config.experiment.allow_mixed]
    if not (p.multirun and p.is_grid and jobs):
        return
    from .train import planned_implementation

    cells: dict[str, dict[str, str]] = {}
    for job in jobs:  # seeds run the same implementation
        env, agent, exploration, n, _ = job.cell
        extra = [o for o in job.overrides if not o.startswith("seed=") and o.split("=")[0] not in CELL_KEYS]
        name = " ".join([f"{env}/{agent}/{exploration}/n={n}", *extra])
        if name not in cells:
            cells[name] = planned_implementation(job.config)
    common = {}  # per part, the implementation most cells run
    for part in dict.fromkeys(part for parts in cells.values() for part in parts):
        impls = [parts[part] for parts in cells.values() if part in parts]
        common[part] = max(dict.fromkeys(impls), key=impls.count)
    odd: dict[str, list[str]] = {}  # "acting on reference, ..." -> the cells that do so
    for name, parts in cells.items():
        differs = ", ".join(f"{part} on {impl}" for part, impl in parts.items() if impl != common[part])
        if differs:
            odd.setdefault(differs, []).append(name)
    if odd:
        what = "; ".join(f"{', '.join(names)} run {differs}" for differs, names in odd.items())
        usual = ", ".join(f"{part} on {impl}" for part, impl in common.items())
        raise DbqlError(
            f"+experiment={jobs[0].config.experiment.name}: {what}, the other cells {usual} (a comparison"
            " of different implementations); set experiment.allow_mixed=true to run it anyway"
        )


def describe(p: Plan) -> str:
    """The ``--dry-run`` table: one line per job."""
    if not p.multirun:
        head = "a single run"
    elif p.is_grid:
        head = f"{len(p.jobs)} job(s) in {p.sweep_dir}"
    else:
        trials = f", {p.n_trials} trials" if p.n_trials else ""
        kind = p.sweeper.rsplit(".", 1)[-1].removesuffix("Sweeper")
        head = f"an {kind} search{trials} in {p.sweep_dir}; the config its trials vary"
    lines = [f"dbql run: {head}", "job  env  agent  exploration  n  seed  budget  overrides"]
    for job in p.jobs:
        t = job.config.train
        budget = ", ".join(
            f"{v:g} {k}" for k, v in (("episodes", t.episodes), ("steps", t.steps), ("s", t.seconds)) if v
        )
        if t.seeds:
            budget += f" × seeds {','.join(map(str, t.seeds))}"
        env, agent, exploration, n, seed = job.cell
        lines.append(
            f"{job.num}  {env}  {agent}  {exploration}  {n}  {seed}  {budget}  {' '.join(job.overrides)}"
        )
    return "\n".join(lines)


def is_multirun_dir(path: Path) -> bool:
    return (path / MULTIRUN_FILE).is_file()


def load_multirun(sweep_dir: Path) -> DictConfig:
    """The sweep's record (``multirun.yaml``: its overrides and Hydra settings)."""
    try:
        saved = OmegaConf.load(sweep_dir / MULTIRUN_FILE)
        missing = [k for k in ("task", "hydra") if k not in saved.hydra.overrides]
        if missing:
            raise KeyError(f"no hydra.overrides.{missing[0]}")
    except Exception as exc:
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DbqlError(f"cannot resume {sweep_dir}: unreadable {MULTIRUN_FILE} ({first})") from None
    assert isinstance(saved, DictConfig)
    return saved


def resume_overrides(sweep_dir: Path, saved: DictConfig, extra: list[str]) -> list[str]:
    """``dbql run -m`` arguments that relaunch the grid multirun in ``sweep_dir`` with
    ``train.resume=true``: each job in its old directory, complete ones skipped."""
    if str(OmegaConf.select(saved, "hydra.sweeper._target_")) != BASIC_SWEEPER:
        raise DbqlError(
            f"cannot resume {sweep_dir}: only grid multiruns and Optuna studies can be resumed as a whole"
        )
    drop = ("hydra.sweep.dir=", "hydra.mode=", "train.resume=")
    return relaunch(sweep_dir, saved, extra, drop, "train.resume=true")
