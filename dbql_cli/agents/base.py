"""What every agent shares: online/target networks, Adam, the learning step's skeleton,
and the state a resume snapshot needs. Concrete agents add a buffer, a target and an
action rule (``dqn.py``, ``dbql.py``)."""

from __future__ import annotations

import copy
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np
import torch
from torch.nn import functional

from ..config import BY_HAND, AgentConfig
from ..envs.model import CompiledModel
from ..timers import Timers
from . import compiled
from .backprop import BACKPROP_MODES, NumpyAdam, NumpyMLP
from .networks import (
    NoiseSampler,
    NoisyLinear,
    acting_forward,
    build_network,
    network_spec,
    soft_update,
    soft_update_flat,
)
from .optim import FlatParameters, flat_adam_step, zero_grad
from .targets import BonusFn, CacheStats

_NOISY_VALUE = [NoisyLinear, torch.nn.ReLU, NoisyLinear, torch.nn.ReLU, NoisyLinear]  # layer types


class Regression(NamedTuple):
    """One term mean((ŷ − y)²) of a learning step's loss: the online network's outputs on
    ``states`` (for Q networks, the column of each row's ``actions``) regressed on the TD
    targets ``targets`` (computed without gradient). The loss is the sum of the terms."""

    states: np.ndarray
    targets: np.ndarray
    actions: np.ndarray | None = None


