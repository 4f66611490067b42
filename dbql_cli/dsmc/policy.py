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

    DBQL: argmax_a Σ p·[r + γ·V(s')], V(terminal) = 0; DQN: the masked argmax of Q, or with
    ``"masked": false`` (``agent.mask=false``) the argmax over all actions, which may be
    unavailable (dsmc/selfloops.py). Ties go to the first action.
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

        def act(states: np.ndarray) -> np.ndarray:
            return greedy_actions(states, value, model, gamma)

    else:
        use_mask = bool(checkpoint["network"].get("masked", True))

        def act(states: np.ndarray) -> np.ndarray:
            q, mask = outputs(states), model.masks(states)
            masked = np.where(mask, q, -math.inf) if use_mask else q
            return np.where(mask.any(axis=1), masked.argmax(axis=1), -1)

    def policy(states: np.ndarray) -> np.ndarray:
        states = np.asarray(states, dtype=np.int64)
        parts = [act(states[i : i + chunk]) for i in range(0, states.size, chunk)]
        return np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)

    return policy
