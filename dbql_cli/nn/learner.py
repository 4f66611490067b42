"""The learning core: one interface, two implementations (``train.backprop``).

A :class:`Learner` owns an online network θ, its target θ' and Adam: it fits
:class:`Regression` terms and soft-updates θ' ← θ' + τ·(θ − θ') (spec §3 **fix**).
:class:`TorchLearner` is the reference (autograd, any shape), :class:`NumbaLearner` the same
arithmetic as kernels, without torch. Both name their NumPy parameters as torch's
``state_dict``, so either can continue the other's run.
"""

from __future__ import annotations

import logging
import operator
from collections.abc import Callable, Sequence
from typing import Any, NamedTuple

import numpy as np

from . import kernels
from .networks import NOISE_BUFFERS, init_parameters, layer_names, parameter_names, resample_noise, views

log = logging.getLogger("dbql.nn")

IMPLEMENTATIONS = ("numba", "torch")
BETAS, EPS = (0.9, 0.999), 1e-8  # torch.optim.Adam's defaults


class Regression(NamedTuple):
    """One term mean((ŷ − y)²) of the loss: the online outputs on ``states`` (Q networks: the
    column of each row's ``actions``) regressed on ``targets``; the loss sums the terms."""

    states: np.ndarray
    targets: np.ndarray
    actions: np.ndarray | None = None


class FitStats(NamedTuple):
    """One learning step's diagnostics (``episodes.csv``, docs/run-directory.md), before its step."""

    loss: float  # Σ over terms of mean((ŷ − y)²)
    td_error: float  # mean |y − ŷ| over the batch rows
    value: float  # mean V(s) (Q networks: max_a Q(s, ·)) of the batch rows
    target: float  # mean y
    grad_norm: float  # ‖∇θ loss‖₂ over the trained parameters

    @classmethod
    def of(
        cls, out: np.ndarray, columns: np.ndarray, y: np.ndarray, scale: np.ndarray, grad_norm: float
    ) -> FitStats:
        error = out[np.arange(columns.size), columns] - y
        loss = float(np.dot(scale, error * error))
        return cls(
            loss, float(np.abs(error).mean()), float(out.max(axis=1).mean()), float(y.mean()), grad_norm
        )


def flat_views(
    arrays: dict[str, np.ndarray], names: Sequence[str]
) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """One flat float32 array of ``arrays[names]`` and a copy of ``arrays`` whose ``names`` are
    views of it (so Adam and the soft update take one pass)."""
    flat = np.concatenate([arrays[n].ravel() for n in names]).astype(np.float32)
    out = {k: v.copy() for k, v in arrays.items()}
    out.update(zip(names, views(flat, [arrays[n].shape for n in names])))
    return flat, out


