"""Incremental resume snapshots (dbql_cli/snapshot.py) and the honest wall clock (issue 10 item 4)."""

from __future__ import annotations

import json
import os
import pickle
import time
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import torch

from dbql_cli import atomic, snapshot
from dbql_cli.agents.buffers import ReplayBuffer
from dbql_cli.errors import DbqlError
from dbql_cli.jobs import train_in_process
from dbql_cli.snapshot import BLOCK_BYTES, AppendOnly, SnapshotStore


def _state(buffer: ReplayBuffer, rows: list) -> dict:
    return {"buffer": buffer.state_dict(), "rows": AppendOnly(rows), "eps": 0.5, "rng": (3, (1, 2), None)}


def _assert_buffers_equal(a: ReplayBuffer, b: ReplayBuffer) -> None:
    assert (a.pos, a.size) == (b.pos, b.size)
    for name in a.data:
        assert a.data[name][: a.size].tobytes() == b.data[name][: b.size].tobytes()


def _chunk_names(store: SnapshotStore) -> set[str]:
    return {p.name for p in store.chunks.iterdir()}


def test_round_trip_of_a_generic_state_tree(tmp_path):
    rng = np.random.default_rng(0)
    state = {
        "big": rng.integers(0, 10**9, size=300_000),  # chunked (several blocks)
        "tensor": torch.from_numpy(rng.standard_normal(50_000).astype(np.float32)),  # chunked tensor
        "small": np.arange(5, dtype=np.float32),  # inline
        "nested": [{"x": (1, 2.5, "a")}, np.zeros((400, 300), dtype=np.float64)],
        "rows": AppendOnly([(i, float(i) / 3, bool(i % 2)) for i in range(1000)]),
        3: "int key",
    }
    store = SnapshotStore(tmp_path / "resume")
    store.save(state)
    assert len(_chunk_names(store)) > 3
    loaded = SnapshotStore(tmp_path / "resume").load()
    assert loaded["big"].dtype == state["big"].dtype and np.array_equal(loaded["big"], state["big"])
    assert isinstance(loaded["tensor"], torch.Tensor) and torch.equal(loaded["tensor"], state["tensor"])
    assert np.array_equal(loaded["small"], state["small"])
    assert loaded["nested"][0] == {"x": (1, 2.5, "a")} and loaded["nested"][1].shape == (400, 300)
    assert loaded["rows"] == state["rows"].items and loaded[3] == "int key"


def test_each_snapshot_writes_only_what_changed(tmp_path):
    buffer = ReplayBuffer(10**6, {"state": np.int64, "reward": np.float64})
    rows: list = []
    store = SnapshotStore(tmp_path / "resume")
    written = []
    for _ in range(6):  # 6 checkpoints, 100,000 new transitions and 1,000 rows each
        for i in range(100_000):
            buffer.add(state=len(buffer) + i, reward=0.5)
        rows.extend((len(rows) + i, 1.0) for i in range(1000))
        store.save(_state(buffer, rows))
        written.append(store.last_written)
    new_bytes = 100_000 * (8 + 8)
    # Bounded by the new data plus one partially filled block per array (plus the rows'
    # chunk), not by the size of the buffer (up to 9.6 MB here) or of the rows.
    assert all(w <= new_bytes + 2 * 2 * BLOCK_BYTES for w in written[1:])
    total = buffer.size * (8 + 8)
    assert written[-1] < 0.3 * total  # a whole-file snapshot would write all 9.6 MB again
    restored = ReplayBuffer(10**6, {"state": np.int64, "reward": np.float64})
    loaded = SnapshotStore(tmp_path / "resume").load()
    restored.load_state_dict(loaded["buffer"])
    _assert_buffers_equal(buffer, restored)
    assert loaded["rows"] == rows


