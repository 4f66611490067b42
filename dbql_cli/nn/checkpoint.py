"""Checkpoints (docs/run-directory.md): the network's spec and ``state_dict`` in
``torch.save``'s format (``torch.load(weights_only=True)`` reads it), written without torch
(a numba run never imports it); reading imports it."""

from __future__ import annotations

import io
import struct
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_write_bytes
from ..errors import DbqlError

FORMAT = "dbql-checkpoint/1"
REQUIRED_KEYS = tuple(
    "format episode global_step wall_time agent network gamma state_dict feature_names env".split()
)


def checkpoint_name(episode: int) -> str:
    return f"ckpt_{episode:07d}.pt"


def make_checkpoint(
    *,
    episode: int,
    global_step: int,
    wall_time: float,
    agent: str,
    network: dict[str, Any],
    gamma: float,
    state: Mapping[str, Any],
    feature_names: list[str],
    env: dict[str, Any],
    **extra: Any,
) -> dict[str, Any]:
    """The checkpoint dict of docs/run-directory.md; ``state``'s arrays or tensors are copied."""
    return {
        "format": FORMAT,
        "episode": int(episode),
        "global_step": int(global_step),
        "wall_time": float(wall_time),
        "agent": str(agent),
        "network": dict(network),
        "gamma": float(gamma),
        "state_dict": {k: _numpy(v) for k, v in state.items()},
        "feature_names": list(feature_names),
        "env": env,
        **extra,
    }


def save_checkpoint(path: Path | str, checkpoint: dict[str, Any]) -> None:
    """Write atomically: a reader (or a kill) never sees a partial file."""
    atomic_write_bytes(path, torch_file_bytes(checkpoint))


def _numpy(value: Any) -> np.ndarray:
    if hasattr(value, "detach"):  # a tensor: torch is loaded already
        return value.detach().cpu().numpy().copy()
    return np.array(value, copy=True)


# torch.save's format (https://pytorch.org/docs/stable/notes/serialization.html): a zip of a
# protocol-2 pickle (tensors as ``_rebuild_tensor_v2`` of persistent storage ids) and each
# storage's bytes, 64-byte aligned. The pickle is written opcode by opcode: the stdlib
# pickler would import torch to name its globals.
_DTYPES = "float32 float64 float16 int64 int32 int16 int8 uint8 bool".split()
_STORAGE_TYPES = dict(zip(_DTYPES, "Float Double Half Long Int Short Char Byte Bool".split()))


def torch_file_bytes(obj: Any) -> bytes:
    """``obj`` (containers, scalars, str, None, arrays as tensors) as ``torch.save`` would write it."""
    storages: list[np.ndarray] = []
    pickled = b"\x80\x02" + _pickle(obj, storages) + b"."
    buffer = io.BytesIO()
    with zipfile.ZipFile(buffer, "w", zipfile.ZIP_STORED) as archive:
        _add(archive, "archive/data.pkl", pickled)
        _add(archive, "archive/byteorder", b"little")
        for key, array in enumerate(storages):
            _add(archive, f"archive/data/{key}", array.tobytes(), offset=buffer.tell())
        _add(archive, "archive/version", b"3\n")
    return buffer.getvalue()


def _add(archive: zipfile.ZipFile, name: str, data: bytes, offset: int | None = None) -> None:
    info = zipfile.ZipInfo(name, date_time=(1980, 1, 1, 0, 0, 0))
    if offset is not None:  # tensor data starts 64-byte aligned (as torch's, for mmap)
        pad = -(offset + 30 + len(name.encode()) + 4) % 64
        info.extra = struct.pack("<HH", 0xD935, pad) + bytes(pad)
    archive.writestr(info, data)


def _text(value: str) -> bytes:
    data = value.encode()
    return b"X" + struct.pack("<I", len(data)) + data


def _global(module: str, name: str) -> bytes:
    return b"c" + module.encode() + b"\n" + name.encode() + b"\n"


def _pickle(obj: Any, storages: list[np.ndarray]) -> bytes:
    if obj is None:
        return b"N"
    if isinstance(obj, np.generic):  # a NumPy scalar is stored as the Python value
        return _pickle(obj.item(), storages)
    if isinstance(obj, bool):
        return b"\x88" if obj else b"\x89"
    if isinstance(obj, int):
        if -(2**31) <= obj < 2**31:
            return b"J" + struct.pack("<i", obj)
        data = obj.to_bytes((obj.bit_length() + 8) // 8, "little", signed=True)
        return b"\x8a" + bytes([len(data)]) + data
    if isinstance(obj, float):
        return b"G" + struct.pack(">d", obj)
    if isinstance(obj, str):
        return _text(obj)
    if isinstance(obj, dict):
        items = b"".join(_pickle(k, storages) + _pickle(v, storages) for k, v in obj.items())
        return b"}(" + items + b"u"
    if isinstance(obj, list):
        return b"](" + b"".join(_pickle(v, storages) for v in obj) + b"e"
    if isinstance(obj, tuple):
        return b"(" + b"".join(_pickle(v, storages) for v in obj) + b"t"
    if isinstance(obj, np.ndarray) and obj.dtype.name in _STORAGE_TYPES:
        array = np.require(obj, obj.dtype.newbyteorder("<"), "C")
        storages.append(array)
        storage = _global("torch", _STORAGE_TYPES[obj.dtype.name] + "Storage") + _text(str(len(storages) - 1))
        pid = b"(" + _text("storage") + storage + _text("cpu") + _pickle(array.size, storages) + b"tQ"
        strides = tuple(int(np.prod(array.shape[i + 1 :])) for i in range(array.ndim))
        # _rebuild_tensor_v2(storage, offset 0, shape, strides, requires_grad False, OrderedDict())
        args = pid + _pickle(0, storages) + _pickle(tuple(array.shape), storages) + _pickle(strides, storages)
        hooks = _global("collections", "OrderedDict") + b")R"
        return _global("torch._utils", "_rebuild_tensor_v2") + b"(" + args + b"\x89" + hooks + b"tR"
    raise TypeError(f"a checkpoint cannot hold {type(obj).__name__}")


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Read a checkpoint file; a missing, corrupt or foreign file is a one-line DbqlError."""
    import torch

    path = Path(path)
    if not path.is_file():
        raise DbqlError(f"checkpoint {path} does not exist")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as exc:  # torch raises many types for corrupt files (pickle, zip, EOF)
        first = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise DbqlError(f"cannot read checkpoint {path}: {first}") from None
    if not isinstance(ckpt, dict) or ckpt.get("format") != FORMAT:
        raise DbqlError(f"{path} is not a dbql checkpoint (expected format {FORMAT})")
    missing = [k for k in REQUIRED_KEYS if k not in ckpt]
    if missing:
        raise DbqlError(f"checkpoint {path} lacks {', '.join(missing)}")
    return ckpt


def network_from_checkpoint(checkpoint: dict[str, Any]) -> Any:
    """The online network of a checkpoint as a torch module in eval mode (NoisyNet: its μ)."""
    from .modules import network_from_state

    try:
        return network_from_state(checkpoint["network"], checkpoint["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise DbqlError(
            f"checkpoint weights do not match its network spec: {str(exc).splitlines()[0]}"
        ) from None