class Trainable:
    """Parameters trained by Adam: a flat float32 θ with named views (the learners' and the
    curiosity modules' base)."""

    implementation = ""

    def __init__(self, params: dict[str, np.ndarray], trained: Sequence[str], lr: float) -> None:
        self.lr = float(lr)
        self.trained = list(trained)
        self.theta, self.params = flat_views(params, self.trained)
        self.steps = 0
        self.version = 0  # counts every change of weights or noise (caches key on it)

    def changed(self) -> None:
        self.version += 1

    def adam_state(self) -> dict[str, Any]:
        raise NotImplementedError

    def load_adam_state(self, state: dict[str, Any]) -> None:
        raise NotImplementedError

    def state_dict(self) -> dict[str, Any]:
        return {"params": {k: v.copy() for k, v in self.params.items()}, "adam": self.adam_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for k, v in state["params"].items():
            self.params[k][...] = v
        self.load_adam_state(state["adam"])
        self.changed()


class NumbaAdam(Trainable):
    """Adam (torch's formula, float32) as one kernel pass; kernels write :attr:`grads` (views of
    one flat array, in ``trained`` order)."""

    implementation = "numba"

    def __init__(self, params: dict[str, np.ndarray], trained: Sequence[str], lr: float) -> None:
        super().__init__(params, trained, lr)
        self.grad = np.zeros_like(self.theta)
        self.m, self.v = np.zeros_like(self.theta), np.zeros_like(self.theta)
        self.flush = True  # train.flush_denormals (see kernels.adam_update)
        self.grads = views(self.grad, [params[n].shape for n in self.trained])

    def apply_gradients(self) -> float:
        """One Adam step with the gradients in :attr:`grads`; returns their norm."""
        self.steps += 1
        (beta1, beta2), t = BETAS, self.steps
        root = (1.0 - beta2**t) ** 0.5
        f32 = np.float32
        # the gradient's norm for the diagnostics: BLAS, as a reduction in adam_update's loop
        # would keep LLVM from vectorizing it (measured: +75 % backprop time on DQN)
        norm = float(np.sqrt(np.dot(self.grad, self.grad)))
        kernels.adam_update(
            self.theta, self.grad, self.m, self.v,
            f32(1.0 - beta1), f32(beta2), f32(1.0 - beta2), f32(EPS * root), f32(self.lr * root / (1.0 - beta1**t)), self.flush,
        )  # fmt: skip
        self.changed()
        return norm

    def adam_state(self) -> dict[str, Any]:
        return {"step": self.steps, "exp_avg": self.m.copy(), "exp_avg_sq": self.v.copy()}

    def load_adam_state(self, state: dict[str, Any]) -> None:
        self.steps = int(state["step"])
        self.m[:], self.v[:] = state["exp_avg"], state["exp_avg_sq"]


class TorchAdam(Trainable):
    """``torch.optim.Adam`` over torch parameters aliasing θ's views (:attr:`tensors`)."""

    implementation = "torch"

    def __init__(self, params: dict[str, np.ndarray], trained: Sequence[str], lr: float) -> None:
        import torch

        super().__init__(params, trained, lr)
        self.tensors = {n: torch.nn.Parameter(torch.from_numpy(self.params[n])) for n in self.trained}
        self.optimizer = torch.optim.Adam(list(self.tensors.values()), lr=self.lr)

    def minimize(self, loss: Any) -> float:
        """One Adam step on the torch scalar ``loss`` (built from :attr:`tensors`); returns the
        gradient's norm."""
        import torch

        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        grads = [p.grad for p in self.tensors.values() if p.grad is not None]
        norm = float(torch.linalg.vector_norm(torch.cat([g.reshape(-1) for g in grads]))) if grads else 0.0
        self.optimizer.step()
        self.steps += 1
        self.changed()
        return norm

    def adam_state(self) -> dict[str, Any]:
        state = [self.optimizer.state.get(p, {}) for p in self.tensors.values()]
        if not state or "exp_avg" not in state[0]:
            zeros = np.zeros_like(self.theta)
            return {"step": 0, "exp_avg": zeros, "exp_avg_sq": zeros.copy()}
        flat = {
            k: np.concatenate([s[k].detach().numpy().ravel() for s in state])
            for k in ("exp_avg", "exp_avg_sq")
        }
        return {"step": int(state[0]["step"]), **flat}

    def load_adam_state(self, state: dict[str, Any]) -> None:
        import torch

        self.steps = int(state["step"])
        shapes = [tuple(p.shape) for p in self.tensors.values()]
        pieces = {k: views(np.array(state[k]), shapes) for k in ("exp_avg", "exp_avg_sq")}
        for i, p in enumerate(self.tensors.values()):
            piece = {k: torch.from_numpy(pieces[k][i]) for k in pieces}
            self.optimizer.state[p] = {"step": torch.tensor(float(self.steps)), **piece}
        if self.steps == 0:
            self.optimizer.state.clear()


class Learner:
    """An online network θ (trained) and its target θ' (soft-updated); see :func:`make_learner`."""

    implementation = ""
    adam_class: type[Trainable]  # the implementation's Adam over the online parameters

    def __init__(
        self,
        spec: dict[str, Any],
        observe: Callable[[np.ndarray], np.ndarray],
        *,
        lr: float,
        rng: np.random.Generator,
    ) -> None:
        self.spec, self.observe, self.rng = spec, observe, rng
        self.noisy = bool(spec.get("noisy"))
        init = init_parameters(spec, rng)
        self.adam: Trainable = self.adam_class(init, parameter_names(spec), lr)
        self.online = self.adam.params
        self.target_flat, self.target = flat_views(init, parameter_names(spec))
        self._networks = {"online": self.online, "target": self.target}
        if self.noisy:  # online first, then target: independent samples
            self.resample_noise("online", "target")

    @property
    def version(self) -> int:
        """Changes whenever the online weights or noise change (greedy-action caches)."""
        return self.adam.version

    def parameters(self, which: str = "online") -> dict[str, np.ndarray]:
        """The network's parameters and noise buffers (a checkpoint's ``state_dict``); call
        :meth:`changed` after writing into them."""
        return self._networks[which]

    def changed(self) -> None:
        """The weights or noise changed outside the interface: caches keyed on :attr:`version` are stale."""
        self.adam.changed()

    def outputs(self, x: np.ndarray, which: str = "online") -> np.ndarray:
        raise NotImplementedError

    def fit(self, terms: Sequence[Regression]) -> FitStats:
        """One Adam step on the sum of ``terms``; returns the step's diagnostics."""
        raise NotImplementedError

    def soft_update(self, tau: float) -> None:
        raise NotImplementedError

    def resample_noise(self, *which: str) -> None:
        for name in which:
            resample_noise(self._networks[name], self.rng)
        self.adam.changed()

    def state_dict(self) -> dict[str, Any]:
        return {
            "online": {k: v.copy() for k, v in self.online.items()},
            "target": {k: v.copy() for k, v in self.target.items()},
            "adam": self.adam.adam_state(),
            "noise": self.rng.bit_generator.state,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for which in ("online", "target"):
            for k, v in state[which].items():
                self._networks[which][k][...] = np.asarray(v)
        self.adam.load_adam_state(state["adam"])
        self.rng.bit_generator.state = state["noise"]
        self.adam.changed()

    def _batch(self, terms: Sequence[Regression]) -> tuple[np.ndarray, ...]:
        """(x, column, y, scale) of all terms, one row per sample: scale = 1/|term|."""
        if any(np.ndim(t.states) != 1 for t in terms):
            raise ValueError("Regression.states must be a 1-D array of state indices")
        join = np.concatenate if len(terms) > 1 else operator.itemgetter(0)  # one term: no copies (hot path)
        x = np.ascontiguousarray(self.observe(join([t.states for t in terms])), dtype=np.float32)
        columns = [np.zeros(t.states.size, np.int64) if t.actions is None else t.actions for t in terms]
        y = join([np.asarray(t.targets, dtype=np.float64) for t in terms])
        scale = join([np.full(t.states.size, 1.0 / t.states.size) for t in terms])
        return x, np.asarray(join(columns), np.int64), y, scale


class NumbaLearner(Learner):
    """The ``numba`` implementation: two hidden layers, plain or noisy, through :mod:`.kernels`."""

    implementation = "numba"
    adam_class = NumbaAdam

    @staticmethod
    def supports(spec: dict[str, Any]) -> str | None:
        """None if the kernels cover ``spec``, else why not (one phrase)."""
        if len(spec["hidden"]) != 2:
            return f"agent.hidden={spec['hidden']} (the kernels cover two hidden layers)"
        return None

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        layers = layer_names(self.spec)
        own = ("weight_mu", "bias_mu") if self.noisy else ("weight", "bias")
        # (w1, b1, …) per network: views of the parameters, or for a noisy network the arrays
        # its weights are built into per noise sample
        self._weights = {
            which: [
                net[f"{layer}.{p}"] if not self.noisy else np.empty_like(net[f"{layer}.{p}"])
                for layer in layers
                for p in own
            ]
            for which, net in self._networks.items()
        }
        self._built = {"online": -1, "target": -1}  # the version each network's weights were built for
        if self.noisy:
            self._eps = [self.online[f"{layer}.{b}"] for layer in layers for b in NOISE_BUFFERS]
            names = ("eps_out", "eps_in", "weight_sigma", "weight_mu", "bias_sigma", "bias_mu")
            self._noisy_layers = {
                which: [[net[f"{layer}.{k}"] for k in names] for layer in layers]
                for which, net in self._networks.items()
            }
        x = np.zeros((1, self.spec["in_features"]), np.float32)  # compile or load the kernels now
        kernels.mlp_forward(x, *self.kernel_weights("online"))
        kernels.soft_update(self.target_flat[:0], self.adam.theta[:0], np.float32(0.0))

    def kernel_weights(self, which: str = "online") -> list[np.ndarray]:
        """(w1, b1, w2, b2, w3, b3) of the next forward pass (noisy: built for the current sample)."""
        weights = self._weights[which]
        if self.noisy and self._built[which] != self.version:
            for i, (e_out, e_in, sigma_w, mu_w, sigma_b, mu_b) in enumerate(self._noisy_layers[which]):
                kernels.build_noisy_layer(
                    e_out, e_in, sigma_w, mu_w, weights[2 * i], sigma_b, mu_b, weights[2 * i + 1]
                )
            self._built[which] = self.version
        return weights

    def outputs(self, x: np.ndarray, which: str = "online") -> np.ndarray:
        return kernels.mlp_forward(np.ascontiguousarray(x, dtype=np.float32), *self.kernel_weights(which))

    def fit(self, terms: Sequence[Regression]) -> FitStats:
        x, columns, y, scale = self._batch(terms)
        weights = self.kernel_weights("online")
        if self.noisy:
            stats = kernels.noisy_gradients(x, columns, y, scale, *weights, *self._eps, *self.adam.grads)
        else:
            stats = kernels.regression_gradients(x, columns, y, scale, *weights, *self.adam.grads)
        return FitStats(*stats, self.adam.apply_gradients())

    def soft_update(self, tau: float) -> None:
        kernels.soft_update(self.target_flat, self.adam.theta, np.float32(tau))
        self._built["target"] = -1


class TorchLearner(Learner):
    """The ``torch`` implementation: ``nn.Module``s aliasing the parameters; any network shape."""

    implementation = "torch"
    adam_class = TorchAdam

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        import torch

        from .modules import aliasing_network

        super().__init__(*args, **kwargs)
        self.torch = torch
        self.modules = {
            "online": aliasing_network(self.spec, self.online, self.adam.tensors),
            "target": aliasing_network(self.spec, self.target).requires_grad_(False),
        }
        self._target_params = list(self.modules["target"].parameters())

    def outputs(self, x: np.ndarray, which: str = "online") -> np.ndarray:
        x = self.torch.from_numpy(np.ascontiguousarray(x, dtype=np.float32))
        with self.torch.no_grad():
            return self.modules[which](x).numpy()

    def fit(self, terms: Sequence[Regression]) -> FitStats:
        torch = self.torch
        x, columns, y, scale = self._batch(terms)
        out = self.modules["online"](torch.from_numpy(x))
        prediction = out.gather(1, torch.from_numpy(columns).unsqueeze(1)).squeeze(1)
        error = prediction - torch.from_numpy(y.astype(np.float32))
        loss = (torch.from_numpy(scale.astype(np.float32)) * error * error).sum()
        return FitStats.of(out.detach().numpy(), columns, y, scale, self.adam.minimize(loss))

    def soft_update(self, tau: float) -> None:
        with self.torch.no_grad():
            for target, online in zip(self._target_params, self.adam.tensors.values(), strict=True):
                target.lerp_(online, tau)


def make_learner(
    spec: dict[str, Any],
    observe: Callable[[np.ndarray], np.ndarray],
    *,
    lr: float,
    rng: np.random.Generator,
    implementation: str = "numba",
) -> Learner:
    """The learner of ``implementation``; ``numba`` falls back to ``torch`` (with a warning) where
    the kernels do not cover ``spec``."""
    if implementation not in IMPLEMENTATIONS:
        raise ValueError(f"learner implementation {implementation!r}; allowed: {', '.join(IMPLEMENTATIONS)}")
    if implementation == "numba":
        reason = NumbaLearner.supports(spec)
        if reason is None:
            return NumbaLearner(spec, observe, lr=lr, rng=rng)
        log.warning("train.backprop=numba does not cover %s: the learning step runs on torch", reason)
    return TorchLearner(spec, observe, lr=lr, rng=rng)
