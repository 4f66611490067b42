"""Hyperparameter tuning with Hydra's Optuna sweeper (``+experiment=thesis_tuning``): the
record of a study, its best trial as presets (``<sweep>/best/agent/<agent>_tuned.yaml``,
for ``dbql run agent=<that file>``), and the resume of a killed study.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from .atomic import atomic_write_text
from .compose import MULTIRUN_FILE, relaunch
from .errors import DbqlError

log = logging.getLogger("dbql.run")

RESULTS_FILE = "optimization_results.yaml"  # written by the Optuna sweeper
TUNED_GROUPS = ("agent", "exploration")


class TuningCallback(Callback):
    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        sweep_dir.mkdir(parents=True, exist_ok=True)
        if not (sweep_dir / MULTIRUN_FILE).is_file():  # a resumed study keeps its first record
            atomic_write_text(sweep_dir / MULTIRUN_FILE, OmegaConf.to_yaml(config))

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(str(config.hydra.sweep.dir))
        for path in write_best_presets(sweep_dir, config):
            log.info("best configuration: %s (use it with %s=%s)", path, path.parent.name, path)


def write_best_presets(sweep_dir: Path, config: DictConfig) -> list[Path]:
    """The best trial's parameters as presets of the groups they belong to."""
    results_file = sweep_dir / RESULTS_FILE
    if not results_file.is_file():
        return []
    results = OmegaConf.load(results_file)
    best = dict(results.get("best_params") or {})
    written = []
    for group in TUNED_GROUPS:
        params = {k.split(".", 1)[1]: v for k, v in best.items() if k.startswith(f"{group}.")}
        if not params:
            continue
        values = OmegaConf.to_container(config[group], resolve=True)
        assert isinstance(values, dict)
        name = str(values["name"])
        values.update(params)
        body = OmegaConf.to_yaml(
            OmegaConf.create({"defaults": [f"/schema/{group}/{name}@_here_", "_self_"], **values})
        )
        header = (
            f"# {name} tuned by {config.experiment.name or 'an Optuna sweep'} in {sweep_dir}\n"
            f"# best value {results.get('best_value')} ({config.train.objective}, mean over seeds "
            f"{list(config.train.seeds or [config.seed])}); tuned: {', '.join(sorted(params))}\n"
            f"# use: dbql run {group}={sweep_dir.resolve() / 'best' / group / (name + '_tuned.yaml')} ...\n"
        )
        path = sweep_dir / "best" / group / f"{name}_tuned.yaml"
        path.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_text(path, header + body)
        written.append(path)
    return written


def _absolute_storage(storage: str, cwd: str) -> str:
    prefix = "sqlite:///"
    if storage.startswith(prefix) and not storage[len(prefix) :].startswith("/"):
        return prefix + str(Path(cwd) / storage[len(prefix) :])
    return storage


def is_study(saved: DictConfig) -> bool:
    """Whether a sweep's record (``multirun.yaml``) is an Optuna study's."""
    return "optuna" in str(OmegaConf.select(saved, "hydra.sweeper._target_")).lower()


def resume_overrides(sweep_dir: Path, saved: DictConfig, extra: list[str]) -> list[str]:
    """Arguments that continue the Optuna study of ``sweep_dir``: trials a kill left ``RUNNING``
    count as failed, and only the missing trials run, into new job directories."""
    import optuna

    storage = OmegaConf.select(saved, "hydra.sweeper.storage")
    if not storage:
        raise DbqlError(
            f"cannot resume {sweep_dir}: its Optuna study has no storage (set hydra.sweeper.storage)"
        )
    storage = _absolute_storage(str(storage), str(saved.hydra.runtime.cwd))
    name = str(saved.hydra.sweeper.study_name)
    try:
        study = optuna.load_study(study_name=name, storage=storage)
    except Exception as exc:
        raise DbqlError(
            f"cannot resume {sweep_dir}: cannot open study {name!r} in {storage} ({exc})"
        ) from None
    states = optuna.trial.TrialState
    for trial in study.get_trials(deepcopy=False):
        if trial.state == states.RUNNING:  # its process was killed
            study._storage.set_trial_state(trial._trial_id, states.FAIL)
    done = sum(t.state == states.COMPLETE for t in study.get_trials(deepcopy=False))
    missing = int(saved.hydra.sweeper.n_trials) - done
    if missing <= 0:
        raise DbqlError(f"{sweep_dir}: all {done} trials of study {name!r} are complete; nothing to resume")
    jobs = [int(p.name) for p in sweep_dir.iterdir() if p.is_dir() and p.name.isdigit()]
    offset = max(jobs, default=-1) + 1
    drop = ("hydra.sweep.dir=", "hydra.mode=", "hydra.sweeper.n_trials=", "hydra.sweeper.storage=")
    log.warning(
        "%s: %d of %d trials complete; running the %d missing", sweep_dir, done, done + missing, missing
    )
    return relaunch(
        sweep_dir,
        saved,
        extra,
        drop,
        f"hydra.sweeper.storage='{storage}'",
        f"hydra.sweeper.n_trials={missing}",
        f"hydra.sweep.subdir='${{offset:${{hydra.job.num}},{offset}}}'",  # new dirs after the old
    )
