"""The greedy policy of a checkpoint (spec §6: no exploration noise), batched."""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Any

import numpy as np

from ..envs.bellman import greedy_actions
from ..errors import DbqlError
from ..nn.checkpoint import network_from_checkpoint


def greedy_policy(checkpoint: dict[str, Any], model) -> Callable[[np.ndarray], np.ndarray]:
    """state indices → greedy actions (-1 for states without actions), batched, no grad.

    DBQL agents act through the transition function, argmax_a Σ p·[r + γ·V(s')] with
    V(terminal) = 0; DQN by the masked argmax of Q. Ties go to the first available action.
    A DQN trained with ``agent.mask=false`` (network entry ``"masked": false``) acts by the
    argmax over all actions, which may be unavailable: dsmc evaluates such an action as
    momba.gym steps it, a self-loop (dsmc/selfloops.py).
    """
    import torch

    if list(checkpoint["feature_names"]) != list(model.feature_names):
        raise DbqlError(
            "the checkpoint's observation layout does not match the model's "
            f"({len(checkpoint['feature_names'])} vs {len(model.feature_names)} features)"
        )
    net = network_from_checkpoint(checkpoint)
    dtype = next(net.parameters()).dtype  # float32; float64 in exactness tests
    gamma = float(checkpoint["gamma"])
    chunk = 1 << 15  # bounds memory of the successor gather on whole-model calls

    def outputs(states: np.ndarray) -> np.ndarray:
        x = torch.from_numpy(np.ascontiguousarray(model.observe(states), dtype=np.float32)).to(dtype)
        with torch.no_grad():
            return net(x).double().numpy()

    if checkpoint["network"]["kind"] == "value":

        def value(states: np.ndarray) -> np.ndarray:
            return outputs(states)[:, 0] if states.size else np.zeros(0)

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
            q, mask = outputs(s), model.masks(s)
            masked = np.where(mask, q, -math.inf) if use_mask else q
            out[i : i + chunk] = np.where(mask.any(axis=1), masked.argmax(axis=1), -1)
        return out

    return q_policy
