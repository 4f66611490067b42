"""Description-based Q-learning (spec §3 agents 2–5): a state-value network V_θ that acts
through the known transition function (thesis Eq. 2.4),

    a_t = argmax_{a ∈ A(s)} Σ_{s'} T(s, a)(s') · [r + γ · V_θ(s')],   V(terminal) = 0,

and learns from one of two targets:

* ``DBQLSample`` (``dbql_s``): sample updates on stored transitions,
  y = r + γ·V_θ'(s'); with n > 1 also n-step windows from the NBuffer,
  yⁿ = R_t^n + γ^k·V_θ'(s_{t+k}), loss = (y − V_θ(s))² + (yⁿ − V_θ(s))²   (Alg. 2).
  The NBuffer keeps each window's raw steps and sums R_t^n at learning time, so an
  intrinsic bonus (ICM/RND) enters every step with the module's current value.
* ``DBQLExpected`` (``dbql``, ``dbql_dp``): expected updates on stored states,
  y = DP(s, n), the exact n-step expected target by dynamic programming      (Alg. 3).
"""

from __future__ import annotations

import numpy as np

from ..config import BY_HAND
from . import compiled
from .base import Agent, Regression
from .buffers import NStepBuffer, NStepWindow, ReplayBuffer
from .networks import ActingForward, acting_forward
from .targets import (
    dp_targets,
    greedy_action,
    numpy_value_function,
    sample_targets,
    value_function,
)


def _value_shaped(arrays: list[np.ndarray]) -> bool:
    """Are these the (weight, bias) pairs of three float32 layers ending in one output?"""
    return len(arrays) == 6 and arrays[4].shape[0] == 1 and all(a.dtype == np.float32 for a in arrays)


class ValueAgent(Agent):
    """Acting through the transition function with V_θ (shared by all DBQL agents)."""

    kind = "value"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # V_θ, one state at a time, through the acting forward
        self.v_acting = numpy_value_function(self.online, self.model, self.online_forward)
        # V_θ', batched (NumPy with train.backprop=numpy: no torch call in the learning step)
        target_value = numpy_value_function if self.backprop in BY_HAND else value_function
        self.v_target = target_value(self.target, self.model)
        self.acting_cache: dict = {}  # state → its CSR slices (the model is fixed)
        # train.backprop=numba on a compiled model: the acting rule as one kernel, with a
        # plain network's weights or a noisy one's built weights.
        self._compiled_acting = None
        if self._features is not None:
            plain = compiled.plain_mlp(self.online)
            built = getattr(self.online_forward, "weights", None)
            if plain is not None:
                self._compiled_acting = lambda: plain
            elif built is not None and _value_shaped(built()):
                self._compiled_acting = built
            if self._compiled_acting is not None:
                self._compiled_greedy(0)  # compile or load it now, off the training clock

    def compute_greedy_action(self, state: int) -> int:
        if self._compiled_acting is not None:
            return self._compiled_greedy(state)
        return greedy_action(state, self.v_acting, self.model, self.gamma, self.acting_cache)

    def compiled_acting(self):
        if self._compiled_acting is None or not self._acting_rules_are(_ACTING):
            return None
        return True, True, self._compiled_acting

    def _compiled_greedy(self, state: int) -> int:
        m = self.model
        return compiled.greedy_action(
            state, m.state_ptr, m.pair_ptr, m.pair_action, m.out_next, m.out_prob, m.out_reward, m.terminal,
            self._features, *self._compiled_acting(), self.gamma,
        )  # fmt: skip


