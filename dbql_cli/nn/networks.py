"""The networks (spec §3): MLPs described by a JSON-able *spec*, their float32 parameters
named as torch's ``state_dict`` (no torch needed). With ``spec["noisy"]`` every layer is
factorized Gaussian noisy (Fortunato et al. 2018, §3.2): y = (μ_w + σ_w ⊙ ε_w) x + μ_b +
σ_b ⊙ ε_b, ε_w = f(ε_out) ⊗ f(ε_in), ε_b = f(ε_out), f(x) = sgn(x)·√|x|. Init as torch's
``nn.Linear``: μ ~ U(−1/√p, 1/√p) for fan-in p, σ = σ0/√p.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

#: names of a noisy layer's trained parameters (torch's order) and of its noise buffers
NOISY_PARAMETERS = ("weight_mu", "bias_mu", "weight_sigma", "bias_sigma")
NOISE_BUFFERS = ("eps_in", "eps_out")


def network_spec(
    kind: str,
    in_features: int,
    out_features: int,
    hidden: Sequence[int] = (64, 64),
    noisy: bool = False,
    sigma0: float = 0.5,
) -> dict[str, Any]:
    """The checkpoint's ``network`` entry; ``kind``: ``"value"`` (V(s)), ``"q"`` (Q(s, ·)) or ``"mlp"``."""
    if kind not in ("value", "q", "mlp"):
        raise ValueError(f"network kind {kind!r}; allowed: value, q, mlp")
    spec = {
        "kind": kind,
        "in_features": int(in_features),
        "out_features": int(out_features),
        "hidden": [int(h) for h in hidden],
        "noisy": bool(noisy),
    }
    if noisy:
        spec["sigma0"] = float(sigma0)
    return spec


def layer_sizes(spec: dict[str, Any]) -> list[int]:
    return [spec["in_features"], *spec["hidden"], spec["out_features"]]


def layer_names(spec: dict[str, Any]) -> list[str]:
    """The ``nn.Sequential`` index of every linear layer (ReLUs sit in between)."""
    return [str(2 * i) for i in range(len(layer_sizes(spec)) - 1)]


def parameter_names(spec: dict[str, Any]) -> list[str]:
    """The trained parameters, in torch's ``parameters()`` order."""
    own = NOISY_PARAMETERS if spec.get("noisy") else ("weight", "bias")
    return [f"{layer}.{name}" for layer in layer_names(spec) for name in own]


def init_parameters(spec: dict[str, Any], rng: np.random.Generator) -> dict[str, np.ndarray]:
    """Fresh parameters (and zero noise buffers) of ``spec``, in ``state_dict`` order."""
    sizes, noisy = layer_sizes(spec), bool(spec.get("noisy"))
    params: dict[str, np.ndarray] = {}
    for layer, fan_in, fan_out in zip(layer_names(spec), sizes[:-1], sizes[1:]):
        bound = 1.0 / np.sqrt(fan_in)
        weight = rng.uniform(-bound, bound, (fan_out, fan_in)).astype(np.float32)
        bias = rng.uniform(-bound, bound, fan_out).astype(np.float32)
        if not noisy:
            params[f"{layer}.weight"], params[f"{layer}.bias"] = weight, bias
            continue
        sigma = np.float32(spec.get("sigma0", 0.5) * bound)
        params[f"{layer}.weight_mu"], params[f"{layer}.bias_mu"] = weight, bias
        params[f"{layer}.weight_sigma"] = np.full((fan_out, fan_in), sigma, np.float32)
        params[f"{layer}.bias_sigma"] = np.full(fan_out, sigma, np.float32)
        params[f"{layer}.eps_in"] = np.zeros(fan_in, np.float32)
        params[f"{layer}.eps_out"] = np.zeros(fan_out, np.float32)
    return params


def resample_noise(params: dict[str, np.ndarray], rng: np.random.Generator) -> None:
    """A new noise sample for every noisy layer, in place: one draw of standard normals through
    f, layer by layer ε_in then ε_out."""
    buffers = [a for name, a in params.items() if name.rsplit(".", 1)[-1] in NOISE_BUFFERS]
    if not buffers:
        return
    x = rng.standard_normal(sum(b.size for b in buffers), dtype=np.float32)
    for buffer, values in zip(buffers, views(np.sign(x) * np.sqrt(np.abs(x)), [b.shape for b in buffers])):
        buffer[:] = values


def views(flat: np.ndarray, shapes: Sequence[tuple[int, ...]]) -> list[np.ndarray]:
    """Consecutive views of ``flat`` with ``shapes``."""
    ends = np.cumsum([int(np.prod(shape)) for shape in shapes])
    return [part.reshape(shape) for part, shape in zip(np.split(flat, ends[:-1]), shapes)]


def mean_parameters(spec: dict[str, Any], params: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The plain MLP of a noisy network's mean weights μ (``params`` if plain)."""
    if not spec.get("noisy"):
        return params
    return {
        f"{layer}.{p}": params[f"{layer}.{p}_mu"] for layer in layer_names(spec) for p in ("weight", "bias")
    }


def plain_spec(spec: dict[str, Any]) -> dict[str, Any]:
    """``spec`` without noise (the network :func:`mean_parameters` describes)."""
    return {k: v for k, v in {**spec, "noisy": False}.items() if k != "sigma0"}
