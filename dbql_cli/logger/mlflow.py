"""``logger=mlflow``: one MLflow run per dbql run (the ``mlflow`` extra), named in the run
directory's ``mlflow.json``, where ``dbql dsmc`` and ``dbql report`` find it again. Params:
the composed config, flattened; metrics in batches (``logger.flush_every_seconds``); at the
end config.yaml, summary.json, episodes.csv and the final checkpoint as artifacts."""

from __future__ import annotations

import json
import logging
import os
import time
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

from ..atomic import atomic_write_text
from ..paths import run_label
from . import Tracker, flatten

RUN_FILE = "mlflow.json"
STATUS = {"complete": "FINISHED", "interrupted": "KILLED", "failed": "FAILED"}
# A server that is down fails after 2 quick retries, not minutes of backoff; no "View run at"
# lines on stdout (values set in the environment win).
HTTP_DEFAULTS = {
    "MLFLOW_HTTP_REQUEST_MAX_RETRIES": "2",
    "MLFLOW_HTTP_REQUEST_BACKOFF_FACTOR": "1",
    "MLFLOW_SUPPRESS_PRINTING_URL_TO_STDOUT": "true",
}


def _root(run_dir: Path) -> Path:
    """The directory holding ``outputs/`` (the working directory if the run is elsewhere)."""
    return next((p.parent for p in run_dir.resolve().parents if p.name == "outputs"), Path.cwd())


def default_experiment(run_dir: Path) -> str:
    """A multirun job's sweep directory (one experiment per multirun), else ``dbql``."""
    for d in list(run_dir.resolve().parents)[:2]:
        if (d / "multirun.yaml").is_file():
            return str(d.relative_to(_root(run_dir))) if d.is_relative_to(_root(run_dir)) else str(d)
    return "dbql"


def _client(uri: str) -> Any:
    if uri.startswith("file:") or "://" not in uri:  # MLflow 3 keeps its file store behind this flag
        os.environ.setdefault("MLFLOW_ALLOW_FILE_STORE", "true")
    from mlflow.tracking import MlflowClient

    return MlflowClient(uri)


class MlflowTracker(Tracker):
    name = "mlflow"
    # The file store and the sqlite store take ~0.2 ms of CPU per metric value, ~4 ms an
    # episode: more than an episode of most models. Every 100th episode (episodes.csv, attached
    # at the end, has them all) keeps the tracker process's work at a few % of training's.
    every_episodes = 100

    def __init__(self, run_dir: Path, cfg: Mapping[str, Any], attach: bool = False) -> None:
        for key, value in HTTP_DEFAULTS.items():
            os.environ.setdefault(key, value)
        logging.getLogger("urllib3.connectionpool").setLevel(logging.ERROR)  # retries: our one warning
        from mlflow.entities import Metric, Param

        self.Metric, self.run_dir, self.pending = Metric, Path(run_dir), []
        opts = cfg.get("logger") or {}
        self.flush_every = float(opts.get("flush_every_seconds") or 5.0)
        self.last_flush = time.monotonic()
        saved = self.run_dir / RUN_FILE
        if saved.is_file():  # a resumed run, or dsmc/report attaching to it
            ids = json.loads(saved.read_text())
            self.client, self.run_id = _client(ids["tracking_uri"]), ids["run_id"]
            if not attach:
                self.client.update_run(self.run_id, status="RUNNING")
            return
        if attach:
            raise FileNotFoundError(f"{saved} is missing: no MLflow run to attach to")
        uri = opts.get("tracking_uri") or (_root(self.run_dir) / "mlruns").as_uri()
        self.client = _client(uri)
        name = opts.get("experiment") or default_experiment(self.run_dir)
        exp = self.client.get_experiment_by_name(name)
        try:
            exp_id = exp.experiment_id if exp else self.client.create_experiment(name)
        except Exception:  # created meanwhile by a parallel job of the multirun
            exp_id = self.client.get_experiment_by_name(name).experiment_id
        tags = {k: str(cfg["env"]["name"] if k == "env" else cfg[k]) for k in ("env", "n", "seed")}
        tags |= {k: str(cfg[k]["name"]) for k in ("agent", "exploration")}
        tags["dbql.run_dir"] = str(self.run_dir.resolve())
        run_name = run_label(
            tags["env"], tags["agent"], tags["exploration"], tags["n"], tags["seed"],
            mask=cfg["agent"].get("mask", True), separate=cfg["exploration"].get("separate_values", False),
        )  # fmt: skip
        self.run_id = self.client.create_run(exp_id, tags=tags, run_name=run_name).info.run_id
        params = [Param(k, str(v)[:500]) for k, v in flatten(cfg).items()]
        for i in range(0, len(params), 100):
            self.client.log_batch(self.run_id, params=params[i : i + 100])
        ids = {"tracking_uri": uri, "experiment_id": exp_id, "run_id": self.run_id}
        atomic_write_text(saved, json.dumps(ids, indent=2) + "\n")

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        ms = int(time.time() * 1000)
        self.pending += [self.Metric(k, v, ms, step) for k, v in metrics.items()]
        if time.monotonic() - self.last_flush >= self.flush_every:
            self.flush()

    def flush(self) -> None:
        pending, self.pending = self.pending, []
        self.last_flush = time.monotonic()
        for i in range(0, len(pending), 1000):
            self.client.log_batch(self.run_id, metrics=pending[i : i + 1000])

    def artifacts(self, files: Iterable[Path], under: str = "") -> None:
        for f in files:
            if f.is_dir():
                self.client.log_artifacts(self.run_id, str(f), under or None)
            elif f.is_file():
                self.client.log_artifact(self.run_id, str(f), under or None)

    def close(self, status: str = "complete") -> None:
        self.flush()
        if status in ("complete", "interrupted"):  # training's end (dsmc/report: "attached")
            ckpts = sorted((self.run_dir / "checkpoints").glob("ckpt_*.pt"))
            self.artifacts([self.run_dir / f for f in ("config.yaml", "summary.json", "episodes.csv")])
            self.artifacts(ckpts[-1:], "checkpoints")
        if status in STATUS:
            self.client.set_terminated(self.run_id, STATUS[status])
