"""Checkpoints (docs/run-directory.md): the trained network's spec and ``state_dict`` as a
``torch.save`` file that ``torch.load(weights_only=True)`` reads, whichever implementation
trained it. torch is imported when a checkpoint is written or read, not before."""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from ..atomic import atomic_write_bytes
from ..errors import DbqlError

FORMAT = "dbql-checkpoint/1"
REQUIRED_KEYS = (
    "format",
    "episode",
    "global_step",
    "wall_time",
    "agent",
    "network",
    "gamma",
    "state_dict",
    "feature_names",
    "env",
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
    """The checkpoint dict of docs/run-directory.md; ``state`` maps parameter names to
    arrays or tensors (copied; plain types and tensors only, for ``weights_only=True``)."""
    import torch

    return {
        "format": FORMAT,
        "episode": int(episode),
        "global_step": int(global_step),
        "wall_time": float(wall_time),
        "agent": str(agent),
        "network": dict(network),
        "gamma": float(gamma),
        "state_dict": {
            k: v.detach().clone() if isinstance(v, torch.Tensor) else torch.from_numpy(np.array(v, copy=True))
            for k, v in state.items()
        },
        "feature_names": list(feature_names),
        "env": env,
        **extra,
    }


def save_checkpoint(path: Path | str, checkpoint: dict[str, Any]) -> None:
    """Write atomically: a reader (or a kill) never sees a partial file."""
    import torch

    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    atomic_write_bytes(path, buffer.getvalue())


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
    """The online network of a checkpoint as a torch module in eval mode; for a NoisyNet
    checkpoint the plain MLP of its mean weights μ (evaluation and dsmc use μ)."""
    from .modules import network_from_state

    try:
        return network_from_state(checkpoint["network"], checkpoint["state_dict"])
    except (RuntimeError, KeyError) as exc:
        raise DbqlError(
            f"checkpoint weights do not match its network spec: {str(exc).splitlines()[0]}"
        ) from None
