"""torch modules of the networks in :mod:`.networks` (the ``torch`` implementation and the
checkpoints' format); imported only where torch is used."""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from .networks import NOISE_BUFFERS, NOISY_PARAMETERS, layer_sizes, mean_parameters, plain_spec


class NoisyLinear(nn.Module):
    """Factorized Gaussian noisy linear layer (:mod:`.networks`); the owner resamples its noise
    buffers. In eval mode it uses μ only."""

    def __init__(self, in_features: int, out_features: int) -> None:
        super().__init__()
        self.in_features, self.out_features = int(in_features), int(out_features)
        self.weight_mu = nn.Parameter(torch.zeros(out_features, in_features))
        self.bias_mu = nn.Parameter(torch.zeros(out_features))
        self.weight_sigma = nn.Parameter(torch.zeros(out_features, in_features))
        self.bias_sigma = nn.Parameter(torch.zeros(out_features))
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return nn.functional.linear(x, self.weight_mu, self.bias_mu)
        weight = self.weight_mu + self.weight_sigma * torch.outer(self.eps_out, self.eps_in)
        bias = self.bias_mu + self.bias_sigma * self.eps_out
        return nn.functional.linear(x, weight, bias)


def build_network(spec: dict[str, Any]) -> nn.Sequential:
    """The module a spec describes (zero weights: load a ``state_dict`` into it)."""
    sizes = layer_sizes(spec)
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        layers.append(NoisyLinear(fan_in, fan_out) if spec.get("noisy") else nn.Linear(fan_in, fan_out))
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def aliasing_network(
    spec: dict[str, Any], params: dict[str, np.ndarray], tensors: dict[str, nn.Parameter] | None = None
) -> nn.Sequential:
    """:func:`build_network` sharing memory with ``params`` (in-place updates are seen both ways);
    ``tensors``: the ``nn.Parameter`` objects to use (e.g. an optimizer's), by name."""
    net = build_network(spec)
    for name, module in net.named_children():
        if isinstance(module, nn.ReLU):
            continue
        own = NOISY_PARAMETERS if isinstance(module, NoisyLinear) else ("weight", "bias")
        for attr in own:
            key = f"{name}.{attr}"
            tensor = tensors[key] if tensors is not None else nn.Parameter(torch.from_numpy(params[key]))
            setattr(module, attr, tensor)
        if isinstance(module, NoisyLinear):
            for buffer in NOISE_BUFFERS:
                setattr(module, buffer, torch.from_numpy(params[f"{name}.{buffer}"]))
    return net


def state_dict_tensors(params: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
    """Copies of ``params`` as tensors (a checkpoint's ``state_dict``)."""
    return {name: torch.from_numpy(np.array(a, copy=True)) for name, a in params.items()}


def network_from_state(spec: dict[str, Any], state: dict[str, Any]) -> nn.Sequential:
    """The plain module of a checkpoint's network in eval mode (a noisy one's μ)."""
    net = build_network(spec)
    net.load_state_dict({k: torch.as_tensor(v) for k, v in state.items()})
    if not spec.get("noisy"):
        return net.eval()
    arrays = {k: v.detach().numpy() for k, v in net.state_dict().items()}
    plain = build_network(plain_spec(spec))
    plain.load_state_dict(state_dict_tensors(mean_parameters(spec, arrays)))
    return plain.eval()
