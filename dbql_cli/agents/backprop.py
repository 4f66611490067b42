"""The learning step's gradients and Adam step in NumPy (``train.backprop=numpy``, the default).

The networks of this project are tiny (2 × 64 MLPs, minibatches of 25). On them torch's
autograd and ``optim.Adam`` spend almost all of a learning step in per-operation overhead:
~0.4 ms for forward, backward and Adam of one minibatch, against ~0.07 ms for the same
arithmetic in NumPy. The learning step runs every 20 decisions, so that overhead was about
half of the training loop. This module computes the same quantities by hand:

* :class:`NumpyMLP` — forward and backward of an ``nn.Sequential`` of ``nn.Linear``,
  ``nn.ReLU`` and :class:`~.networks.NoisyLinear` layers, on NumPy views of the module's
  own parameters (so it follows every in-place update: Adam steps, soft updates,
  ``load_state_dict``, noise resamples). The backward pass of a linear layer
  y = x·Wᵀ + b is dW = dyᵀ·x, db = Σ dy, dx = dy·W; of a factorized noisy layer
  y = x·μᵀ + ((x⊙ε_in)·σᵀ)⊙ε_out + μ_b + σ_b⊙ε_out it is dμ = dyᵀ·x,
  dσ = (dy⊙ε_out)ᵀ·(x⊙ε_in), dμ_b = Σ dy, dσ_b = Σ dy ⊙ ε_out,
  dx = dy·μ + ((dy⊙ε_out)·σ)⊙ε_in.
* :class:`NumpyAdam` — Adam (Kingma & Ba 2015) with torch's formula and float32 arithmetic
  on the flat parameter tensor of :class:`~.optim.FlatParameters`. The moments and step
  counters stay in the torch optimizer's ``state`` (as NumPy views), so checkpoints and
  resume snapshots keep torch's ``state_dict`` format and either backend can continue
  the other's run.

The results equal torch's up to float32 rounding (different summation order in the
matrix products), so a run's numbers differ from ``train.backprop=torch`` — which keeps
autograd and ``torch.optim.Adam`` and reproduces earlier versions bit for bit — but not
its behaviour: tests/test_agents_backprop.py checks every gradient against autograd and
the Adam step against ``torch.optim.Adam``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from torch import nn

from ..config import BACKPROP_MODES
from .compiled import adam_update
from .networks import NoisyLinear
from .optim import FlatParameters, _FlatState

__all__ = ["BACKPROP_MODES", "NumpyAdam", "NumpyMLP"]


def _view(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy()


class NumpyMLP:
    """Forward/backward of a Linear/ReLU/NoisyLinear ``nn.Sequential`` in NumPy.

    ``grads`` holds one writable array per parameter, in ``net.parameters()`` order (e.g.
    :meth:`NumpyAdam.grad_views`); :meth:`backward` overwrites them. Without ``grads``
    the object only runs forward passes. Noisy layers use their current noise sample
    (training mode) — or μ alone when the module is in eval mode.
    """

    def __init__(self, net: nn.Sequential, grads: Sequence[np.ndarray] | None = None) -> None:
        layers = list(net.children())
        if not layers or not all(isinstance(m, (nn.Linear, nn.ReLU, NoisyLinear)) for m in layers):
            raise TypeError("NumpyMLP needs an nn.Sequential of nn.Linear, nn.ReLU and NoisyLinear layers")
        self.net = net
        grads = list(grads) if grads is not None else None
        if grads is not None:
            shapes = [tuple(p.shape) for p in net.parameters()]
            if [tuple(g.shape) for g in grads] != shapes:
                raise ValueError("grads must match net.parameters() in order and shape")
        # Per layer: ("relu",) or ("linear", W, b, dW, db) or ("noisy", μ, σ, μ_b, σ_b, ε_in, ε_out, dμ, dσ, dμ_b, dσ_b)
        self.layers: list[tuple] = []
        position = 0
        for m in layers:
            if isinstance(m, nn.ReLU):
                self.layers.append(("relu",))
                continue
            n_params = len(list(m.parameters()))
            g = grads[position : position + n_params] if grads is not None else [None] * n_params
            position += n_params
            if isinstance(m, nn.Linear):
                self.layers.append(("linear", _view(m.weight), _view(m.bias), *g))
            else:
                # NoisyLinear's parameter order: weight_mu, bias_mu, weight_sigma, bias_sigma
                g_mu, g_bmu, g_sigma, g_bsigma = g
                self.layers.append(
                    (
                        "noisy",
                        m,
                        _view(m.weight_mu),
                        _view(m.weight_sigma),
                        _view(m.bias_mu),
                        _view(m.bias_sigma),
                        _view(m.eps_in),
                        _view(m.eps_out),
                        g_mu,
                        g_sigma,
                        g_bmu,
                        g_bsigma,
                    )
                )
        self._inputs: list[np.ndarray] = []

    def forward(self, x: np.ndarray) -> np.ndarray:
        """Network output of a float32 batch [B, in]; keeps what :meth:`backward` needs."""
        inputs = self._inputs = []
        for layer in self.layers:
            inputs.append(x)
            kind = layer[0]
            if kind == "relu":
                x = np.maximum(x, 0.0)
            elif kind == "linear":
                x = x @ layer[1].T + layer[2]
            else:
                module, mu, sigma, mu_b, sigma_b, e_in, e_out = layer[1:8]
                if module.training:
                    x = x @ mu.T + ((x * e_in) @ sigma.T) * e_out + (mu_b + sigma_b * e_out)
                else:
                    x = x @ mu.T + mu_b
        return x

    def backward(self, d_out: np.ndarray, input_grad: bool = False) -> np.ndarray | None:
        """dL/dθ of the last :meth:`forward` into the grads, from ``d_out`` = dL/d(output);
        returns dL/dx with ``input_grad`` (e.g. for a network feeding another)."""
        dy = np.asarray(d_out, dtype=np.float32)
        last = len(self.layers) - 1
        for i in range(last, -1, -1):
            layer, x = self.layers[i], self._inputs[i]
            kind = layer[0]
            need_dx = i > 0 or input_grad
            if kind == "relu":
                dy = dy * (x > 0)
            elif kind == "linear":
                w, _, dw, db = layer[1:5]
                np.matmul(dy.T, x, out=dw)
                np.sum(dy, axis=0, out=db)
                dy = dy @ w if need_dx else None
            else:
                module, mu, sigma, _, _, e_in, e_out, d_mu, d_sigma, d_bmu, d_bsigma = layer[1:]
                np.matmul(dy.T, x, out=d_mu)
                np.sum(dy, axis=0, out=d_bmu)
                if module.training:
                    dy_eps = dy * e_out
                    np.matmul(dy_eps.T, x * e_in, out=d_sigma)
                    np.multiply(d_bmu, e_out, out=d_bsigma)
                    dy = dy @ mu + (dy_eps @ sigma) * e_in if need_dx else None
                else:
                    d_sigma[...] = 0.0
                    d_bsigma[...] = 0.0
                    dy = dy @ mu if need_dx else None
        return dy if input_grad else None


class NumpyAdam:
    """``optimizer.step()`` of a plain Adam (no weight decay, amsgrad or maximize) in NumPy,
    with gradients from :attr:`grad` instead of ``p.grad``, on parameters made flat by
    :class:`~.optim.FlatParameters`.

    torch's arithmetic, in float32: m ← m + (1−β1)(g − m); v ← β2·v + (1−β2)·g²;
    θ ← θ − (lr / (1−β1^t)) · m / (√v / √(1−β2^t) + ε).
    """

    def __init__(self, optimizer: torch.optim.Adam, flat: FlatParameters, compiled: bool = False) -> None:
        if len(optimizer.param_groups) != 1:
            raise ValueError("NumpyAdam supports one parameter group")
        group = optimizer.param_groups[0]
        if group["amsgrad"] or group["weight_decay"] or group["maximize"]:
            raise ValueError("NumpyAdam supports plain Adam only (no amsgrad, weight decay, maximize)")
        params = group["params"]
        if len(params) != len(flat.params) or any(a is not b for a, b in zip(params, flat.params)):
            raise ValueError("the optimizer's parameters must be those of the FlatParameters, in order")
        self.optimizer, self.flat = optimizer, flat
        self.compiled = compiled  # the arithmetic in one compiled loop (compiled.adam_update): same bits
        if compiled:  # compile or load it now, not inside the first learning step
            empty, f32 = np.zeros(0, dtype=np.float32), np.float32(0.0)
            adam_update(empty, empty, empty, empty, f32, f32, f32, f32, f32)
        self.params = params
        self.theta = _view(flat.flat)
        self.grad = np.zeros(self.theta.size, dtype=np.float32)
        self._scratch = np.empty_like(self.grad)
        self._scratch2 = np.empty_like(self.grad)
        self._moments: _FlatState | None = None
        self._steps = np.zeros(0, dtype=np.float32)

    def grad_views(self, net: nn.Module) -> list[np.ndarray]:
        """Views of :attr:`grad` for ``net.parameters()`` (which must be among the flat ones)."""
        offsets, start = {}, 0
        for p in self.flat.params:
            offsets[id(p)] = (start, p.shape)
            start += p.numel()
        views = []
        for p in net.parameters():
            if id(p) not in offsets:
                raise ValueError("a parameter of net is not in the optimizer")
            begin, shape = offsets[id(p)]
            views.append(self.grad[begin : begin + int(np.prod(shape, dtype=np.int64))].reshape(shape))
        return views

    def _state(self) -> _FlatState:
        """The optimizer's moments as flat tensors and its step counters as views of one
        tensor (created as torch does on a first step; re-flattened after
        ``load_state_dict`` replaced them)."""
        state = self.optimizer.state
        if self._moments is not None and self._unchanged(state):
            return self._moments
        states = [state.get(p) for p in self.params]
        if any(not s or "exp_avg" not in s for s in states):
            for p in self.params:
                state[p] = {
                    "step": torch.tensor(0.0),
                    "exp_avg": torch.zeros_like(p, memory_format=torch.preserve_format),
                    "exp_avg_sq": torch.zeros_like(p, memory_format=torch.preserve_format),
                }
            states = [state[p] for p in self.params]
        if self._moments is None or not self._moments.current(states) or self._stale_steps(states):
            self._moments = _FlatState(self.params, states)
            self._m, self._v = _view(self._moments.exp_avg), _view(self._moments.exp_avg_sq)
            # One tensor for all step counters (they always agree), each entry's "step" a
            # 0-d view of it: torch's format, one increment per step.
            steps = torch.stack([s["step"].detach().reshape(()).to(torch.float32) for s in states])
            for i, s in enumerate(states):
                s["step"] = steps[i]
            self._step_tensors = [s["step"] for s in states]
            self._steps = _view(steps)
        return self._moments

    def _unchanged(self, state: dict) -> bool:
        """Does ``optimizer.state`` still hold, per parameter, the moment views and step
        tensor of the last flattening? (One pass; the per-step path.)"""
        for p, avg, sq, step in zip(
            self.params, self._moments.avg_views, self._moments.sq_views, self._step_tensors
        ):
            s = state.get(p)
            if (
                s is None
                or s.get("exp_avg") is not avg
                or s.get("exp_avg_sq") is not sq
                or s.get("step") is not step
            ):
                return False
        return True

    def _stale_steps(self, states: list[dict]) -> bool:
        return any(s["step"] is not t for s, t in zip(states, self._step_tensors, strict=True))

    def step(self) -> None:
        if not self.flat.intact():
            raise RuntimeError("the flat parameters were replaced (module.double() or a .data swap)")
        self._state()
        group = self.optimizer.param_groups[0]
        lr, eps = float(group["lr"]), float(group["eps"])
        beta1, beta2 = (float(b) for b in group["betas"])
        self._steps += 1.0
        t = float(self._steps[0])
        root = (1.0 - beta2**t) ** 0.5
        if self.compiled:
            f32 = np.float32
            adam_update(
                self.theta, self.grad, self._m, self._v,
                f32(1.0 - beta1), f32(beta2), f32(1.0 - beta2), f32(eps * root), f32(lr * root / (1.0 - beta1**t)),
            )  # fmt: skip
            return
        g, m, v, a, b = self.grad, self._m, self._v, self._scratch, self._scratch2
        np.subtract(g, m, out=a)
        a *= 1.0 - beta1
        m += a
        v *= beta2
        np.multiply(g, g, out=a)
        a *= 1.0 - beta2
        v += a
        # lr/(1−β1^t) · m / (√v/√(1−β2^t) + ε) with the √(1−β2^t) moved out of the
        # denominator: one pass fewer, the same value up to rounding.
        np.sqrt(v, out=a)
        a += eps * root
        np.divide(m, a, out=b)
        b *= lr * root / (1.0 - beta1**t)
        self.theta -= b