def test_a_wrapped_circular_buffer_restores_exactly(tmp_path):
    capacity = 3 * BLOCK_BYTES // 8 + 123  # 3+ blocks of int64
    buffer = ReplayBuffer(capacity, {"state": np.int64, "done": np.bool_})
    store = SnapshotStore(tmp_path / "resume")
    value = 0
    for chunk in (capacity // 2, capacity // 2, capacity // 3, capacity):  # wraps twice
        for _ in range(chunk):
            buffer.add(state=value, done=value % 7 == 0)
            value += 1
        store.save({"buffer": buffer.state_dict()})
        restored = ReplayBuffer(capacity, {"state": np.int64, "done": np.bool_})
        restored.load_state_dict(SnapshotStore(tmp_path / "resume").load()["buffer"])
        _assert_buffers_equal(buffer, restored)
    assert buffer.size == capacity and buffer.pos != 0
    # Old blocks that no manifest names any more are deleted: the store stays one buffer big.
    on_disk = sum(p.stat().st_size for p in store.chunks.iterdir())
    assert on_disk <= buffer.data["state"].nbytes + buffer.data["done"].nbytes + 2 * BLOCK_BYTES


@pytest.mark.parametrize("fail_at", ["second chunk", "manifest"])
def test_a_write_killed_midway_leaves_the_previous_snapshot(tmp_path, monkeypatch, fail_at):
    buffer = ReplayBuffer(10**6, {"state": np.int64})
    rows: list = []
    for i in range(200_000):
        buffer.add(state=i)
    rows.extend(range(100))
    store = SnapshotStore(tmp_path / "resume")
    store.save(_state(buffer, rows))
    before = _chunk_names(store)
    expected = ReplayBuffer(10**6, {"state": np.int64})
    expected.load_state_dict(buffer.state_dict())

    for i in range(300_000):
        buffer.add(state=-i)
    rows.extend(range(100, 200))
    real_write, calls = atomic.atomic_write_bytes, []

    def dying_write(path, data):
        calls.append(path)
        is_manifest = Path(path).name == "state.pt"
        if (fail_at == "manifest" and is_manifest) or (fail_at == "second chunk" and len(calls) == 2):
            raise KeyboardInterrupt("killed")  # the process dies here
        real_write(path, data)

    monkeypatch.setattr(snapshot, "atomic_write_bytes", dying_write)
    with pytest.raises(KeyboardInterrupt):
        store.save(_state(buffer, rows))
    monkeypatch.setattr(snapshot, "atomic_write_bytes", real_write)

    loaded = SnapshotStore(tmp_path / "resume").load()  # a fresh process resuming
    restored = ReplayBuffer(10**6, {"state": np.int64})
    restored.load_state_dict(loaded["buffer"])
    _assert_buffers_equal(expected, restored)
    assert loaded["rows"] == list(range(100))
    assert before <= _chunk_names(store)  # the previous snapshot's chunks were kept
    # The resumed run's next snapshot appends to the loaded one and removes the orphans.
    resumed = SnapshotStore(tmp_path / "resume")
    resumed.load()
    resumed.save(_state(buffer, rows))
    referenced = _chunk_names(resumed)
    restored.load_state_dict(SnapshotStore(tmp_path / "resume").load()["buffer"])
    _assert_buffers_equal(buffer, restored)
    assert SnapshotStore(tmp_path / "resume").load()["rows"] == rows
    resumed.save(_state(buffer, rows))
    assert _chunk_names(resumed) == referenced and resumed.last_written == 0  # nothing new to write


def test_missing_chunk_or_foreign_file_is_a_one_line_error(tmp_path):
    store = SnapshotStore(tmp_path / "resume")
    store.save({"big": np.arange(100_000)})
    next(store.chunks.iterdir()).unlink()
    with pytest.raises(DbqlError, match="is incomplete: chunk .* is missing"):
        store.load()
    store.manifest.write_bytes(b"not a snapshot")
    with pytest.raises(DbqlError, match="cannot read resume snapshot"):
        store.load()
    torch.save({"format": "something else"}, store.manifest)
    with pytest.raises(DbqlError, match="is not a dbql resume snapshot"):
        store.load()


def test_legacy_whole_file_snapshots_are_still_read(tmp_path):
    store = SnapshotStore(tmp_path / "resume")
    store.dir.mkdir()
    torch.save({"format": snapshot.LEGACY_FORMAT, "episode": 7}, store.manifest)
    assert store.load()["episode"] == 7


def test_manifests_written_by_torch_save_are_still_read(tmp_path):
    # before 0.2 the manifest was a torch.save file; now it is a pickle (no torch needed)
    store = SnapshotStore(tmp_path / "resume")
    store.save({"eps": 0.5, "big": np.arange(20_000)})
    assert store.manifest.read_bytes()[:4] != b"PK\x03\x04"
    old = pickle.loads(store.manifest.read_bytes())
    torch.save(old, store.manifest)
    loaded = SnapshotStore(tmp_path / "resume").load()
    assert loaded["eps"] == 0.5 and np.array_equal(loaded["big"], np.arange(20_000))


# -- the honest wall clock ----------------------------------------------------------------


class FakeClock:
    """``time.perf_counter`` that ticks 1 µs per call, and ``os.fsync`` (every atomic file
    write of a run: checkpoints, snapshots, logs) that costs 100 fake seconds: the run's
    wall clock is deterministic, and any file write charged to it shows as ≥ 100 s."""

    WRITE = 100.0

    def __init__(self) -> None:
        self.now, self.writes = 0.0, 0
        self._fsync = os.fsync

    def perf_counter(self) -> float:
        self.now += 1e-6
        return self.now

    def fsync(self, fd: int) -> None:
        self._fsync(fd)
        self.now += self.WRITE
        self.writes += 1


def _fake_clock_run(tmp_path: Path, monkeypatch, name: str, *overrides: str) -> tuple[dict, FakeClock]:
    clock = FakeClock()
    with monkeypatch.context() as patch:
        patch.setattr(time, "perf_counter", clock.perf_counter)
        patch.setattr(atomic.os, "fsync", clock.fsync)
        summary = train_in_process(
            ["env=gridworld", "agent=dbql", "seed=1", "train.episodes=40", *overrides], tmp_path / name
        )
    return summary, clock


def test_wall_time_does_not_grow_with_the_checkpoint_frequency(tmp_path, monkeypatch):
    rare, rare_clock = _fake_clock_run(tmp_path, monkeypatch, "rare", "train.checkpoint_every_episodes=40")
    often, often_clock = _fake_clock_run(
        tmp_path, monkeypatch, "often", "train.checkpoint_every_episodes=1", "train.flush_every_seconds=1e-9"
    )
    assert often["checkpoints"] == 40 and rare["checkpoints"] == 1
    assert often_clock.writes > rare_clock.writes + 100  # ≥ 2 files per checkpoint + log flushes
    # Charged to the wall clock, each write would add 100 s; off the clock, the two runs'
    # training time is the same up to the clock's ticks of the extra bookkeeping.
    assert often["wall_time"] < FakeClock.WRITE
    assert often["wall_time"] == pytest.approx(rare["wall_time"], abs=0.01)
    # ... and the writes are accounted for separately.
    assert often["io_seconds"] >= FakeClock.WRITE * (often_clock.writes - 3)  # the last summary flush
    timers = json.loads((tmp_path / "often" / "timers.json").read_text())
    assert timers["totals"]["io"] >= FakeClock.WRITE * 40
    walls = pd.read_csv(tmp_path / "often" / "episodes.csv")["wall_time"].to_numpy()
    assert max(np.diff(walls)) < FakeClock.WRITE  # no episode's time includes a checkpoint


def test_seconds_budget_and_time_based_checkpoints_exclude_file_writes(tmp_path, monkeypatch):
    """A time budget buys the same training whatever the checkpoint cadence."""
    common = ["train.episodes=null", "train.seconds=0.02"]
    rare, _ = _fake_clock_run(tmp_path, monkeypatch, "rare", *common, "train.checkpoint_every_episodes=null")
    often, _ = _fake_clock_run(
        tmp_path, monkeypatch, "often", *common, "train.checkpoint_every_episodes=null",
        "train.checkpoint_every_seconds=0.001",
    )  # fmt: skip
    assert often["checkpoints"] > 5
    # A write charged to the clock would cost 100 fake seconds (no episode after the first
    # checkpoint). What stays on the clock is the bookkeeping around each checkpoint, ~3
    # clock reads (fake µs) of ~20 checkpoints: 1-2 of the ~40-tick episodes here.
    assert abs(often["episodes"] - rare["episodes"]) <= 2 and rare["episodes"] > 5