class DBQLExpected(ValueAgent):
    """``dbql`` (n = 1) and ``dbql_dp`` (any n): the buffer holds visited states only; the
    target is computed at learning time from the model (batched DP over ``successors``)."""

    name = "dbql_dp"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        # train.backprop=numba, n = 1 on a compiled model: the target as one kernel
        # (compiled.expected_values), with its scratch arrays; _compiled_target gives the
        # target network's weights (a noisy one's built for its current sample: the learning
        # step draws one and the soft update moves μ and σ, so they are built per call).
        self._compiled_target = None
        if self._features is not None and self.n == 1:
            plain = compiled.plain_mlp(self.target)
            noisy = acting_forward(self.target)
            if plain is not None:
                self._compiled_target = lambda: plain
            elif isinstance(noisy, ActingForward) and _value_shaped(noisy.weights()):

                def built() -> list[np.ndarray]:
                    noisy.invalidate()
                    return noisy.weights()

                self._compiled_target = built
        if self._compiled_target is not None:
            m = self.model
            self._mark = np.full(m.num_states, -1, dtype=np.int64)
            self._uniq = np.empty(m.num_states, dtype=np.int64)
            self._no_bonus = np.zeros(0, dtype=np.float64)
            none = np.zeros(0, dtype=np.int64)  # compile or load them now
            self._compiled_values(none, self._no_bonus)
            compiled.outcome_transitions(none, m.state_ptr, m.pair_ptr, m.pair_action, m.out_next)
            compiled.unique_inverse(none, self._mark)

    def make_buffer(self) -> ReplayBuffer:
        return ReplayBuffer(self.cfg.buffer_capacity, {"state": np.int64})

    def remember(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> None:
        self.buffer.add_one(state)

    def compiled_buffer_fields(self) -> tuple[str, ...] | None:
        return ("state",) if type(self).remember is _REMEMBER else None

    def regressions(self) -> list[Regression]:
        states = self.buffer.sample_one(self.cfg.batch_size, self.rng)
        with self.timers.section("target"):
            if self._compiled_target is not None:
                td_target = self._compiled_targets(states)
            else:
                td_target = dp_targets(
                    states,
                    self.v_target,
                    self.model,
                    self.gamma,
                    self.n,
                    bonus_fn=self.bonus_fn,
                    stats=self.cache,
                )
        return [Regression(states, td_target)]

    def _compiled_targets(self, states: np.ndarray) -> np.ndarray:
        """:func:`dp_targets` with n = 1 (same bonus call, same cache statistics) through
        :func:`compiled.expected_values`."""
        m = self.model
        roots, root_inv = compiled.unique_inverse(states, self._mark)
        bonus = self._no_bonus
        if self.bonus_fn is not None:  # targets._outcome_bonus, the transitions from a kernel
            s, a, s2 = compiled.outcome_transitions(roots, m.state_ptr, m.pair_ptr, m.pair_action, m.out_next)
            bonus = np.asarray(self.bonus_fn(s, a, s2), dtype=np.float64)
        values, live, distinct = self._compiled_values(roots, bonus)
        self.cache.hits += states.size + live - roots.size - distinct
        self.cache.misses += roots.size + distinct
        return values[root_inv]

    def _compiled_values(self, roots: np.ndarray, bonus: np.ndarray) -> tuple[np.ndarray, int, int]:
        m = self.model
        return compiled.expected_values(
            roots, m.state_ptr, m.pair_ptr, m.out_next, m.out_prob, m.out_reward, m.terminal,
            self._features, *self._compiled_target(), self.gamma, bonus, self._mark, self._uniq,
        )  # fmt: skip


class DBQLSample(ValueAgent):
    """``dbql_s``: sample updates; n > 1 adds the NBuffer of n-step windows (Alg. 2)."""

    name = "dbql_s"

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        if self.n > 1:
            self.window = NStepWindow(self.n, self.gamma)
            self.nbuffer = NStepBuffer(self.cfg.buffer_capacity, self.n, self.gamma)

    def make_buffer(self) -> ReplayBuffer:
        fields = {
            "state": np.int64,
            "action": np.int64,
            "reward": np.float64,
            "next_state": np.int64,
            "done": np.bool_,
        }
        return ReplayBuffer(self.cfg.buffer_capacity, fields)

    def remember(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> None:
        self.buffer.add(state=state, action=action, reward=reward, next_state=next_state, done=terminated)
        if self.n > 1:
            for window in self.window.push(state, reward, next_state, terminated, action):
                self.nbuffer.add_window(window)

    def end_episode(self, last_state: int, terminated: bool) -> None:
        if self.n > 1:
            for window in self.window.end_episode(last_state):
                self.nbuffer.add_window(window)

    def can_learn(self, global_step: int) -> bool:
        return super().can_learn(global_step) and (self.n == 1 or len(self.nbuffer) > 0)

    def regressions(self) -> list[Regression]:
        batch = self.buffer.sample(self.cfg.batch_size, self.rng)
        with self.timers.section("target"):
            rewards = batch["reward"]
            if self.bonus_fn is not None:
                rewards = rewards + self.bonus_fn(batch["state"], batch["action"], batch["next_state"])
            y1 = sample_targets(rewards, batch["next_state"], batch["done"], self.v_target, self.gamma)
        terms = [Regression(batch["state"], y1)]
        if self.n > 1:
            nbatch = self.nbuffer.sample(self.cfg.batch_size, self.rng)
            with self.timers.section("target"):
                done = nbatch["discount"] == 0.0
                ret = self.nbuffer.returns(nbatch, self.bonus_fn)
                yn = sample_targets(ret, nbatch["last_state"], done, self.v_target, nbatch["discount"])
            terms.append(Regression(nbatch["state"], yn))
        return terms

    def state_dict(self) -> dict:
        state = super().state_dict()
        if self.n > 1:
            state["nbuffer"] = self.nbuffer.state_dict()
            state["window"] = self.window.state_dict()
        return state

    def load_state_dict(self, state: dict) -> None:
        super().load_state_dict(state)
        if self.n > 1:
            self.nbuffer.load_state_dict(state["nbuffer"])
            self.window.load_state_dict(state["window"])


#: the acting rule compiled_acting stands for, as imported (a later patch keeps the Python loop)
_ACTING = (Agent.greedy_action, ValueAgent.compute_greedy_action)
_REMEMBER = DBQLExpected.remember  # the one-slot state the compiled loop writes
