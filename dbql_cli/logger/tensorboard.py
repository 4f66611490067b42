"""``logger=tensorboard``: event files in ``<run dir>/tb/``, one event per episode, written
with the tensorboard package's record writer (its ``EventFileWriter`` without the writer
thread, whose hand-over cost twice the write); the composed config as hparams. ``dbql dsmc``
adds a file there."""

from __future__ import annotations

import itertools
import os
import socket
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tensorboard.compat.proto.event_pb2 import Event
from tensorboard.compat.proto.summary_pb2 import Summary
from tensorboard.summary.writer.record_writer import RecordWriter

from . import Tracker, flatten

DIR = "tb"
_files = itertools.count()
FLUSH_SECONDS = 2.0


class TensorBoardTracker(Tracker):
    name = "tensorboard"

    def __init__(self, run_dir: Path, cfg: Mapping[str, Any], attach: bool = False) -> None:
        path = Path(run_dir) / DIR
        path.mkdir(parents=True, exist_ok=True)  # named as EventFileWriter names its files
        name = (
            f"events.out.tfevents.{int(time.time()):010d}.{socket.gethostname()}.{os.getpid()}.{next(_files)}"
        )
        self.writer = RecordWriter(open(path / name, "wb"))  # noqa: SIM115 (closed by close())
        self.flushed = time.monotonic()
        self.add_event(Event(wall_time=time.time(), file_version="brain.Event:2"))
        if not attach:
            from tensorboard.plugins.hparams.summary_v2 import hparams_pb

            hparams = {
                k: v if isinstance(v, bool | int | float | str) else str(v) for k, v in flatten(cfg).items()
            }
            self.add_event(Event(wall_time=time.time(), summary=hparams_pb(hparams)))

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        values = [Summary.Value(tag=k, simple_value=v) for k, v in metrics.items()]
        self.add_event(Event(wall_time=time.time(), step=step, summary=Summary(value=values)))

    def add_event(self, event: Event) -> None:
        self.writer.write(event.SerializeToString())
        if time.monotonic() - self.flushed >= FLUSH_SECONDS:  # for TensorBoard watching live
            self.writer.flush()
            self.flushed = time.monotonic()

    def close(self, status: str = "complete") -> None:
        self.writer.close()
