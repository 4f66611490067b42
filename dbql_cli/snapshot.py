"""Incremental resume snapshots: a run's cost of saving its state stays bounded as it grows.

``resume/state.pt`` is a small manifest (a pickle) of the state tree, large arrays and
:class:`AppendOnly` lists replaced by content-addressed chunks in ``resume/chunks/``; a
save writes only new chunks. Ordered writes keep a valid snapshot at any SIGKILL: new
chunks first, then the manifest (each atomically), only then deletions.
"""

from __future__ import annotations

import hashlib
import pickle
import sys
from pathlib import Path
from typing import Any

import numpy as np

from .atomic import atomic_write_bytes
from .errors import DbqlError

FORMAT = "dbql-resume/2"
LEGACY_FORMAT = "dbql-resume/1"  # one torch.save of the whole state (read, never written)
_ZIP_MAGIC = b"PK\x03\x04"  # manifests before 0.2 were torch.save files (read, never written)
BLOCK_BYTES = 1 << 20
#: Arrays smaller than this stay inline in the manifest (network weights, RNG states, ...).
MIN_CHUNKED_BYTES = 64 << 10
_REF = "__dbql_chunked__"


class AppendOnly:
    """A list that only grows at its end (logged rows): a snapshot stores only the new items."""

    def __init__(self, items: list) -> None:
        self.items = items


class SnapshotStore:
    """Reads and writes the incremental snapshot of one run directory."""

    def __init__(self, directory: Path | str, manifest_name: str = "state.pt") -> None:
        self.dir = Path(directory)
        self.manifest = self.dir / manifest_name
        self.chunks = self.dir / "chunks"
        # What the manifest on disk names: {list path: (length, [(chunk, count), ...])}.
        self._lists: dict[tuple, tuple[int, list[tuple[str, int]]]] = {}
        #: bytes of chunks written by the last :meth:`save` (new data only)
        self.last_written = 0

    def exists(self) -> bool:
        return self.manifest.is_file()

    def save(self, state: dict[str, Any]) -> None:
        """Replace the snapshot by ``state``, writing only chunks not already on disk."""
        self.last_written = 0
        self.chunks.mkdir(parents=True, exist_ok=True)
        # During a save: the chunks on disk, those the new manifest names, its lists.
        self._present = {p.name for p in self.chunks.iterdir() if not p.name.startswith(".")}
        self._referenced: set[str] = set()
        self._new_lists: dict[tuple, tuple[int, list[tuple[str, int]]]] = {}
        tree = self._encode(state, ())
        # pickle, not torch.save: a numba run never imports torch (2 s of its start-up)
        atomic_write_bytes(self.manifest, pickle.dumps({"format": FORMAT, "state": tree}, protocol=4))
        self._lists = self._new_lists
        for name in self._present - self._referenced:  # only now: the old manifest no longer needs them
            (self.chunks / name).unlink(missing_ok=True)

    def _write_chunk(self, data: bytes | memoryview) -> str:
        name = hashlib.sha1(data).hexdigest()
        if name not in self._present:
            atomic_write_bytes(self.chunks / name, bytes(data))
            self._present.add(name)
            self.last_written += len(data)
        self._referenced.add(name)
        return name

    def _encode(self, obj: Any, path: tuple) -> Any:
        if isinstance(obj, dict):
            return {k: self._encode(v, (*path, k)) for k, v in obj.items()}
        if isinstance(obj, (list, tuple)) and type(obj) in (list, tuple):
            items = [self._encode(v, (*path, i)) for i, v in enumerate(obj)]
            return items if isinstance(obj, list) else tuple(items)
        if isinstance(obj, AppendOnly):
            return self._encode_list(obj.items, path)
        torch = sys.modules.get("torch")  # a tensor exists only if torch was imported
        if torch is not None and isinstance(obj, torch.Tensor) and obj.device.type == "cpu":
            if obj.numel() * obj.element_size() >= MIN_CHUNKED_BYTES:
                return self._encode_array(obj.detach().numpy(), tensor=True)
        if isinstance(obj, np.ndarray) and obj.dtype != object and obj.nbytes >= MIN_CHUNKED_BYTES:
            return self._encode_array(obj, tensor=False)
        return obj

    def _encode_array(self, array: np.ndarray, tensor: bool) -> dict:
        flat = memoryview(np.ascontiguousarray(array).reshape(-1).view(np.uint8))
        blocks = [self._write_chunk(flat[i : i + BLOCK_BYTES]) for i in range(0, len(flat), BLOCK_BYTES)]
        return {
            _REF: "array",
            "dtype": array.dtype.str,
            "shape": list(array.shape),
            "blocks": blocks,
            "tensor": tensor,
        }

    def _encode_list(self, items: list, path: tuple) -> dict:
        length, chunks = self._lists.get(path, (0, []))
        if len(items) < length:  # not appended to after all: start over
            length, chunks = 0, []
        chunks = list(chunks)
        if len(items) > length:
            data = pickle.dumps(list(items[length:]), protocol=4)
            chunks.append((self._write_chunk(data), len(items) - length))
        self._referenced.update(name for name, _ in chunks)
        self._new_lists[path] = (len(items), chunks)
        return {_REF: "list", "chunks": chunks}

    def load(self) -> dict[str, Any]:
        """The saved state; a missing, corrupt or foreign snapshot is a one-line DbqlError."""
        try:
            with open(self.manifest, "rb") as file:
                if file.read(4) == _ZIP_MAGIC:
                    import torch

                    snap = torch.load(self.manifest, map_location="cpu", weights_only=False)  # our own
                else:
                    file.seek(0)
                    snap = pickle.load(file)  # our own file, as torch.load(weights_only=False) was
        except Exception as exc:
            first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
            raise DbqlError(f"cannot read resume snapshot {self.manifest}: {first}") from None
        if isinstance(snap, dict) and snap.get("format") == LEGACY_FORMAT:
            return snap
        if not isinstance(snap, dict) or snap.get("format") != FORMAT:
            raise DbqlError(f"{self.manifest} is not a dbql resume snapshot")
        lists: dict[tuple, tuple[int, list[tuple[str, int]]]] = {}
        state = self._decode(snap["state"], (), lists)
        self._lists = lists  # the next save appends to what is on disk
        return state

    def _read_chunk(self, name: str) -> bytes:
        try:
            return (self.chunks / name).read_bytes()
        except OSError:
            raise DbqlError(
                f"resume snapshot {self.manifest} is incomplete: chunk {name} is missing"
            ) from None

    def _decode(self, obj: Any, path: tuple, lists: dict) -> Any:
        if isinstance(obj, dict) and obj.get(_REF) == "array":
            data = b"".join(self._read_chunk(name) for name in obj["blocks"])
            array = np.frombuffer(data, dtype=np.dtype(obj["dtype"])).reshape(obj["shape"]).copy()
            if obj["tensor"]:
                import torch

                return torch.from_numpy(array)
            return array
        if isinstance(obj, dict) and obj.get(_REF) == "list":
            items: list = []
            for name, _ in obj["chunks"]:
                items.extend(pickle.loads(self._read_chunk(name)))
            lists[path] = (len(items), [tuple(c) for c in obj["chunks"]])
            return items
        if isinstance(obj, dict):
            return {k: self._decode(v, (*path, k), lists) for k, v in obj.items()}
        if type(obj) in (list, tuple):
            items = [self._decode(v, (*path, i), lists) for i, v in enumerate(obj)]
            return items if isinstance(obj, list) else tuple(items)
        return obj
