"""``logger=tensorboard``: event files in ``<run dir>/tb/`` (the tensorboard package's writer,
one event per episode); the composed config as hparams. ``dbql dsmc`` adds a file there."""

from __future__ import annotations

import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

from tensorboard.compat.proto.event_pb2 import Event
from tensorboard.compat.proto.summary_pb2 import Summary
from tensorboard.summary.writer.event_file_writer import EventFileWriter

from . import Tracker, flatten

DIR = "tb"


class TensorBoardTracker(Tracker):
    name = "tensorboard"

    def __init__(self, run_dir: Path, cfg: Mapping[str, Any], attach: bool = False) -> None:
        self.writer = EventFileWriter(str(Path(run_dir) / DIR), max_queue_size=100, flush_secs=10)
        if not attach:
            from tensorboard.plugins.hparams.summary_v2 import hparams_pb

            hparams = {
                k: v if isinstance(v, bool | int | float | str) else str(v) for k, v in flatten(cfg).items()
            }
            self.writer.add_event(Event(wall_time=time.time(), summary=hparams_pb(hparams)))

    def log(self, step: int, metrics: Mapping[str, float]) -> None:
        values = [Summary.Value(tag=k, simple_value=v) for k, v in metrics.items()]
        self.writer.add_event(Event(wall_time=time.time(), step=step, summary=Summary(value=values)))

    def close(self, status: str = "complete") -> None:
        self.writer.close()
