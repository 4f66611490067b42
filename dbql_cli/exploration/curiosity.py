"""Curiosity modules (spec §4): the Intrinsic Curiosity Module and Random Network
Distillation behind one API, used by ``icm``/``rnd`` (a TD-target bonus) and by
Stochastic Go-Explore (archive priorities).

    module = build_curiosity("icm", cfg, model, generator)
    r_i = module.intrinsic(states, actions, next_states)   # float64 per transition, no grad
    module.update(states, actions, next_states)            # one Adam step on the batch

States are state *indices* of ``model`` (as everywhere in the agents); the module looks
their features up with ``model.observe`` and scales them to [0, 1] with the model's
declared feature ranges, so that the small networks see inputs of one scale on every
model (a fixed normalisation: unlike Burda et al.'s running observation statistics it
needs no warm-up and never changes the meaning of an earlier reward).

Rewards are computed in NumPy on views of the torch parameters (with
:func:`~dbql_cli.agents.networks.numpy_forward`): the training loop asks for one
transition's reward per step, where torch's per-call overhead would dominate.
Hyperparameters are read from the config once (an OmegaConf attribute costs
microseconds). The update (one per 20 steps) depends on ``train.backprop``:

* ``numpy`` (the default): the loss's gradients by hand with
  :class:`~dbql_cli.agents.backprop.NumpyMLP` and the Adam step with
  :class:`~dbql_cli.agents.backprop.NumpyAdam` (torch's formula in float32), on the
  trained networks' parameters made one flat tensor
  (:class:`~dbql_cli.agents.optim.FlatParameters`) before any NumPy view of them is
  taken, so the reward views follow every step. 3–4× faster than autograd on these tiny
  networks (elevators: ICM ~0.27 ms instead of ~0.9 ms per update, RND ~0.15 instead of
  ~0.55), equal to it up to float32 rounding (tests/test_exploration_curiosity_numpy.py).
  The optimizer's state stays torch's ``state_dict``: one snapshot format for both modes.
* ``torch``: :meth:`CuriosityModule.loss` through autograd (the networks' torch functions
  called directly) and :func:`~dbql_cli.agents.optim.fused_adam_step`, bit-identical to
  the plain ``nn.Module``/``optimizer.step()`` code and to earlier versions.

The two modules:

* ICM (Pathak et al. 2017): encoder φ, inverse model (φ(s), φ(s')) → logits over |A|,
  forward model (φ(s), one-hot a) → φ̂(s'); r_i = η/2·‖φ̂(s') − φ(s')‖²;
  loss = β·L_F + (1 − β)·L_I with L_F = ½·mean ‖φ̂(s') − φ(s')‖², L_I the cross-entropy of
  the taken action. The forward loss's target φ(s') is detached: the encoder learns its
  features from the inverse loss (action-relevant features, the point of ICM) and cannot
  shrink the forward error by collapsing φ.
* RND (Burda et al. 2019): a fixed random target network g and a trained predictor ĝ of
  the same shape; r_i = ‖ĝ(s') − g(s')‖² (it ignores s and a). Loss = mean r_i.

The hand-written gradients (B transitions, p = softmax of the inverse model's logits):
ICM: d logits = (1 − β)(p − one-hot a)/B; d φ̂(s') = β(φ̂(s') − φ(s'))/B through the
forward model (run on cat(φ(s), one-hot a)), whose input gradient is dφ(s)'s second term;
dφ(s') comes from the inverse model only (the forward loss's target is detached); the
encoder's backward pass takes both rows of each transition at once. RND:
d ĝ(s') = 2(ĝ(s') − g(s'))/B.

Normalisation (``normalize``): off by default, i.e. the raw error (times η for ICM, times
``scale`` for RND). With ``normalize=true`` rewards are divided by a running standard
deviation of the raw rewards of the batches seen by :meth:`CuriosityModule.update`
(Welford's algorithm; Burda et al.'s reward normalisation without the return filter).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional

from ..agents import compiled
from ..agents.backprop import NumpyAdam, NumpyMLP
from ..agents.networks import numpy_forward
from ..agents.optim import FlatParameters, fused_adam_step, zero_grad
from ..config import BACKPROP_MODES, BY_HAND

CURIOSITY_KINDS = ("icm", "rnd")
#: most transitions whose raw reward intrinsic_one keeps between two updates
_RECENT_LIMIT = 4096


def _mlp(sizes: list[int], generator: torch.Generator) -> nn.Sequential:
    """Linear → ReLU → … → Linear, initialised like torch's default (U(±1/√fan_in)) but
    from ``generator`` so a module's weights do not depend on the global torch RNG."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(zip(sizes[:-1], sizes[1:])):
        linear = nn.Linear(fan_in, fan_out)
        bound = 1.0 / math.sqrt(fan_in)
        with torch.no_grad():
            linear.weight.uniform_(-bound, bound, generator=generator)
            linear.bias.uniform_(-bound, bound, generator=generator)
        layers.append(linear)
        if i < len(sizes) - 2:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers)


