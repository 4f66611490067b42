"""The one network of all agents (spec §3): an MLP, 2 × 64 ReLU, trained with Adam.

A network is described by a small JSON-able *spec* (stored in every checkpoint), so that
``build_network(spec)`` rebuilds it for loading without knowing which agent trained it.

With ``spec["noisy"]`` (exploration ``noisynet``) every linear layer is a factorized
Gaussian :class:`NoisyLinear` (Fortunato et al. 2018); :func:`mean_network` turns such a
network into the plain MLP of its mean weights μ (checkpoints are evaluated that way).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
import torch
from torch import nn

from .compiled import build_noisy_layer

#: one layer (and its ReLU) of a NumPy forward pass
Step = Callable[[np.ndarray], np.ndarray]


def network_spec(
    kind: str,
    in_features: int,
    out_features: int,
    hidden: Sequence[int] = (64, 64),
    noisy: bool = False,
    sigma0: float = 0.5,
) -> dict[str, Any]:
    """The checkpoint's ``network`` entry: ``kind`` is ``"value"`` (V(s)) or ``"q"`` (Q(s, ·));
    noisy networks also record their ``sigma0``."""
    if kind not in ("value", "q"):
        raise ValueError(f"network kind {kind!r}; allowed: value, q")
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


def scaled_noise(size: int, generator: torch.Generator) -> torch.Tensor:
    """f(x) = sgn(x)·√|x| of x ~ N(0, 1)^size (the factorization's noise transform)."""
    x = torch.randn(size, generator=generator)
    return x.sign() * x.abs().sqrt()


class NoisyLinear(nn.Module):
    """Factorized Gaussian noisy linear layer (Fortunato et al. 2018, §3.2):

        y = (μ_w + σ_w ⊙ ε_w) x + μ_b + σ_b ⊙ ε_b,   ε_w = f(ε_out) ⊗ f(ε_in),  ε_b = f(ε_out)

    with p = ``in_features`` + q = ``out_features`` Gaussian draws per sample instead of p·q.
    Init: μ ~ U(−1/√p, 1/√p) (torch's global RNG, like the plain layers), σ = σ0/√p.

    The noise is a buffer that changes only in :meth:`resample` (the agent decides when:
    once per learning step, and per decision with ``exploration.resample=decision``), so
    every forward pass between two
    resamples — e.g. all successors scored in one decision — uses the same sample. In
    eval mode the layer uses μ only.
    """

    def __init__(self, in_features: int, out_features: int, sigma0: float = 0.5) -> None:
        super().__init__()
        self.in_features, self.out_features = int(in_features), int(out_features)
        bound = 1.0 / math.sqrt(in_features)
        self.weight_mu = nn.Parameter(torch.empty(out_features, in_features).uniform_(-bound, bound))
        self.bias_mu = nn.Parameter(torch.empty(out_features).uniform_(-bound, bound))
        self.weight_sigma = nn.Parameter(torch.full((out_features, in_features), sigma0 * bound))
        self.bias_sigma = nn.Parameter(torch.full((out_features,), sigma0 * bound))
        # f(ε_in), f(ε_out): the factors of ε_w (persistent: a resume restores the sample).
        self.register_buffer("eps_in", torch.zeros(in_features))
        self.register_buffer("eps_out", torch.zeros(out_features))

    @torch.no_grad()
    def resample(self, generator: torch.Generator) -> None:
        """Draw a new noise sample in place (ε_in first, then ε_out)."""
        self.eps_in.copy_(scaled_noise(self.in_features, generator))
        self.eps_out.copy_(scaled_noise(self.out_features, generator))

    def weight_epsilon(self) -> torch.Tensor:
        return torch.outer(self.eps_out, self.eps_in)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        if not self.training:
            return nn.functional.linear(x, self.weight_mu, self.bias_mu)
        weight = torch.addcmul(self.weight_mu, self.weight_sigma, self.weight_epsilon())
        bias = torch.addcmul(self.bias_mu, self.bias_sigma, self.eps_out)
        return nn.functional.linear(x, weight, bias)


def mlp(in_features: int, out_features: int, hidden: Sequence[int] = (64, 64)) -> nn.Sequential:
    """Linear → ReLU → … → Linear (no activation on the output)."""
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [nn.Linear(width, h), nn.ReLU()]
        width = h
    layers.append(nn.Linear(width, out_features))
    return nn.Sequential(*layers)


def noisy_mlp(
    in_features: int, out_features: int, hidden: Sequence[int] = (64, 64), sigma0: float = 0.5
) -> nn.Sequential:
    """:func:`mlp` with :class:`NoisyLinear` layers (the output layer too, as in the paper)."""
    layers: list[nn.Module] = []
    width = in_features
    for h in hidden:
        layers += [NoisyLinear(width, h, sigma0), nn.ReLU()]
        width = h
    layers.append(NoisyLinear(width, out_features, sigma0))
    return nn.Sequential(*layers)


def build_network(spec: dict[str, Any]) -> nn.Module:
    """The module a spec describes (fresh weights; load a ``state_dict`` into it)."""
    if spec.get("noisy"):
        return noisy_mlp(spec["in_features"], spec["out_features"], spec["hidden"], spec.get("sigma0", 0.5))
    return mlp(spec["in_features"], spec["out_features"], spec["hidden"])


class NoiseSampler:
    """Resamples all noisy layers of one network with a single draw: one ``torch.randn``
    of Σ(p + q) values, f applied once in NumPy, written into the layers' ε buffers through
    NumPy views (with ``exploration.resample=decision`` this runs per decision, so it
    avoids ~6 small torch calls per layer). Layer order: ε_in, ε_out of each layer in turn.

    The draw goes into a preallocated tensor (``randn(out=…)``: the same values as a fresh
    ``randn``) and f is computed in place on it, so a resample allocates nothing."""

    def __init__(self, net: nn.Module, generator: torch.Generator) -> None:
        self.generator = generator
        self.views: list[np.ndarray] = []
        for module in net.modules():
            if isinstance(module, NoisyLinear):
                self.views += [module.eps_in.numpy(), module.eps_out.numpy()]
        self.total = sum(v.size for v in self.views)
        self._draw = torch.empty(self.total)
        self._x = self._draw.numpy()
        self._root = np.empty_like(self._x)
        bounds = np.cumsum([0] + [v.size for v in self.views])
        self._pieces = [(view, self._x[a:b]) for view, a, b in zip(self.views, bounds[:-1], bounds[1:])]

    def __call__(self) -> None:
        if not self.total:
            return
        torch.randn(self.total, generator=self.generator, out=self._draw)
        x, root = self._x, self._root
        # f(x) = sgn(x)·√|x|, the same two float32 operations as np.sign(x) * np.sqrt(np.abs(x))
        np.abs(x, out=root)
        np.sqrt(root, out=root)
        np.sign(x, out=x)
        x *= root
        for view, piece in self._pieces:
            view[:] = piece


def resample_noise(net: nn.Module, generator: torch.Generator) -> None:
    """New noise for every noisy layer of ``net`` (a no-op for plain networks)."""
    NoiseSampler(net, generator)()


def mean_network(net: nn.Module) -> nn.Module:
    """The plain MLP with the mean weights μ of a noisy network (``net`` itself if plain)."""
    if not any(isinstance(m, NoisyLinear) for m in net.modules()):
        return net
    layers: list[nn.Module] = []
    for m in net.children():
        if isinstance(m, NoisyLinear):
            # skip_init: no draw from torch's global RNG (training may call this mid-run).
            linear = nn.utils.skip_init(nn.Linear, m.in_features, m.out_features)
            with torch.no_grad():
                linear.weight.copy_(m.weight_mu)
                linear.bias.copy_(m.bias_mu)
            layers.append(linear)
        else:
            layers.append(m)
    return nn.Sequential(*layers)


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
    in-place update (Adam steps, ``load_state_dict``, noise resamples) without copying.
    A :class:`NoisyLinear` layer computes its noisy weight μ + σ⊙(ε_out ⊗ ε_in) for the
    current sample in factorized form, x·μᵀ + ((x⊙ε_in)·σᵀ)⊙ε_out, without building it.

    Each layer is one Python call that adds its bias (and applies a following ReLU) in
    place on its own fresh product: the same floating-point operations in the same order
    as ``x @ w.T + b`` and ``np.maximum(·, 0)``, without their temporaries (per call at a
    few rows, NumPy's overhead is the cost). A ReLU that follows no linear layer (e.g. a
    slice of a network) does not write into its input.
    """
    layers = list(net.children()) if isinstance(net, nn.Sequential) else []
    if not layers or not all(isinstance(m, (nn.Linear, nn.ReLU, NoisyLinear)) for m in layers):
        return lambda x: net(torch.from_numpy(x)).detach().numpy()  # other kinds: torch

    steps = _layer_steps(layers, _noisy_step)
    if len(steps) == 3:  # the agents' 2 × 64 MLP: no loop
        first, second, third = steps
        return lambda x: third(second(first(x)))

    def forward(x: np.ndarray) -> np.ndarray:
        for step in steps:
            x = step(x)
        return x

    return forward


def _view(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy()


def _layer_steps(layers: list[nn.Module], noisy_step: Callable[[NoisyLinear, bool], Step]) -> list[Step]:
    """One step per linear layer of an MLP (a following ReLU applied in place by it; a
    ReLU that follows no linear layer is a step that does not write into its input);
    ``noisy_step(layer, relu)`` makes the step of a :class:`NoisyLinear`."""
    steps: list[Step] = []
    i = 0
    while i < len(layers):
        m = layers[i]
        relu = i + 1 < len(layers) and isinstance(layers[i + 1], nn.ReLU) and not isinstance(m, nn.ReLU)
        if isinstance(m, nn.ReLU):
            steps.append(lambda x: np.maximum(x, 0.0))
        elif isinstance(m, nn.Linear):
            steps.append(_linear_step(_view(m.weight), _view(m.bias), relu))
        else:
            steps.append(noisy_step(m, relu))
        i += 2 if relu else 1
    return steps


class ActingForward:
    """:func:`numpy_forward` of a noisy MLP for acting, with each noisy layer's weights
    μ_w + σ_w⊙(ε_out ⊗ ε_in) and bias μ_b + σ_b⊙ε_out built once per noise sample and
    parameter update (torch's ``NoisyLinear.forward`` formula), so that every forward pass
    in between is a plain linear one (on firewire, where a decision rarely revisits a
    state, the factorized form made acting ~1.5× the plain network's cost).

    The owner calls :meth:`invalidate` whenever the weights or the noise change (the agent
    does it where it drops its greedy-action cache); the next call rebuilds them.
    """

    def __init__(self, net: nn.Sequential) -> None:
        self._rebuild: list[Callable[[], None]] = []
        self._built: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # noisy layer → (w, b)
        self._steps = _layer_steps(list(net.children()), self._built_noisy_step)
        self._stale = True
        # Every linear layer's (weight, bias) for acting, in order: NumPy views of a plain
        # layer's parameters, the built arrays of a noisy one (for the compiled acting rule).
        self._arrays = [
            a
            for m in net.children()
            if isinstance(m, (nn.Linear, NoisyLinear))
            for a in (self._built[id(m)] if isinstance(m, NoisyLinear) else (_view(m.weight), _view(m.bias)))
        ]

    def _built_noisy_step(self, m: NoisyLinear, relu: bool) -> Step:
        w = np.empty(tuple(m.weight_mu.shape), dtype=np.float32)
        b = np.empty(tuple(m.bias_mu.shape), dtype=np.float32)
        self._rebuild.append(_noisy_weights(m, w, b))
        self._built[id(m)] = (w, b)
        return _linear_step(w, b, relu)

    def invalidate(self) -> None:
        self._stale = True

    def weights(self) -> list[np.ndarray]:
        """(weight, bias) of every linear layer in order, as the next forward pass uses them
        (noisy ones built for the current sample)."""
        if self._stale:
            for rebuild in self._rebuild:
                rebuild()
            self._stale = False
        return self._arrays

    def __call__(self, x: np.ndarray) -> np.ndarray:
        self.weights()
        for step in self._steps:
            x = step(x)
        return x


def _noisy_weights(m: NoisyLinear, w: np.ndarray, b: np.ndarray) -> Callable[[], None]:
    """Writes μ_w + σ_w⊙(ε_out ⊗ ε_in) into ``w`` and μ_b + σ_b⊙ε_out into ``b``."""
    mu_w, sig_w, mu_b, sig_b = (_view(t) for t in (m.weight_mu, m.weight_sigma, m.bias_mu, m.bias_sigma))
    e_in, e_out = _view(m.eps_in), _view(m.eps_out)

    def rebuild() -> None:  # the same float32 operations in one kernel call (~1 µs, not ~9)
        build_noisy_layer(e_out, e_in, sig_w, mu_w, w, sig_b, mu_b, b)

    return rebuild


def acting_forward(net: nn.Module) -> Callable[[np.ndarray], np.ndarray]:
    """The forward pass an agent acts with: :class:`ActingForward` for a noisy MLP (its
    owner must call ``invalidate`` on every weight or noise change), else
    :func:`numpy_forward`."""
    if isinstance(net, nn.Sequential) and any(isinstance(m, NoisyLinear) for m in net):
        if all(isinstance(m, (nn.Linear, nn.ReLU, NoisyLinear)) for m in net):
            return ActingForward(net)
    return numpy_forward(net)


def _linear_step(w: np.ndarray, b: np.ndarray, relu: bool) -> Step:
    """x @ wᵀ + b (then ReLU), the bias added in place on the fresh product."""
    wt = w.T  # a view: follows in-place updates of w

    def step(x: np.ndarray) -> np.ndarray:
        h = x @ wt
        h += b
        if relu:
            np.maximum(h, 0.0, out=h)
        return h

    return step


def _noisy_step(m: NoisyLinear, relu: bool) -> Step:
    """x·μᵀ + ((x⊙ε_in)·σᵀ)⊙ε_out + μ_b + σ_b⊙ε_out (then ReLU), left to right, in place."""
    mu_wt, sig_wt = _view(m.weight_mu).T, _view(m.weight_sigma).T
    mu_b, sig_b = _view(m.bias_mu), _view(m.bias_sigma)
    e_in, e_out = _view(m.eps_in), _view(m.eps_out)

    def step(x: np.ndarray) -> np.ndarray:
        h = x @ mu_wt
        noise = (x * e_in) @ sig_wt
        noise *= e_out
        h += noise
        h += mu_b
        h += sig_b * e_out
        if relu:
            np.maximum(h, 0.0, out=h)
        return h

    return step
