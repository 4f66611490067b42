"""Experiment trackers (``logger=[csv,tensorboard,mlflow]``, docs/tracking.md). The run
directory's CSV/JSON files are written by the trainer whatever is chosen; a tracker gets
each episode's numeric columns (step: the episode), the SMA-100 of the return, the DSMC
results of checkpoints and, at the end, the run's files. A tracker that fails logs one
warning and is dropped; the run goes on. tensorboard and mlflow are imported only when chosen.
"""

from __future__ import annotations

import contextlib
import dataclasses
import logging
import math
import multiprocessing as mp
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import yaml

from ..config import Config

log = logging.getLogger("dbql.logger")

#: episodes.csv columns that are the x-axis or bookkeeping, not metrics
BOOKKEEPING = frozenset({"episode", "global_step", "wall_time", "terminated", "truncated"})
TRACKERS = ("tensorboard", "mlflow")


class Tracker:
    """The common interface: metrics by step, DSMC rows, files, close."""

    name = "tracker"
    #: log every k-th episode unless ``logger.every_episodes`` says otherwise
    every_episodes = 1

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        raise NotImplementedError

    def dsmc(self, rows: Sequence[Mapping[str, Any]]) -> None:
        """Each checkpoint row as ``dsmc/{grp,return}/<method>/h<horizon>`` at its episode."""
        for r in rows:
            if r.get("episode") not in (None, ""):
                h = f"h{r['horizon']}"
                values = {f"dsmc/{m}/{r['method']}/{h}": r.get(m) for m in ("grp", "return")}
                self.log(int(float(r["episode"])), {k: float(v) for k, v in values.items() if _finite(v)})

    def artifacts(self, files: Iterable[Path], under: str = "") -> None:
        """Attach files or directories (trackers without artifacts ignore them)."""

    def close(self, status: str = "complete") -> None:
        pass


def _finite(v: Any) -> bool:
    try:
        return math.isfinite(float(v))
    except (TypeError, ValueError):
        return False


def flatten(d: Mapping[str, Any], prefix: str = "") -> dict[str, Any]:
    """``{"agent": {"lr": 0.1}}`` → ``{"agent.lr": 0.1}`` (lists kept as values)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if isinstance(v, Mapping) and v:
            out.update(flatten(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


def _build(name: str, run_dir: Path, cfg: Mapping[str, Any], attach: bool) -> Tracker:
    if name == "tensorboard":
        from .tensorboard import TensorBoardTracker

        return TensorBoardTracker(run_dir, cfg, attach)
    from .mlflow import MlflowTracker

    return MlflowTracker(run_dir, cfg, attach)


class Trackers:
    """The chosen trackers of one run; each call is timed by ``clock`` (off the run's clock)."""

    def __init__(
        self,
        trackers: list[Tracker] | None = None,
        columns: Sequence[str] = (),
        history: Sequence[tuple] = (),
        clock: Callable[[str], contextlib.AbstractContextManager] | None = None,
    ) -> None:
        self.trackers = trackers or []
        self.clock = clock or (lambda _section: contextlib.nullcontext())
        self.metrics = [(i, f"train/{c}") for i, c in enumerate(columns) if c not in BOOKKEEPING]
        self.ret = list(columns).index("return") if "return" in columns else None
        self.window: deque[float] = deque((float(r[self.ret]) for r in history[-100:]), maxlen=100)

    def __bool__(self) -> bool:
        return bool(self.trackers)

    @classmethod
    def open(
        cls,
        cfg: Config | Mapping[str, Any],
        run_dir: Path,
        attach: bool = False,
        background: bool | None = None,
        **kw: Any,
    ) -> Trackers:
        """The trackers ``cfg.logger`` chooses for ``run_dir`` (``attach``: a finished run's;
        ``background``: in a child process, by default ``logger.background`` where fork exists)."""
        c = dataclasses.asdict(cfg) if dataclasses.is_dataclass(cfg) else dict(cfg)
        chosen, run_dir = c.get("logger") or {}, Path(run_dir)
        self = cls(**kw)
        names = [name for name in TRACKERS if chosen.get(name)]
        if background is None:
            background = chosen.get("background", True) and "fork" in mp.get_all_start_methods()
        with self.clock("tracking_setup"):  # imports, connections (once per run)
            if names and background and not attach:
                from .background import Background

                args = (c, run_dir, kw.get("columns", ()), kw.get("history", ()))
                self._call(None, Background, "+".join(names), *args)
            else:
                for name in names:
                    self._call(None, _build, name, name, run_dir, c, attach)
        if chosen.get("every_episodes"):
            for t in self.trackers:
                t.every_episodes = int(chosen["every_episodes"])
        return self

    def _call(self, tracker: Tracker | None, fn: Callable, *args: Any) -> None:
        """``fn(*args)`` (``tracker`` None: build one, named by the first argument)."""
        name, args = (args[0], args[1:]) if tracker is None else (tracker.name, args)
        try:
            result = fn(*args)
            if tracker is None:
                self.trackers.append(result)
        except Exception as exc:  # server down, disk full, missing package: warn once, go on
            text = " ".join(str(exc).split())[:300] or type(exc).__name__
            log.warning("logger=%s failed, the run goes on without it: %s", name, text)
            if tracker is not None:
                self.trackers.remove(tracker)
                with contextlib.suppress(Exception):
                    tracker.close("failed")

    def _each(self, method: str, *args: Any, among: Sequence[Tracker] | None = None) -> None:
        """``method(*args)`` of every tracker (``among``: of these), timed as ``tracking``."""
        trackers = list(self.trackers if among is None else among)
        if trackers:
            with self.clock("tracking"):
                for t in trackers:
                    self._call(t, getattr(t, method), *args)

    def episode(self, row: tuple) -> None:
        """One episodes.csv row: its numeric columns (NaN and empty cells left out) and SMA-100."""
        if not self.trackers:
            return
        if self.trackers[0].name == "background":  # the child process does the rest
            return self._each("row", row)
        if self.ret is not None:
            self.window.append(float(row[self.ret]))
        due = [t for t in self.trackers if int(row[0]) % t.every_episodes == 0]
        if not due:
            return
        metrics = {tag: float(row[i]) for i, tag in self.metrics if _finite(row[i])}
        if self.window:
            metrics["train/sma100_return"] = sum(self.window) / len(self.window)
        self._each("log", int(row[0]), metrics, among=due)

    def dsmc(self, rows: Sequence[Mapping[str, Any]]) -> None:
        self._each("dsmc", rows)

    def artifacts(self, files: Iterable[Path], under: str = "") -> None:
        self._each("artifacts", list(files), under)

    def close(self, status: str = "complete") -> None:
        self._each("close", status)
        self.trackers = []


def attach(
    run_dirs: Iterable[Path], dsmc: Mapping[Path, Sequence[Mapping]] | None = None, report: Path | None = None
) -> None:
    """``dbql dsmc`` / ``dbql report``: add results to the trackers that trained each run."""
    for run_dir in run_dirs:
        try:
            cfg = yaml.safe_load((Path(run_dir) / "config.yaml").read_text()) or {}
        except (OSError, yaml.YAMLError):
            continue
        if not any((cfg.get("logger") or {}).get(n) for n in TRACKERS):
            continue
        trackers = Trackers.open(cfg, Path(run_dir), attach=True)
        if dsmc is not None and dsmc.get(run_dir):
            trackers.dsmc(dsmc[run_dir])
        if report is not None:
            trackers.artifacts([Path(report)], "report")
        trackers.close("attached")
