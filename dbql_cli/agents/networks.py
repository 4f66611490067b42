"""The one network of all agents (spec §3): an MLP, 2 × 64 ReLU, trained with Adam.

A network is described by a small JSON-able *spec* (stored in every checkpoint), so that
``build_network(spec)`` rebuilds it for loading without knowing which agent trained it.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn


def network_spec(
    kind: str, in_features: int, out_features: int, hidden: Sequence[int] = (64, 64), noisy: bool = False
) -> dict[str, Any]:
    """The checkpoint's ``network`` entry: ``kind`` is ``"value"`` (V(s)) or ``"q"`` (Q(s, ·))."""
    if kind not in ("value", "q"):
        raise ValueError(f"network kind {kind!r}; allowed: value, q")
    return {
        "kind": kind,
        "in_features": int(in_features),
        "out_features": int(out_features),
        "hidden": [int(h) for h in hidden],
        "noisy": bool(noisy),
    }


def mlp(in_features: int, out_features: int, hidden: Sequence[int] = (64, 64)) -> nn.Sequential:
    """Linear → ReLU → … → Linear (no activation on the output)."""
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


def build_network(spec: dict[str, Any]) -> nn.Module:
    """The module a spec describes (fresh weights; load a ``state_dict`` into it)."""
    if spec.get("noisy"):
        raise ValueError("noisy networks are not available yet (exploration=noisynet)")
    return mlp(spec["in_features"], spec["out_features"], spec["hidden"])


@torch.no_grad()
def soft_update(
    target: nn.Module | list[torch.Tensor], online: nn.Module | list[torch.Tensor], tau: float
) -> None:
    """θ' ← τ·θ + (1 − τ)·θ' (spec §3 **fix**: the thesis's Alg. 1 line 20 is reversed).

    ``lerp_(θ, τ)`` computes θ' + τ·(θ − θ') in one fused kernel per tensor group. Pass
    parameter lists (cached by the caller) to skip walking the modules on every call.
    """
    targets = target if isinstance(target, list) else list(target.parameters())
    onlines = online if isinstance(online, list) else list(online.parameters())
    torch._foreach_lerp_(targets, onlines, tau)


@torch.no_grad()
def soft_update_flat(target: torch.Tensor, online: torch.Tensor, tau: float) -> None:
    """:func:`soft_update` of flat parameter tensors (``optim.FlatParameters``): one kernel,
    element for element the same ``lerp`` as the per-tensor one."""
    target.lerp_(online, tau)


def numpy_forward(net: nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    """The same MLP as a NumPy function on float32 inputs, for acting on one state at a
    time: torch's per-call overhead (~60 µs for 3 layers) dominates at ~10 input rows.

    It reads the parameters through NumPy views of the tensors, so it follows every
    in-place update (Adam steps, ``load_state_dict``) without copying.
    """
    layers = list(net.children()) if isinstance(net, nn.Sequential) else []
    if not layers or not all(isinstance(m, (nn.Linear, nn.ReLU)) for m in layers):
        return lambda x: net(torch.from_numpy(x)).detach().numpy()  # other kinds: torch
    weights = [
        (m.weight.detach().numpy(), m.bias.detach().numpy()) if isinstance(m, nn.Linear) else None
        for m in layers
    ]

    def forward(x: np.ndarray) -> np.ndarray:
        for wb in weights:
            x = np.maximum(x, 0.0) if wb is None else x @ wb[0].T + wb[1]
        return x

    return forward
