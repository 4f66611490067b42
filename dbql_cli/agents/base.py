"""What every agent shares: the learner (``nn/learner.py``), the learning step, the
greedy-action cache and the resume state; agents add a buffer, a target and an action rule."""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any, NamedTuple

import numpy as np

from ..config import AgentConfig
from ..envs.model import CompiledModel
from ..nn.learner import Learner, Regression, make_learner
from ..nn.networks import network_spec
from ..timers import Timers
from .targets import BonusFn, CacheStats

__all__ = ["Agent", "CompiledActing", "Regression"]

#: episodes.csv's learning diagnostics (docs/run-directory.md): means over the episode's
#: learning steps (NaN without one), then the replay buffer's entries at its end
DIAGNOSTICS = (
    "loss",
    "td_error",
    "value",
    "target_extrinsic",
    "target_intrinsic",
    "grad_norm",
    "buffer_fill",
)

#: the methods whose behaviour the compiled decision loop (compiled_steps.py) reproduces
LOOP_RULES = ("greedy_action", "compute_greedy_action", "action_mask", "remember", "can_learn")


class Head(NamedTuple):
    """What a learning step's TD targets are computed with: one head, or with
    ``exploration.separate_values`` the extrinsic and the intrinsic head in turn."""

    learner: Learner  # its target network bootstraps, its online network is fitted
    bonus_fn: BonusFn | None  # the intrinsic reward entering the targets
    extrinsic: bool  # the environment's rewards enter the targets

    def rewards(self, rewards: np.ndarray) -> np.ndarray:
        """The environment's ``rewards`` as this head's targets take them: as they are, or
        zeros (float64) for the intrinsic head."""
        return rewards if self.extrinsic else np.zeros(np.shape(rewards))


class CompiledActing(NamedTuple):
    """What the compiled decision loop needs to act like the agent (:meth:`Agent.compiled_acting`)."""

    value: bool  # acts through V and the transition function (DBQL) or by argmax Q (DQN)
    masked: bool  # chooses among the available actions only
    weights: Callable[[], list[np.ndarray]]  # the acting network's current kernel weights
    features: np.ndarray  # the network input of every state (float32 rows)
    gamma: float