def _torch_mlp(net: nn.Sequential):
    """``net``'s forward as the same torch calls (``F.linear``, ``torch.relu``) on its
    parameters, without ``nn.Module.__call__``'s hooks machinery (same graph, same bits;
    the update runs it twice per 20 environment steps)."""
    layers = [(m.weight, m.bias) if isinstance(m, nn.Linear) else None for m in net]
    for m in net:
        assert isinstance(m, (nn.Linear, nn.ReLU)) and not getattr(m, "inplace", False), m

    def forward(x: torch.Tensor) -> torch.Tensor:
        for wb in layers:
            x = torch.relu(x) if wb is None else functional.linear(x, wb[0], wb[1])
        return x

    return forward


def _distinct(states: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(distinct states, index of each input in them); small batches (a training-loop
    step) skip the sort: it costs more than the repeats it would save."""
    if states.size <= 16:
        return states, np.arange(states.size)
    return np.unique(states, return_inverse=True)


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
    """The shared API of ICM and RND (see the module docstring)."""

    kind = "curiosity"

    def __init__(self, cfg: Any, model: Any, generator: torch.Generator, backprop: str = "numpy") -> None:
        if backprop not in BACKPROP_MODES:
            raise ValueError(f"backprop {backprop!r}; allowed: {', '.join(BACKPROP_MODES)}")
        self.cfg, self.model, self.backprop = cfg, model, backprop
        self.num_actions = int(model.num_actions)
        low = np.asarray(getattr(model, "feature_low", np.zeros(model.num_features)), dtype=np.float32)
        high = np.asarray(getattr(model, "feature_high", np.ones(model.num_features)), dtype=np.float32)
        span = high - low
        self._low = low
        self._inv_span = np.where(span > 0, 1.0 / np.where(span > 0, span, 1.0), 1.0).astype(np.float32)
        # Compiled models: the scaled feature table once (a row lookup per call after that).
        table = getattr(model, "features", None)
        self._table = self._scale(table) if isinstance(table, np.ndarray) else None
        self.normalize = bool(getattr(cfg, "normalize", False))
        self._recent: dict[tuple[int, int, int], float] = {}  # intrinsic_one's raw rewards
        self.reward_std = RunningStd()
        self.batch_raw = np.zeros(0, dtype=np.float32)  # set by gradients()
        self.build(int(model.num_features), generator)
        trained = nn.ModuleList(self.trained_networks())
        if backprop in BY_HAND:
            # One flat tensor of the trained weights (NumpyAdam's θ), made before bind()
            # takes the NumPy views that rewards and gradients read.
            flat = FlatParameters(trained)
        self.bind()
        # fused: one kernel for all tensors (the torch update's main cost)
        self.optimizer = torch.optim.Adam(self.trained_parameters(), lr=float(cfg.lr), fused=True)
        self._params = list(self.trained_parameters())
        if backprop in BY_HAND:
            self._adam = NumpyAdam(self.optimizer, flat, compiled=backprop == "numba")
            self._grads = self._adam.grad_views(trained)
            self.bind_backprop(self._adam)

    # -- provided by ICM / RND -------------------------------------------------------------

    def build(self, in_features: int, generator: torch.Generator) -> None:
        """Create the networks (weights from ``generator``) and read hyperparameters."""
        raise NotImplementedError

    def bind(self) -> None:
        """Take the NumPy views and torch functions of the networks (after flattening)."""
        raise NotImplementedError

    def bind_backprop(self, adam: NumpyAdam) -> None:
        """Build the :class:`NumpyMLP` engines writing into ``adam``'s gradient buffer."""
        raise NotImplementedError

    def trained_networks(self) -> list[nn.Module]:
        """The networks Adam trains, in the optimizer's parameter order."""
        raise NotImplementedError

    def gradients(self, x: np.ndarray, actions: np.ndarray, x_next: np.ndarray) -> list[np.ndarray]:
        """dL/dθ of :meth:`loss` on a batch of scaled features, by hand (``backprop=numpy``),
        written into the NumPy Adam's buffer; returns its views in
        :meth:`trained_parameters` order. Sets :attr:`batch_raw` to the batch's raw
        intrinsic rewards, read off the same forward pass."""
        raise NotImplementedError

    def raw_intrinsic(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """Unnormalised reward of transitions given by state indices (NumPy, float32)."""
        raise NotImplementedError

    def loss(self, x: torch.Tensor, actions: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        raise NotImplementedError

    def networks(self) -> dict[str, nn.Module]:
        raise NotImplementedError

    # -- shared ------------------------------------------------------------------------------

    def trained_parameters(self) -> list[nn.Parameter]:
        return [p for net in self.trained_networks() for p in net.parameters()]

    def _scale(self, x: np.ndarray) -> np.ndarray:
        return np.ascontiguousarray((np.asarray(x, dtype=np.float32) - self._low) * self._inv_span)

    def features(self, states: np.ndarray) -> np.ndarray:
        """Network input of state indices: features scaled to [0, 1] by the model's ranges."""
        if self._table is not None:
            return self._table[states]
        return self._scale(self.model.observe(np.asarray(states, dtype=np.int64)))

    def intrinsic(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """Intrinsic reward of each transition (s, a, s') under the current module (no grad)."""
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        if states.size == 0:
            return np.zeros(0, dtype=np.float64)
        raw = self.raw_intrinsic(
            states,
            np.asarray(actions, dtype=np.int64).reshape(-1),
            np.asarray(next_states, dtype=np.int64).reshape(-1),
        ).astype(np.float64)
        return raw / self.reward_std.std if self.normalize else raw

    def intrinsic_one(self, state: int, action: int, next_state: int) -> float:
        """:meth:`intrinsic` of one transition, with fewer NumPy calls (the training loop
        asks for one per step).

        The weights change only in :meth:`update` and :meth:`load_state_dict`, which
        clear :attr:`_recent`, so a transition seen again since then gets its stored
        raw reward, the very float that :meth:`raw_one` computed (policies that cycle
        repeat most steps within the 20 between updates: 70% of them in a late
        ``elevators`` run)."""
        key = (int(state), int(action), int(next_state))
        recent = self._recent
        raw = recent.get(key)
        if raw is None:
            if len(recent) >= _RECENT_LIMIT:  # callers that never update
                recent.clear()
            raw = recent[key] = self.raw_one(*key)
        return raw / self.reward_std.std if self.normalize else raw

    def raw_one(self, state: int, action: int, next_state: int) -> float:
        return float(self.raw_intrinsic(np.array([state]), np.array([action]), np.array([next_state]))[0])

    def update(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray | None:
        """One Adam step on the batch (and, with ``normalize``, the reward statistics).

        With ``backprop=numpy`` it returns the batch's intrinsic rewards as
        :meth:`intrinsic` gave them just before the step (same weights, same statistics),
        read off the step's own forward pass: the log of the steps it trains on costs
        nothing more (equal to :meth:`intrinsic` up to float32 rounding: the forward
        model's one-hot input is a product here, a column lookup there). None with
        ``backprop=torch``."""
        states = np.asarray(states, dtype=np.int64).reshape(-1)
        if states.size == 0:
            return np.zeros(0, dtype=np.float64) if self.backprop in BY_HAND else None
        self._recent.clear()  # the weights change
        actions = np.asarray(actions, dtype=np.int64).reshape(-1)
        next_states = np.asarray(next_states, dtype=np.int64).reshape(-1)
        x, x_next = self.features(states), self.features(next_states)
        if self.backprop in BY_HAND:
            self.gradients(x, actions, x_next)
            raw = self.batch_raw.astype(np.float64)
            rewards = raw / self.reward_std.std if self.normalize else raw
            if self.normalize:
                self.reward_std.update(raw)
            self._adam.step()
            return rewards
        if self.normalize:
            self.reward_std.update(self.raw_intrinsic(states, actions, next_states))
        loss = self.loss(torch.from_numpy(x), torch.from_numpy(actions), torch.from_numpy(x_next))
        zero_grad(self._params)  # = optimizer.zero_grad(set_to_none=True)
        loss.backward()
        fused_adam_step(self.optimizer)  # = self.optimizer.step(), bit for bit
        return None

    def state_dict(self) -> dict[str, Any]:
        return {
            "networks": {name: net.state_dict() for name, net in self.networks().items()},
            "optimizer": self.optimizer.state_dict(),
            "reward_std": self.reward_std.state_dict(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        # In place (copy_), so the NumPy views of the parameters stay valid.
        self._recent.clear()
        for name, net in self.networks().items():
            net.load_state_dict(state["networks"][name])
        self.optimizer.load_state_dict(state["optimizer"])
        self.reward_std.load_state_dict(state["reward_std"])


class ICM(CuriosityModule):
    """Intrinsic Curiosity Module (Pathak et al. 2017)."""

    kind = "icm"
    _compiled: tuple[list[np.ndarray], list[np.ndarray]] | None = None  # train.backprop=numba

    def build(self, in_features: int, generator: torch.Generator) -> None:
        h, k, A = int(self.cfg.hidden), int(self.cfg.feature_dim), self.num_actions
        self.encoder = _mlp([in_features, h, k], generator)
        self.inverse = _mlp([2 * k, h, A], generator)
        self.forward_model = _mlp([k + A, h, k], generator)
        self.eta, self.beta = float(self.cfg.eta), float(self.cfg.beta)

    def bind(self) -> None:
        k = int(self.cfg.feature_dim)
        self._encode = numpy_forward(self.encoder)
        self._encoder_t = _torch_mlp(self.encoder)
        self._inverse_t = _torch_mlp(self.inverse)
        self._fw_rest_t = _torch_mlp(self.forward_model[1:])
        # Forward model's first layer split into its φ(s) and one-hot(a) columns: the
        # one-hot product is a column lookup.
        first = self.forward_model[0]
        self._fw_phi = first.weight.detach().numpy()[:, :k]
        self._fw_act = first.weight.detach().numpy()[:, k:]
        self._fw_act_t = self._fw_act.T
        self._fw_phi_t = self._fw_phi.T
        self._fw_b = first.bias.detach().numpy()
        self._fw_rest = numpy_forward(self.forward_model[1:])

    def bind_backprop(self, adam: NumpyAdam) -> None:
        self._encoder_np = NumpyMLP(self.encoder, adam.grad_views(self.encoder))
        self._inverse_np = NumpyMLP(self.inverse, adam.grad_views(self.inverse))
        # the whole forward model on cat(φ(s), one-hot a): its input gradient's first k
        # columns are the forward loss's dφ(s)
        self._forward_np = NumpyMLP(self.forward_model, adam.grad_views(self.forward_model))
        self._one_hot = np.eye(self.num_actions, dtype=np.float32)
        # train.backprop=numba: the whole of gradients() as one kernel (compiled.icm_gradients)
        if self.backprop == "numba":
            self._compiled = [p.detach().numpy() for p in self.trained_parameters()], self._grads
            if self._table is not None:  # and raw_intrinsic, on compiled models
                self._mark = np.full(self._table.shape[0], -1, dtype=np.int64)
                self._uniq = np.empty(self._table.shape[0], dtype=np.int64)
                zero = np.zeros(1, dtype=np.int64)
                self.raw_intrinsic(zero, zero, zero)  # compile or load it now
            x = np.zeros((1, self.encoder[0].in_features), dtype=np.float32)
            self.gradients(x, np.zeros(1, dtype=np.int64), x)  # compile or load it now

    def networks(self) -> dict[str, nn.Module]:
        return {"encoder": self.encoder, "inverse": self.inverse, "forward": self.forward_model}

    def trained_networks(self) -> list[nn.Module]:
        return [self.encoder, self.inverse, self.forward_model]

    def raw_intrinsic(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        if self._compiled is not None and self._table is not None:
            weights = self._compiled[0]
            encoder, forward = weights[:4], weights[8:]
            s, a, s2 = (
                np.asarray(v, dtype=np.int64) for v in (states, actions, next_states)
            )  # one signature
            table, mark, uniq = self._table, self._mark, self._uniq
            return compiled.icm_raw_intrinsic(s, a, s2, table, mark, uniq, *encoder, *forward, self.eta)
        # φ and its forward-model projection once per distinct state (a DP target asks
        # for every outcome of every action of a few states: many repeats).
        uniq, inv = _distinct(np.concatenate([states, next_states]))
        phi = self._encode(self.features(uniq))
        inv_s, inv_next = inv[: states.size], inv[states.size :]
        hidden = (phi @ self._fw_phi_t)[inv_s]
        hidden += self._fw_act_t[actions]
        hidden += self._fw_b
        error = self._fw_rest(hidden)
        error -= phi[inv_next]
        error *= error
        return (0.5 * self.eta) * error.sum(axis=1)

    def raw_one(self, state: int, action: int, next_state: int) -> float:
        phi = self._encode(self.features(np.array([state, next_state])))
        hidden = phi[0] @ self._fw_phi_t + self._fw_act[:, action] + self._fw_b
        error = self._fw_rest(hidden) - phi[1]
        return 0.5 * self.eta * float(error @ error)

    def loss(self, x: torch.Tensor, actions: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        both = self._encoder_t(torch.cat([x, x_next]))  # one pass for s and s'
        phi, phi_next = both[: x.shape[0]], both[x.shape[0] :]
        logits = self._inverse_t(torch.cat([phi, phi_next], dim=1))
        inverse_loss = functional.cross_entropy(logits, actions)
        # forward_model(cat(φ, one-hot a)) with the one-hot product as a column lookup
        first, k = self.forward_model[0], phi.shape[1]
        hidden = functional.linear(phi, first.weight[:, :k], first.bias) + first.weight[:, k:].t()[actions]
        predicted = self._fw_rest_t(hidden)
        forward_loss = 0.5 * ((predicted - phi_next.detach()) ** 2).sum(dim=1).mean()
        return self.beta * forward_loss + (1.0 - self.beta) * inverse_loss

    def gradients(self, x: np.ndarray, actions: np.ndarray, x_next: np.ndarray) -> list[np.ndarray]:
        if self._compiled is not None:
            weights, grads = self._compiled
            self.batch_raw = compiled.icm_gradients(x, actions, x_next, self.eta, self.beta, *weights, *grads)
            return self._grads
        n, beta = x.shape[0], self.beta
        both = self._encoder_np.forward(np.concatenate([x, x_next]))  # one pass for s and s'
        phi, phi_next = both[:n], both[n:]
        k = phi.shape[1]
        # inverse loss: softmax cross-entropy of the taken action
        logits = self._inverse_np.forward(np.concatenate([phi, phi_next], axis=1))
        p = np.exp(logits - logits.max(axis=1, keepdims=True))
        p /= p.sum(axis=1, keepdims=True)
        p[np.arange(n), actions] -= 1.0
        p *= (1.0 - beta) / n
        d_pair = self._inverse_np.backward(p, input_grad=True)
        # forward loss: ½·mean ‖φ̂(s') − φ(s')‖², φ(s') a constant
        predicted = self._forward_np.forward(np.concatenate([phi, self._one_hot[actions]], axis=1))
        error = predicted - phi_next
        self.batch_raw = 0.5 * self.eta * (error**2).sum(axis=1)
        error *= beta / n
        d_input = self._forward_np.backward(error, input_grad=True)
        d_both = np.empty_like(both)
        np.add(d_pair[:, :k], d_input[:, :k], out=d_both[:n])
        d_both[n:] = d_pair[:, k:]
        self._encoder_np.backward(d_both)
        return self._grads

    @torch.no_grad()
    def predict_actions(self, states: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        """The inverse model's most likely action of each (s, s') (for tests and analysis)."""
        x = torch.from_numpy(self.features(states))
        x_next = torch.from_numpy(self.features(next_states))
        logits = self.inverse(torch.cat([self.encoder(x), self.encoder(x_next)], dim=1))
        return logits.argmax(dim=1).numpy()


class RND(CuriosityModule):
    """Random Network Distillation (Burda et al. 2019)."""

    kind = "rnd"
    _compiled: tuple[list[np.ndarray], list[np.ndarray]] | None = None  # train.backprop=numba

    def build(self, in_features: int, generator: torch.Generator) -> None:
        h, k = int(self.cfg.hidden), int(self.cfg.feature_dim)
        self.target_net = _mlp([in_features, h, h, k], generator).requires_grad_(False)
        self.predictor = _mlp([in_features, h, h, k], generator)
        self.scale = float(self.cfg.scale)

    def bind(self) -> None:
        self._target = numpy_forward(self.target_net)
        self._predict = numpy_forward(self.predictor)
        self._target_t = _torch_mlp(self.target_net)
        self._predict_t = _torch_mlp(self.predictor)
        # raw_one's target output per state: the target never changes, and the same
        # NumPy calls on the same one-row input give the same bits (compiled models
        # only, whose state count bounds the cache)
        self._target_one: dict[int, np.ndarray] | None = {} if self._table is not None else None

    def bind_backprop(self, adam: NumpyAdam) -> None:
        self._predictor_np = NumpyMLP(self.predictor, adam.grad_views(self.predictor))
        # train.backprop=numba: gradients() and raw_intrinsic() as kernels (compiled.rnd_*)
        if self.backprop == "numba":
            views = [
                p.detach().numpy() for p in (*self.predictor.parameters(), *self.target_net.parameters())
            ]
            self._compiled = views, self._grads
            x = np.zeros((1, self.predictor[0].in_features), dtype=np.float32)
            self.gradients(x, np.zeros(1, dtype=np.int64), x)  # compile or load them now
            if self._table is not None:
                self._mark = np.full(self._table.shape[0], -1, dtype=np.int64)
                self._uniq = np.empty(self._table.shape[0], dtype=np.int64)
                self.raw_intrinsic(
                    np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64), np.zeros(1, dtype=np.int64)
                )

    def networks(self) -> dict[str, nn.Module]:
        return {"target": self.target_net, "predictor": self.predictor}

    def trained_networks(self) -> list[nn.Module]:
        return [self.predictor]

    def raw_intrinsic(self, states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
        if self._compiled is not None and self._table is not None:
            s2 = np.asarray(next_states, dtype=np.int64)  # one signature
            table, mark, uniq = self._table, self._mark, self._uniq
            return compiled.rnd_raw_intrinsic(s2, table, mark, uniq, *self._compiled[0], self.scale)
        uniq, inv = _distinct(next_states)  # once per distinct s'
        x = self.features(uniq)
        error = self._predict(x) - self._target(x)
        return (self.scale * (error**2).sum(axis=1))[inv]

    def raw_one(self, state: int, action: int, next_state: int) -> float:
        x = self.features(np.array([next_state]))
        cache = self._target_one
        if cache is None:
            target = self._target(x)
        else:
            target = cache.get(next_state)
            if target is None:
                target = cache[next_state] = self._target(x)
        error = (self._predict(x) - target)[0]
        return self.scale * float(error @ error)

    def loss(self, x: torch.Tensor, actions: torch.Tensor, x_next: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            target = self._target_t(x_next)
        return ((self._predict_t(x_next) - target) ** 2).sum(dim=1).mean()

    def gradients(self, x: np.ndarray, actions: np.ndarray, x_next: np.ndarray) -> list[np.ndarray]:
        if self._compiled is not None:
            views, grads = self._compiled
            self.batch_raw = compiled.rnd_gradients(x_next, self.scale, *views, *grads)
            return self._grads
        error = self._predictor_np.forward(x_next) - self._target(x_next)
        self.batch_raw = self.scale * (error**2).sum(axis=1)
        error *= 2.0 / x_next.shape[0]
        self._predictor_np.backward(error)
        return self._grads


def build_curiosity(
    kind: str, cfg: Any, model: Any, generator: torch.Generator, backprop: str = "numpy"
) -> CuriosityModule:
    """``kind`` ∈ {"icm", "rnd"}; ``cfg`` needs ``lr``, ``hidden``, ``feature_dim``,
    ``normalize`` and ``eta``/``beta`` (ICM) or ``scale`` (RND); weights come from
    ``generator``; ``backprop`` (``train.backprop``) is how updates compute gradients and
    Adam steps."""
    classes: dict[str, type[CuriosityModule]] = {"icm": ICM, "rnd": RND}
    if kind not in classes:
        raise ValueError(f"unknown curiosity module {kind!r}; allowed: {', '.join(CURIOSITY_KINDS)}")
    return classes[kind](cfg, model, generator, backprop)