class Agent:
    """Base class; the training loop calls ``greedy_action``, ``remember``,
    ``end_episode``, ``can_learn`` and ``learn``."""

    name = "agent"
    kind = "value"  # network output: "value" = V(s), "q" = Q(s, ·)

    def __init__(
        self,
        cfg: AgentConfig,
        model: Any,
        n: int,
        rng: np.random.Generator,
        *,
        timers: Timers | None = None,
        noisy: bool = False,
        sigma0: float = 0.5,
        bonus_fn: BonusFn | None = None,
        backprop: str = "numpy",
    ) -> None:
        if backprop not in BACKPROP_MODES:
            raise ValueError(f"backprop {backprop!r}; allowed: {', '.join(BACKPROP_MODES)}")
        self.cfg, self.model, self.n, self.rng = cfg, model, int(n), rng
        self.backprop = backprop
        self.name = cfg.name
        self.gamma = float(cfg.gamma)
        self.timers = timers or Timers()
        self.bonus_fn = bonus_fn  # intrinsic reward of (s, a, s') for TD targets (ICM/RND)
        self.cache = CacheStats()
        out = 1 if self.kind == "value" else model.num_actions
        self.spec = network_spec(self.kind, model.num_features, out, cfg.hidden, noisy, sigma0)
        self.online = build_network(self.spec)
        self._online_flat = FlatParameters(self.online)  # before anything references the weights
        self.target = copy.deepcopy(self.online)
        self.target.requires_grad_(False)
        # NoisyNet: one generator for the noise of both networks (in the resume snapshot);
        # None for plain networks.
        self.noise = torch.Generator().manual_seed(int(rng.integers(2**63))) if noisy else None
        if self.noise is not None:
            self._online_noise = NoiseSampler(self.online, self.noise)
            self._target_noise = NoiseSampler(self.target, self.noise)
            self._online_noise()
            self._target_noise()
        self._target_flat = FlatParameters(self.target)
        self.optimizer = torch.optim.Adam(
            self.online.parameters(), lr=cfg.lr, foreach=True
        )  # one kernel per group: faster for tiny nets
        # Cached: ``Module.parameters()`` walks the module tree on every call.
        self._online_params = list(self.online.parameters())
        self._target_params = list(self.target.parameters())
        if backprop in BY_HAND:  # gradients and Adam by hand (agents/backprop.py)
            self._adam = NumpyAdam(self.optimizer, self._online_flat, compiled=backprop == "numba")
            grads = self._adam.grad_views(self.online)
            self._engine = NumpyMLP(self.online, grads)
        # train.backprop=numba: a one-term step of the plain V or Q network as one kernel
        # (agents/compiled.py); None for noisy layers and other shapes: NumpyMLP then. On a
        # compiled model the kernels of targets and acting read the network input of every
        # state from one float32 table (None: those keep the NumPy path).
        self._compiled_online = self._compiled_grads = self._features = self._compiled_noisy = None
        if backprop == "numba" and isinstance(model, CompiledModel):
            self._features = np.ascontiguousarray(model.features, dtype=np.float32)
        if backprop == "numba":
            self._compiled_online = compiled.plain_mlp(self.online, outputs=out)
            self._compiled_grads = compiled.plain_mlp(self.online, grads, outputs=out)
            if self._compiled_online is not None:  # compile or load it now, off the training clock
                x = np.zeros((1, model.num_features), dtype=np.float32)
                self._compiled_gradients(
                    Regression(np.zeros(1, np.int64), np.zeros(1), self._no_actions()), x
                )
        # ... and the soft update on NumPy views of the flat parameters (torch's lerp_ bits)
        self._soft_update_views = None
        if backprop == "numba":
            self._soft_update_views = (self._target_flat.flat.numpy(), self._online_flat.flat.numpy())
            compiled.soft_update(
                self._soft_update_views[0][:0], self._soft_update_views[1][:0], np.float32(0)
            )
        self.buffer = self.make_buffer()
        # state → greedy action under the current online weights: acting revisits states
        # between two learning steps (elevators, blocksworld: ~70 % of greedy decisions), and
        # the same computation on the same weights gives the same action. Cleared whenever
        # the weights or the noise sample change (learn, resample_noise, load_state_dict).
        self.greedy_cache: dict[int, int] = {}
        self.weights_version = 0  # counts weights_changed calls (the compiled loop's cache key)
        # The online network's acting forward (networks.acting_forward): a noisy one keeps its
        # noisy weights built until the weights or the noise change.
        self.online_forward = acting_forward(self.online)
        # train.backprop=numba, a value network of three noisy layers: its step as one kernel
        # through the built noisy weights (compiled.noisy_value_gradients) with its ε views.
        layers = list(self.online.children())
        if backprop == "numba" and [type(m) for m in layers] == _NOISY_VALUE and layers[-1].out_features == 1:
            eps = [e.numpy() for m in layers if isinstance(m, NoisyLinear) for e in (m.eps_in, m.eps_out)]
            self._compiled_noisy = eps, grads
            x = np.zeros((1, model.num_features), dtype=np.float32)
            self._compiled_gradients(
                Regression(np.zeros(1, np.int64), np.zeros(1)), x
            )  # compile or load it now

    # -- to be provided by the agents ---------------------------------------------------

    def make_buffer(self) -> Any:
        raise NotImplementedError

    def compute_greedy_action(self, state: int) -> int:
        """The greedy action of ``state`` under the current online weights."""
        raise NotImplementedError

    def action_mask(self, state: int) -> np.ndarray:
        """The actions this agent chooses among in ``state`` (bool per action): the
        available ones; all of them for an agent that ignores availability (dqn with
        ``agent.mask=false``). Exploration draws its random actions from here."""
        return self.model.masks(np.asarray([state]))[0]

    def remember(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> None:
        raise NotImplementedError

    def compiled_acting(self) -> tuple[bool, bool, Callable[[], tuple[np.ndarray, ...]]] | None:
        """For the compiled loop (compiled_steps.py): (acts through V, chooses among the
        available actions only, a callable giving the acting network's current weights), or
        None if this agent's decisions need Python."""
        return None

    def _acting_rules_are(self, rules: tuple[Callable, Callable]) -> bool:
        """Are :meth:`greedy_action` and :meth:`compute_greedy_action` the functions ``rules``
        (captured at import: the rule the compiled loop reproduces), not a subclass's or a
        patched one, which the compiled loop would bypass?"""
        kind = type(self)
        return kind.greedy_action is rules[0] and kind.compute_greedy_action is rules[1]

    def compiled_buffer_fields(self) -> tuple[str, ...] | None:
        """The replay buffer fields that :meth:`remember` fills, for the compiled loop:
        ``("state",)`` or ``("state", "action", "reward", "next_state", "done")``; None if
        remembering is more than one buffer slot per step (n-step windows, path caches)."""
        return None

    def regressions(self) -> list[Regression]:
        """Sample minibatch(es), compute their TD targets (timed as ``target``); the loss
        is the sum of the returned terms."""
        raise NotImplementedError

    # -- shared ---------------------------------------------------------------------------

    def greedy_action(self, state: int) -> int:
        """:meth:`compute_greedy_action`, kept per state in :attr:`greedy_cache` until the
        weights or the noise sample change."""
        action = self.greedy_cache.get(state)
        if action is None:
            action = self.greedy_cache[state] = self.compute_greedy_action(state)
        return action

    def weights_changed(self) -> None:
        """Drops what depends on the online weights and noise sample: the greedy-action
        cache and the acting forward's built noisy weights. Called by learn,
        resample_noise and load_state_dict; whoever changes the weights otherwise calls it."""
        self.greedy_cache.clear()
        self.weights_version += 1
        invalidate = getattr(self.online_forward, "invalidate", None)
        if invalidate is not None:
            invalidate()

    def end_episode(self, last_state: int, terminated: bool) -> None:
        """Hook for n-step windows (the NBuffer); nothing by default."""

    def resample_noise(self) -> None:
        """NoisyNet: a new noise sample for the online network, used by every forward pass
        until the next call. The ``noisynet`` exploration calls it once per decision with
        ``exploration.resample=decision``, so all successors (DBQL) or action values (DQN)
        of one decision share a sample; :meth:`learn` draws fresh noise for both networks
        (and by default acting keeps that online sample). A no-op for plain networks."""
        if self.noise is not None:
            self._online_noise()
            self.weights_changed()

    def can_learn(self, global_step: int) -> bool:
        return len(self.buffer) >= self.cfg.batch_size and global_step >= self.cfg.learning_starts

    def learn(self) -> None:
        """One learning step: loss on a minibatch, an Adam step, the soft target update.
        Noisy networks draw independent noise for online and target first (one sample
        for the whole minibatch)."""
        with self.timers.section("learning_step"):
            if self.noise is not None:
                self._online_noise()
                self._target_noise()
            if self.backprop in BY_HAND:
                self._numpy_step(self.regressions())
            else:
                loss = self.loss()
                with self.timers.section("backprop"):
                    zero_grad(self._online_params)
                    loss.backward()
                    flat_adam_step(self.optimizer, self._online_flat)  # = self.optimizer.step(), bit for bit
            with self.timers.section("soft_update"):
                if not (self._online_flat.intact() and self._target_flat.intact()):
                    soft_update(self._target_params, self._online_params, self.cfg.tau)
                elif self._soft_update_views is not None:
                    compiled.soft_update(*self._soft_update_views, np.float32(self.cfg.tau))
                else:
                    soft_update_flat(self._target_flat.flat, self._online_flat.flat, self.cfg.tau)
        self.weights_changed()

    def loss(self) -> torch.Tensor:
        """The loss of a fresh minibatch as a torch tensor (autograd; ``train.backprop=torch``)."""
        total = None
        for term in self.regressions():
            out = self.online(self.observe(term.states))
            if term.actions is None:
                prediction = out.squeeze(-1)
            else:
                prediction = out.gather(1, torch.from_numpy(term.actions).unsqueeze(1)).squeeze(1)
            value = self.mse(prediction, term.targets)
            total = value if total is None else total + value
        return total

    def _numpy_step(self, terms: list[Regression]) -> None:
        """Forward, backward and Adam of Σ mean((ŷ − y)²) in NumPy (agents/backprop.py):
        all terms in one forward pass, dL/dŷ = 2(ŷ − y)/B per term."""
        x = self.model.observe(
            np.concatenate([t.states for t in terms]) if len(terms) > 1 else terms[0].states
        )
        x = np.ascontiguousarray(x, dtype=np.float32)
        if (self._compiled_online is not None or self._compiled_noisy is not None) and len(terms) == 1:
            with self.timers.section("backprop"):
                self._compiled_gradients(terms[0], x)
                self._adam.step()
            return
        out = self._engine.forward(x)
        d_out = np.zeros_like(out)
        start = 0
        for term in terms:
            size = term.states.size
            rows = np.arange(start, start + size)
            column = 0 if term.actions is None else term.actions
            prediction = out[rows, column]
            d_out[rows, column] = (2.0 / size) * (prediction - np.asarray(term.targets, dtype=np.float32))
            start += size
        with self.timers.section("backprop"):
            self._engine.backward(d_out)
            self._adam.step()

    def _no_actions(self) -> np.ndarray | None:
        return None if self.kind == "value" else np.zeros(1, dtype=np.int64)

    def _compiled_gradients(self, term: Regression, x: np.ndarray) -> None:
        """The gradients of one term through a kernel (``train.backprop=numba``)."""
        if self._compiled_noisy is not None:
            eps, grads = self._compiled_noisy
            self.online_forward.invalidate()  # the learning step drew a new sample
            built = self.online_forward.weights()
            compiled.noisy_value_gradients(x, term.targets, *built, *eps, *grads)
            return
        weights, grads = self._compiled_online, self._compiled_grads
        if term.actions is None:
            compiled.value_gradients(x, term.targets, *weights, *grads)
        else:
            actions = np.asarray(term.actions, dtype=np.int64)
            compiled.q_gradients(x, actions, term.targets, *weights, *grads)

    def observe(self, states: np.ndarray) -> torch.Tensor:
        """Network input of a batch of states (a row lookup on compiled models)."""
        return torch.from_numpy(
            np.ascontiguousarray(self.model.observe(np.asarray(states)), dtype=np.float32)
        )

    @staticmethod
    def mse(prediction: torch.Tensor, target: np.ndarray) -> torch.Tensor:
        return functional.mse_loss(prediction, torch.from_numpy(np.asarray(target, dtype=np.float32)))

    def state_dict(self) -> dict[str, Any]:
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "buffer": self.buffer.state_dict(),
            "cache": {"hits": self.cache.hits, "misses": self.cache.misses},
            "noise": None if self.noise is None else self.noise.get_state(),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.weights_changed()
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.buffer.load_state_dict(state["buffer"])
        self.cache = CacheStats(**state["cache"])
        if self.noise is not None:
            self.noise.set_state(state["noise"])
