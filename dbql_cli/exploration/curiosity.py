"""Curiosity modules (spec §4; docs/internals.md "icm and rnd"), ICM and RND behind one API
(``intrinsic``, ``update``: one Adam step), for ``icm``/``rnd`` (a TD-target bonus) and
Go-Explore (archive priorities). Features are scaled to [0, 1] by the model's declared ranges,
a fixed normalisation (an earlier reward keeps its meaning); ``normalize`` divides rewards by
their running std.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from ..nn import kernels
from ..nn.learner import IMPLEMENTATIONS, NumbaAdam, TorchAdam, Trainable
from ..nn.networks import init_parameters, network_spec, parameter_names

CURIOSITY_KINDS = ("icm", "rnd")
#: most transitions whose raw reward intrinsic_one keeps between two updates
_RECENT_LIMIT = 4096


def _within(net: str, named: dict[str, Any]) -> dict[str, Any]:
    """The entries ``<net>.<name>`` of ``named``, as ``name``."""
    return {k.removeprefix(f"{net}."): v for k, v in named.items() if k.startswith(f"{net}.")}


def _indices(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    # Contiguous (DBQL_M passes strided columns): the kernels then need one signature, not two.
    return tuple(np.ascontiguousarray(a, dtype=np.int64).reshape(-1) for a in arrays)


class RunningStd:
    """Running variance of a stream of scalars (Welford / Chan's parallel update)."""

    def __init__(self) -> None:
        self.count, self.mean, self.m2 = 0, 0.0, 0.0

    def update(self, values: np.ndarray) -> None:
        values = np.asarray(values, dtype=np.float64)
        if values.size == 0:
            return
        n, mean = values.size, float(values.mean())
        m2 = float(((values - mean) ** 2).sum())
        total = self.count + n
        delta = mean - self.mean
        self.mean += delta * n / total
        self.m2 += m2 + delta**2 * self.count * n / total
        self.count = total

    @property
    def std(self) -> float:
        return math.sqrt(self.m2 / self.count) if self.count > 1 else 1.0

    def state_dict(self) -> dict[str, float]:
        return {"count": self.count, "mean": self.mean, "m2": self.m2}

    def load_state_dict(self, state: dict[str, float]) -> None:
        self.count, self.mean, self.m2 = int(state["count"]), float(state["mean"]), float(state["m2"])


class CuriosityModule:
    """The shared API of ICM and RND (see the module docstring). A subclass defines
    ``network_specs(in_features)``; for the kernels ``_kernel_raw(states, actions, next_states,
    table, mark, uniq)`` (raw rewards of transitions as rows of ``table``) and
    ``_kernel_gradients(x, actions, x_next)`` (into ``adam.grads``, returning the raw rewards);
    for torch the differentiable ``_torch_raw(x, actions, x_next)`` and ``loss``."""

    kind = "curiosity"
    #: the networks Adam trains
    trained: tuple[str, ...] = ()

    def __init__(self, cfg: Any, model: Any, rng: np.random.Generator, backprop: str = "numba") -> None:
        if backprop not in IMPLEMENTATIONS:
            raise ValueError(f"backprop {backprop!r}; allowed: {', '.join(IMPLEMENTATIONS)}")
        self.cfg, self.model, self.backprop = cfg, model, backprop
        self.num_actions = int(model.num_actions)
        low = np.asarray(getattr(model, "feature_low", np.zeros(model.num_features)), dtype=np.float32)
        high = np.asarray(getattr(model, "feature_high", np.ones(model.num_features)), dtype=np.float32)
        span = high - low
        self._low = low
        self._inv_span = np.where(span > 0, 1.0 / np.where(span > 0, span, 1.0), 1.0).astype(np.float32)
        # compiled models: the scaled feature table once (a row lookup per call after that)
        table = getattr(model, "features", None)
        self._table = self._scale(table) if isinstance(table, np.ndarray) else None
        self.normalize = bool(getattr(cfg, "normalize", False))
        self._recent: dict[tuple[int, int, int], float] = {}  # intrinsic_one's raw rewards
        self.reward_std = RunningStd()
        # every network's parameters, named "<network>.<layer>.<weight|bias>", drawn from rng
        self.specs = self.network_specs(int(model.num_features))
        params: dict[str, np.ndarray] = {}
        for net, spec in self.specs.items():
            params.update({f"{net}.{k}": v for k, v in init_parameters(spec, rng).items()})
        names = [f"{net}.{p}" for net in self.trained for p in parameter_names(self.specs[net])]
        trainable = NumbaAdam if backprop == "numba" else TorchAdam
        self.adam: Trainable = trainable(params, names, float(cfg.lr))
        self.params = self.adam.params
        size = self._table.shape[0] if self._table is not None else 1
        self._mark, self._uniq = np.full(size, -1, dtype=np.int64), np.empty(size, dtype=np.int64)
        if backprop == "torch":
            from ..nn.modules import aliasing_network

            self.modules = {
                net: aliasing_network(
                    spec, self.network(net), _within(net, self.adam.tensors) if net in self.trained else None
                )
                for net, spec in self.specs.items()
            }
        else:  # compile or load the kernels now
            zero, x = np.zeros(1, dtype=np.int64), np.zeros((1, int(model.num_features)), dtype=np.float32)
            self.raw_intrinsic(zero, zero, zero)
            self._kernel_gradients(x, zero, x)

    def weights(self, net: str) -> list[np.ndarray]:
        """(w1, b1, w2, b2, …) of a network, for the kernels."""
        return [self.params[f"{net}.{p}"] for p in parameter_names(self.specs[net])]

    def network(self, net: str) -> dict[str, np.ndarray]:
        """One network's parameters, named as its torch module's ``state_dict``."""
        return _within(net, self.params)

    def _scale(self, x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray((np.asarray(x, dtype=np.float32) - self._low) * self._inv_span)

    def features(self, states: np.ndarray) -> np.ndarray:
        """Network input of state indices: features scaled to [0, 1] by the model's ranges."""
        if self._table is not None:
            return self._table[states]
        return self._scale(self.model.observe(np.asarray(states, dtype=np.int64)))

    def raw_intrinsic(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """Unnormalised reward of transitions given by state indices (float32)."""
        if self.backprop == "torch":
            import torch

            with torch.no_grad():
                x, x_next = (torch.from_numpy(self.features(v)) for v in (states, next_states))
                return self._torch_raw(x, torch.from_numpy(actions), x_next).numpy()
        if self._table is not None:
            return self._kernel_raw(states, actions, next_states, self._table, self._mark, self._uniq)
        # no feature table (an on-the-fly model): a table of this batch's distinct states
        uniq, inv = np.unique(np.concatenate([states, next_states]), return_inverse=True)
        mark, scratch = np.full(uniq.size, -1, dtype=np.int64), np.empty(uniq.size, dtype=np.int64)
        n = states.size
        return self._kernel_raw(inv[:n], actions, inv[n:], self.features(uniq), mark, scratch)

    def intrinsic(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """Intrinsic reward of each transition (s, a, s') under the current module (no grad)."""
        states, actions, next_states = _indices(states, actions, next_states)
        if states.size == 0:
            return np.zeros(0, dtype=np.float64)
        raw = self.raw_intrinsic(states, actions, next_states).astype(np.float64)
        return raw / self.reward_std.std if self.normalize else raw

    def intrinsic_one(self, state: int, action: int, next_state: int) -> float:
        """:meth:`intrinsic` of one transition; a transition seen again since the weights last
        changed (:meth:`update`, :meth:`load_state_dict`) gets its stored raw reward."""
        key = (int(state), int(action), int(next_state))
        recent = self._recent
        raw = recent.get(key)
        if raw is None:
            if len(recent) >= _RECENT_LIMIT:  # callers that never update
                recent.clear()
            raw = recent[key] = float(self.raw_intrinsic(*(np.array([k]) for k in key))[0])
        return raw / self.reward_std.std if self.normalize else raw

    def update(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray | None:
        """One Adam step on the batch (and the reward statistics); with ``backprop=numba`` returns
        the batch's :meth:`intrinsic` from just before the step, else None."""
        states, actions, next_states = _indices(states, actions, next_states)
        if states.size == 0:
            return np.zeros(0, dtype=np.float64) if self.backprop == "numba" else None
        self._recent.clear()  # the weights change
        x, x_next = self.features(states), self.features(next_states)
        if self.backprop == "numba":
            raw = self._kernel_gradients(x, actions, x_next).astype(np.float64)
            rewards = raw / self.reward_std.std if self.normalize else raw
            if self.normalize:
                self.reward_std.update(raw)
            self.adam.apply_gradients()
            return rewards
        import torch

        if self.normalize:
            self.reward_std.update(self.raw_intrinsic(states, actions, next_states))
        self.adam.minimize(
            self.loss(torch.from_numpy(x), torch.from_numpy(actions), torch.from_numpy(x_next))
        )
        return None

    def state_dict(self) -> dict[str, Any]:
        return {"adam": self.adam.state_dict(), "reward_std": self.reward_std.state_dict()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self._recent.clear()
        self.adam.load_state_dict(state["adam"])
        self.reward_std.load_state_dict(state["reward_std"])


class ICM(CuriosityModule):
    """Intrinsic Curiosity Module (Pathak et al. 2017)."""

    kind = "icm"
    trained = ("encoder", "inverse", "forward")

    def network_specs(self, in_features: int) -> dict[str, dict[str, Any]]:
        h, k, actions = int(self.cfg.hidden), int(self.cfg.feature_dim), self.num_actions
        self.eta, self.beta = float(self.cfg.eta), float(self.cfg.beta)
        return {
            "encoder": network_spec("mlp", in_features, k, [h]),
            "inverse": network_spec("mlp", 2 * k, actions, [h]),
            "forward": network_spec("mlp", k + actions, k, [h]),
        }

    def _kernel_raw(self, states, actions, next_states, table, mark, uniq) -> np.ndarray:
        encoder, forward = self.weights("encoder"), self.weights("forward")
        return kernels.icm_raw_intrinsic(
            states, actions, next_states, table, mark, uniq, *encoder, *forward, self.eta
        )

    def _kernel_gradients(self, x: np.ndarray, actions: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        weights = [w for net in self.trained for w in self.weights(net)]
        return kernels.icm_gradients(x, actions, x_next, self.eta, self.beta, *weights, *self.adam.grads)

    def _predicted(self, x: Any, actions: Any, x_next: Any) -> tuple[Any, Any, Any]:
        """(φ(s), φ(s'), φ̂(s')) of a torch batch: the forward model on cat(φ(s), one-hot a)."""
        import torch

        both = self.modules["encoder"](torch.cat([x, x_next]))  # one pass for s and s'
        phi, phi_next = both[: x.shape[0]], both[x.shape[0] :]
        one_hot = torch.nn.functional.one_hot(actions, self.num_actions).to(phi.dtype)
        return phi, phi_next, self.modules["forward"](torch.cat([phi, one_hot], dim=1))

    def _torch_raw(self, x: Any, actions: Any, x_next: Any) -> Any:
        _, phi_next, predicted = self._predicted(x, actions, x_next)
        return 0.5 * self.eta * ((predicted - phi_next) ** 2).sum(dim=1)

    def loss(self, x: Any, actions: Any, x_next: Any) -> Any:
        import torch

        phi, phi_next, predicted = self._predicted(x, actions, x_next)
        logits = self.modules["inverse"](torch.cat([phi, phi_next], dim=1))
        inverse_loss = torch.nn.functional.cross_entropy(logits, actions)
        forward_loss = 0.5 * ((predicted - phi_next.detach()) ** 2).sum(dim=1).mean()
        return self.beta * forward_loss + (1.0 - self.beta) * inverse_loss

    def predict_actions(self, states: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """The inverse model's most likely action of each (s, s') (for tests and analysis)."""
        encoder, inverse = self.weights("encoder"), self.weights("inverse")
        phi = kernels._two_layer(self.features(np.concatenate([states, next_states])), *encoder)[1]
        n = len(states)
        logits = kernels._two_layer(
            np.ascontiguousarray(np.concatenate([phi[:n], phi[n:]], axis=1)), *inverse
        )[1]
        return logits.argmax(axis=1)


class RND(CuriosityModule):
    """Random Network Distillation (Burda et al. 2019)."""

    kind = "rnd"
    trained = ("predictor",)

    def network_specs(self, in_features: int) -> dict[str, dict[str, Any]]:
        h, k = int(self.cfg.hidden), int(self.cfg.feature_dim)
        self.scale = float(self.cfg.scale)
        return {
            "target": network_spec("mlp", in_features, k, [h, h]),
            "predictor": network_spec("mlp", in_features, k, [h, h]),
        }

    def _kernel_raw(self, states, actions, next_states, table, mark, uniq) -> np.ndarray:
        weights = [*self.weights("predictor"), *self.weights("target")]
        return kernels.rnd_raw_intrinsic(next_states, table, mark, uniq, *weights, self.scale)

    def _kernel_gradients(self, x: np.ndarray, actions: np.ndarray, x_next: np.ndarray) -> np.ndarray:
        weights = [*self.weights("predictor"), *self.weights("target")]
        return kernels.rnd_gradients(x_next, self.scale, *weights, *self.adam.grads)

    def _torch_raw(self, x: Any, actions: Any, x_next: Any) -> Any:
        error = self.modules["predictor"](x_next) - self.modules["target"](x_next).detach()
        return self.scale * (error**2).sum(dim=1)

    def loss(self, x: Any, actions: Any, x_next: Any) -> Any:
        return self._torch_raw(x, actions, x_next).mean() / self.scale


def build_curiosity(
    kind: str, cfg: Any, model: Any, rng: np.random.Generator, backprop: str = "numba"
) -> CuriosityModule:
    """``kind`` ∈ {"icm", "rnd"}; ``cfg`` needs ``lr``, ``hidden``, ``feature_dim``, ``normalize``
    and ``eta``/``beta`` (ICM) or ``scale`` (RND); weights come from ``rng``."""
    classes: dict[str, type[CuriosityModule]] = {"icm": ICM, "rnd": RND}
    if kind not in classes:
        raise ValueError(f"unknown curiosity module {kind!r}; allowed: {', '.join(CURIOSITY_KINDS)}")
    return classes[kind](cfg, model, rng, backprop)
