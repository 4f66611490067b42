"""Training runs from composed configs; the training code (torch, numba) is imported only
when a run starts, so composing and planning jobs stay fast.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from . import config as schema
from .compose import compose_config


def train(cfg: DictConfig, obj: schema.Config, run_dir: Path, progress: str) -> dict[str, Any]:
    """Train ``obj`` (composed as ``cfg``) into ``run_dir``; returns summary.json's content."""
    from .train import Trainer

    trainer = Trainer(
        obj,
        Path(run_dir),
        env_dict=OmegaConf.to_container(cfg.env, resolve=True),
        config_text=OmegaConf.to_yaml(cfg, resolve=True),
        progress=progress,
    )
    return trainer.run()


def train_in_process(overrides: list[str], run_dir: Path | str, progress: str = "none") -> dict[str, Any]:
    """Train ``dbql run <overrides>`` into ``run_dir`` in this process; return summary.json."""
    obj, cfg = compose_config(overrides)
    return train(cfg, obj, Path(run_dir), progress)


def objective_of(summary: dict[str, Any]) -> float:
    """A summary's objective as a float (NaN if undefined), what sweepers get back."""
    objective = summary.get("objective")
    return float("nan") if objective is None else float(objective)


def complete_objective(run_dir: Path, obj: schema.Config) -> float | None:
    """With ``train.resume``: the objective of a run in ``run_dir`` that already finished the
    same budgets (a resumed multirun skips it), else None."""
    if not obj.train.resume or not (run_dir / "summary.json").is_file():
        return None
    try:
        summary = json.loads((run_dir / "summary.json").read_text())
        saved = OmegaConf.load(run_dir / "config.yaml").train
    except Exception:  # unreadable: the Trainer's resume reports it
        return None
    if summary.get("status") != "complete":
        return None
    if any(saved.get(key) != getattr(obj.train, key) for key in ("episodes", "steps", "seconds")):
        return None  # a larger budget: continue the run
    return objective_of(summary)
