"""``logger.background``: a training run's trackers in a child process. The training loop
hands its rows over in batches (a queue: it never waits for a tracker) and goes on; the child
computes the metrics and writes them, so a slow writer or server costs the run no time."""

from __future__ import annotations

import multiprocessing as mp
import os
import queue
import signal
import time
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

from . import Tracker, Trackers

BATCH_SECONDS = 0.5  # rows are handed over this often
CLOSE_SECONDS = 120.0  # the child's last writes (flush, artifacts) at the end of the run


def _serve(q: Any, cfg: Mapping[str, Any], run_dir: Path, columns: Sequence[str], history: list) -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # the training process decides when to stop
    signal.signal(signal.SIGTERM, signal.SIG_DFL)
    parent = os.getppid()
    trackers = Trackers.open(cfg, run_dir, columns=columns, history=history, background=False)
    while True:
        try:
            method, args = q.get(timeout=1.0)
        except queue.Empty:
            if os.getppid() != parent:  # the training process is gone
                return trackers.close("failed")
            continue
        if method == "rows":
            for row in args[0]:
                trackers.episode(row)
        else:
            getattr(trackers, method)(*args)
        if method == "close":
            return


class Background(Tracker):
    name = "background"

    def __init__(
        self, cfg: Mapping[str, Any], run_dir: Path, columns: Sequence[str], history: Sequence
    ) -> None:
        ctx = mp.get_context("fork")  # the child inherits the run's logging (its dbql.log)
        self.q = ctx.Queue()
        args = (self.q, cfg, run_dir, tuple(columns), list(history[-100:]))
        self.proc = ctx.Process(target=_serve, args=args, name="dbql-logger", daemon=True)
        self.proc.start()
        self.rows: list[tuple] = []
        self.sent = time.monotonic()

    def row(self, row: tuple) -> None:
        self.rows.append(row)
        if time.monotonic() - self.sent >= BATCH_SECONDS:
            self._put("rows", self.rows)

    def _put(self, method: str, *args: Any) -> None:
        if method != "rows" and self.rows:
            self._put("rows", self.rows)
        if not self.proc.is_alive():
            raise RuntimeError(f"the tracker process ended (exit code {self.proc.exitcode})")
        self.q.put((method, args))
        self.rows, self.sent = [] if method == "rows" else self.rows, time.monotonic()

    def dsmc(self, rows: Sequence[Mapping[str, Any]]) -> None:
        self._put("dsmc", [dict(r) for r in rows])

    def close(self, status: str = "complete") -> None:
        if status != "failed":
            self._put("close", status)
            self.proc.join(CLOSE_SECONDS)
        self.q.close()
        if self.proc.is_alive():
            self.proc.kill()
            raise TimeoutError(f"the trackers' last writes took more than {CLOSE_SECONDS:g} s; stopped")
