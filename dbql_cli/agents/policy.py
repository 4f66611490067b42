"""Checkpoints (docs/run-directory.md) and the greedy policy of a saved network.

This is the API ``dbql dsmc`` uses: :func:`load_checkpoint` and :func:`greedy_policy`.
"""

from __future__ import annotations

import io
import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import torch

from ..atomic import atomic_write_bytes
from ..errors import DbqlError
from .networks import build_network, mean_network
from .targets import greedy_actions, value_function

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
#: Agents whose network is a state-value network acting through the transition function.
VALUE_AGENTS = ("dbql_s", "dbql", "dbql_dp", "dbql_m")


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
    net: torch.nn.Module,
    feature_names: list[str],
    env: dict[str, Any],
    **extra: Any,
) -> dict[str, Any]:
    """The checkpoint dict of docs/run-directory.md (plain types and tensors only, so that
    ``torch.load(weights_only=True)`` reads it)."""
    return {
        "format": FORMAT,
        "episode": int(episode),
        "global_step": int(global_step),
        "wall_time": float(wall_time),
        "agent": str(agent),
        "network": dict(network),
        "gamma": float(gamma),
        "state_dict": {k: v.detach().clone() for k, v in net.state_dict().items()},
        "feature_names": list(feature_names),
        "env": env,
        **extra,
    }


def save_checkpoint(path: Path | str, checkpoint: dict[str, Any]) -> None:
    """Write atomically: a reader (or a kill) never sees a partial file."""
    buffer = io.BytesIO()
    torch.save(checkpoint, buffer)
    atomic_write_bytes(path, buffer.getvalue())


def load_checkpoint(path: Path | str) -> dict[str, Any]:
    """Read a checkpoint file; a missing, corrupt or foreign file is a one-line DbqlError."""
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


def network_from_checkpoint(checkpoint: dict[str, Any]) -> torch.nn.Module:
    """The online network of a checkpoint, in eval mode; for a NoisyNet checkpoint the
    plain MLP of its mean weights μ (evaluation, greedy policies and dsmc use μ)."""
    net = build_network(checkpoint["network"])
    try:
        net.load_state_dict(checkpoint["state_dict"])
    except RuntimeError as exc:
        raise DbqlError(
            f"checkpoint weights do not match its network spec: {str(exc).splitlines()[0]}"
        ) from None
    return mean_network(net).eval()


def greedy_policy(checkpoint: dict[str, Any], model) -> Callable[[np.ndarray], np.ndarray]:
    """state indices → greedy actions (-1 for states without actions), batched, no grad.

    DBQL agents act through the transition function, argmax_a Σ p·[r + γ·V(s')] with
    V(terminal) = 0; DQN by the masked argmax of Q. Ties go to the first available action.
    A DQN trained with ``agent.mask=false`` (network entry ``"masked": false``) acts by the
    argmax over all actions, which may be unavailable: dsmc evaluates such an action as
    momba.gym steps it, a self-loop (dsmc/stuck.py).
    """
    if list(checkpoint["feature_names"]) != list(model.feature_names):
        raise DbqlError(
            "the checkpoint's observation layout does not match the model's "
            f"({len(checkpoint['feature_names'])} vs {len(model.feature_names)} features)"
        )
    net = network_from_checkpoint(checkpoint)
    gamma = float(checkpoint["gamma"])
    chunk = 1 << 15  # bounds memory of the successor gather on whole-model calls

    if checkpoint["network"]["kind"] == "value":
        value = value_function(net, model)

        def policy(states: np.ndarray) -> np.ndarray:
            states = np.asarray(states, dtype=np.int64)
            parts = [
                greedy_actions(states[i : i + chunk], value, model, gamma)
                for i in range(0, states.size, chunk)
            ]
            return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

        return policy

    use_mask = bool(checkpoint["network"].get("masked", True))

    def q_policy(states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.int64)
        out = np.full(states.size, -1, dtype=np.int64)
        for i in range(0, states.size, chunk):
            s = states[i : i + chunk]
            with torch.no_grad():
                q = net(torch.from_numpy(np.ascontiguousarray(model.observe(s), dtype=np.float32))).numpy()
            mask = model.masks(s)
            masked = np.where(mask, q, -math.inf) if use_mask else q
            out[i : i + chunk] = np.where(mask.any(axis=1), masked.argmax(axis=1), -1)
        return out

    return q_policy