class Agent:
    """Base class; the training loop calls ``greedy_action``, ``remember``, ``end_episode``,
    ``can_learn`` and ``learn``. ``compiled_rules``: the :data:`LOOP_RULES` the compiled loop
    reproduces as the class defines them (an undeclared override keeps the Python loop)."""

    name = "agent"
    kind = "value"  # network output: "value" = V(s), "q" = Q(s, ·)
    compiled_rules: tuple[str, ...] = ()

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "compiled_rules" not in cls.__dict__ and any(rule in cls.__dict__ for rule in LOOP_RULES):
            cls.compiled_rules = ()  # an undeclared override: the kernel would bypass it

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
        backprop: str = "numba",
        net_rng: np.random.Generator | None = None,
        separate_values: bool = False,
    ) -> None:
        self.cfg, self.model, self.n, self.rng = cfg, model, int(n), rng
        self.name = cfg.name
        self.gamma = float(cfg.gamma)
        self.timers = timers or Timers()
        # intrinsic reward of (s, a, s') for TD targets (ICM/RND), its mean per learning step recorded
        self.bonus_fn = None if bonus_fn is None else self._recording(bonus_fn)
        self._bonus = [0.0, 0]  # the learning step's bonus sum and count
        self._diagnostics = [0.0] * (len(DIAGNOSTICS) - 1)  # summed over the episode's learning steps
        self._learning_steps = 0
        self.cache = CacheStats()
        out = 1 if self.kind == "value" else model.num_actions
        self.spec = network_spec(self.kind, model.num_features, out, cfg.hidden, noisy, sigma0)
        net_rng = net_rng if net_rng is not None else np.random.default_rng(int(rng.integers(2**63)))
        learner = functools.partial(
            make_learner, self.spec, self.features_of, lr=cfg.lr, implementation=backprop
        )
        self.learner: Learner = learner(rng=net_rng)
        # exploration.separate_values: an intrinsic value network beside the extrinsic one
        # (self.learner, which checkpoints and evaluation use); training acts on their sum
        self.intrinsic: Learner | None = None
        self.heads = [Head(self.learner, self.bonus_fn, True)]
        if separate_values:
            if self.kind != "value" or self.bonus_fn is None:
                raise ValueError("separate_values needs a value agent and an intrinsic reward")
            self.intrinsic = learner(rng=np.random.default_rng(int(net_rng.integers(2**63))))
            self.heads = [Head(self.learner, None, True), Head(self.intrinsic, self.bonus_fn, False)]
        self.head = self.heads[0]
        # numba learner on a compiled model: acting and targets as kernels on this input table
        self.kernel_features = None
        if self.learner.implementation == "numba" and isinstance(model, CompiledModel):
            self.kernel_features = np.ascontiguousarray(model.features, dtype=np.float32)
        self.buffer = self.make_buffer()
        # state → greedy action under the learner's current weights (version): acting revisits
        # states between two learning steps
        self.greedy_cache: dict[int, int] = {}
        self._cache_version = -1

    def make_buffer(self) -> Any:
        raise NotImplementedError

    def compute_greedy_action(self, state: int) -> int:
        """The greedy action of ``state`` under the current online weights."""
        raise NotImplementedError

    def remember(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> None:
        raise NotImplementedError

    def regressions(self) -> list[Regression]:
        """Minibatch(es) and their TD targets (timed as ``target``); the loss sums the terms."""
        raise NotImplementedError

    def implementations(self) -> dict[str, str]:
        """Which implementation runs each part (summary.json ``implementation``): ``numba`` (a
        kernel) or ``reference`` (NumPy on the learner's outputs), the learning step the learner's."""
        return {"acting": "reference", "target": "reference", "learning_step": self.learner.implementation}

    def compiled_acting(self) -> CompiledActing | None:
        """How the compiled decision loop acts like this agent, or None if it cannot."""
        return None

    def compiled_buffer_fields(self) -> tuple[str, ...] | None:
        """The replay buffer fields :meth:`remember` fills, one slot per step, for the compiled loop
        (``("state",)`` or all five); None if remembering is more than that."""
        return None

    def _loop_rules_declared(self) -> bool:
        """Does the compiled loop reproduce every loop rule (declared, none replaced per instance)?"""
        own = vars(self)
        return set(LOOP_RULES) <= set(self.compiled_rules) and not any(rule in own for rule in LOOP_RULES)

    def features_of(self, states: np.ndarray) -> np.ndarray:
        """Network input of a batch of states (a row lookup on compiled models)."""
        return np.ascontiguousarray(self.model.observe(np.asarray(states)), dtype=np.float32)

    def greedy_action(self, state: int) -> int:
        """:meth:`compute_greedy_action`, cached per state until the weights or noise change."""
        if self._cache_version != self.learner.version:
            self.greedy_cache.clear()
            self._cache_version = self.learner.version
        action = self.greedy_cache.get(state)
        if action is None:
            action = self.greedy_cache[state] = self.compute_greedy_action(state)
        return action

    def action_mask(self, state: int) -> np.ndarray:
        """The actions this agent chooses among in ``state`` (bool per action; exploration draws
        from them): the available ones."""
        return self.model.masks(np.asarray([state]))[0]

    def end_episode(self, last_state: int, terminated: bool) -> None:
        """Hook for n-step windows (the NBuffer); nothing by default."""

    def resample_noise(self) -> None:
        """NoisyNet: a new noise sample for the online network (a no-op for plain networks)."""
        if self.learner.noisy:
            self.learner.resample_noise("online")

    def can_learn(self, global_step: int) -> bool:
        return len(self.buffer) >= self.cfg.batch_size and global_step >= self.cfg.learning_starts

    def learn(self) -> None:
        """One learning step: TD targets, an Adam step, the soft target update, per head;
        noisy networks first draw new noise for online and target (one sample per minibatch)."""
        with self.timers.section("learning_step"):
            if self.learner.noisy:
                self.learner.resample_noise("online", "target")
            self._bonus[:] = 0.0, 0
            fitted = []
            for head in self.heads:
                self.head = head
                terms = self.regressions()
                with self.timers.section("backprop"):
                    fitted.append(head.learner.fit(terms))
                with self.timers.section("soft_update"):
                    head.learner.soft_update(self.cfg.tau)
            self.head = self.heads[0]
        stats = fitted[0]  # the extrinsic head's (the one evaluation uses)
        if len(fitted) > 1:
            extrinsic, intrinsic = stats.target, fitted[1].target
        else:
            total, count = self._bonus
            intrinsic = total / count if count else 0.0
            extrinsic = stats.target - intrinsic
        step = (stats.loss, stats.td_error, stats.value, extrinsic, intrinsic, stats.grad_norm)
        self._diagnostics = [total + value for total, value in zip(self._diagnostics, step)]
        self._learning_steps += 1

    def _recording(self, bonus_fn: BonusFn) -> BonusFn:
        def bonus(states: np.ndarray, actions: np.ndarray, next_states: np.ndarray) -> np.ndarray:
            values = bonus_fn(states, actions, next_states)
            self._bonus[0] += float(np.sum(values))
            self._bonus[1] += np.size(values)
            return values

        return bonus

    def episode_diagnostics(self) -> tuple[float, ...]:
        """The :data:`DIAGNOSTICS` of the episode just run; starts the next episode's."""
        steps = self._learning_steps
        # math.nan itself, so that rows compare equal (tuples compare items by identity first)
        means = [total / steps if steps else math.nan for total in self._diagnostics]
        self._diagnostics, self._learning_steps = [0.0] * len(means), 0
        return (*means, len(self.buffer))

    def values(self, which: str = "online") -> Callable[[np.ndarray], np.ndarray]:
        """V of a value network on state indices (float64), for the reference targets: the
        current head's network (``target``), or the value that acting follows (``online``:
        with separate values the sum of both heads')."""
        both = which == "online" and self.intrinsic is not None
        learners = [self.learner, self.intrinsic] if both else [self.head.learner]

        def value(states: np.ndarray) -> np.ndarray:
            if states.size == 0:
                return np.zeros(0)
            x = self.features_of(states)
            return sum(learner.outputs(x, which)[:, 0].astype(np.float64) for learner in learners)

        return value

    def state_dict(self) -> dict[str, Any]:
        extra = {} if self.intrinsic is None else {"intrinsic_learner": self.intrinsic.state_dict()}
        return {
            **extra,
            "learner": self.learner.state_dict(),
            "buffer": self.buffer.state_dict(),
            "cache": {"hits": self.cache.hits, "misses": self.cache.misses},
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.learner.load_state_dict(state["learner"])
        if self.intrinsic is not None:
            self.intrinsic.load_state_dict(state["intrinsic_learner"])
        self.buffer.load_state_dict(state["buffer"])
        self.cache = CacheStats(**state["cache"])
