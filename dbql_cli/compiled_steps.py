"""The training loop's decisions as one compiled kernel (``train.backprop=numba``,
docs/internals.md "The compiled decision loop"): :func:`decision_steps` runs the decisions up
to the next event needing Python, with the Python loop's draws and greedy actions.
"""

from __future__ import annotations

from typing import Any, NamedTuple

import numpy as np
from numba import njit

from . import pcg64
from .nn import kernels

#: :func:`decision_steps` stopped after a step because ...
END = 1  # ... the episode ended (terminal state or horizon T)
LEARN = 2  # ... a learning step is due
UPDATE = 4  # ... the technique's pending batch is full (curiosity update)
#: ... before a step: the state has no action to choose from (the Python loop takes it)
PYTHON = 8


@njit(cache=True, error_model="numpy")
def _kth_available(action_mask, masked, state, k):
    """``flatnonzero(mask)[k]`` of the state's choices (all actions when not ``masked``)."""
    if not masked:
        return k
    seen = 0
    for a in range(action_mask.shape[1]):
        if action_mask[state, a]:
            if seen == k:
                return a
            seen += 1
    return -1


@njit(cache=True, error_model="numpy")
def _sample_outcome(p, u, pair_ptr, cum):
    """``ScalarTables``' outcome of pair ``p`` for the draw ``u``:
    ``min(bisect_right(cum, p + u, lo, hi), hi - 1)`` (``lo`` if the pair has one)."""
    lo, hi = pair_ptr[p], pair_ptr[p + 1]
    if hi - lo == 1:
        return lo
    x = p + u
    a, b = lo, hi
    while a < b:  # bisect_right
        mid = (a + b) // 2
        if x < cum[mid]:
            b = mid
        else:
            a = mid + 1
    return min(a, hi - 1)


class Limits(NamedTuple):
    horizon: int  # T
    learn_every: int
    batch_size: int
    learning_starts: int


class Draws(NamedTuple):
    """The run's PCG64 state views (:mod:`dbql_cli.pcg64`)."""

    explore_meta: np.ndarray
    explore_words: np.ndarray
    env_words: np.ndarray


class ModelArrays(NamedTuple):
    """The compiled model's arrays the decisions read."""

    pair_index: np.ndarray
    pair_ptr: np.ndarray
    cum: np.ndarray
    out_next: np.ndarray
    out_reward: np.ndarray
    out_prob: np.ndarray
    terminal: np.ndarray
    state_ptr: np.ndarray
    pair_action: np.ndarray
    action_mask: np.ndarray
    invalid_reward: float


class Acting(NamedTuple):
    value: bool  # DBQL's rule through V (else DQN's argmax Q)
    masked: bool
    features: np.ndarray
    gamma: float
    cache_stamp: np.ndarray  # the greedy action of each state under learner version stamp[state]
    cache_action: np.ndarray


class Memory(NamedTuple):
    """The replay buffer's fields (one-field buffers get empty dummies for the rest)."""

    state: np.ndarray
    action: np.ndarray
    reward: np.ndarray
    next_state: np.ndarray
    done: np.ndarray
    full: bool
    capacity: int


class Pending(NamedTuple):
    """A curiosity update's batch and Go-Explore's log (empty arrays where unused)."""

    state: np.ndarray
    action: np.ndarray
    next_state: np.ndarray
    log_action: np.ndarray
    log_next: np.ndarray
    log_reward: np.ndarray


@njit(cache=True, error_model="numpy")
def decision_steps(
    counters, state, ret, epsilon, draw_epsilon, version, limits, draws, model, acting, weights, memory, pending,
):  # fmt: skip
    """Decisions from ``state`` until an event: (state, return, flags, see :data:`END` …).
    ``counters`` (int64, in place): [length, global_step, buffer pos, buffer size, pending
    count (−1: no batch), logged steps (−1: no log)]; rewards are summed in order, as the loop does."""
    w1, b1, w2, b2, w3, b3 = weights
    length, global_step = counters[0], counters[1]
    pos, size, count, logged = counters[2], counters[3], counters[4], counters[5]
    masked, mask = acting.masked, model.action_mask
    flags = 0
    while flags == 0:
        n_choices = model.state_ptr[state + 1] - model.state_ptr[state] if masked else mask.shape[1]
        if n_choices == 0:
            flags = PYTHON
            break
        # EGreedy.select_action: one uniform draw, then a uniform choice or the greedy action
        explore = False
        if draw_epsilon:
            explore = pcg64.random(draws.explore_words) < epsilon
        if explore:
            k = pcg64.integers(draws.explore_meta, draws.explore_words, n_choices)
            action = _kth_available(mask, masked, state, k)
        elif acting.cache_stamp[state] == version:
            action = acting.cache_action[state]
        else:
            if acting.value:
                action = kernels.greedy_action(
                    state, model.state_ptr, model.pair_ptr, model.pair_action, model.out_next, model.out_prob,
                    model.out_reward, model.terminal, acting.features, w1, b1, w2, b2, w3, b3, acting.gamma,
                )  # fmt: skip
            else:
                action = kernels.q_greedy_action(state, acting.features, mask, masked, w1, b1, w2, b2, w3, b3)
            acting.cache_stamp[state] = version
            acting.cache_action[state] = action
        # Stepper.step: an unavailable action keeps the state (no draw)
        p = model.pair_index[state, action]
        if p < 0:
            next_state, reward = state, model.invalid_reward
        else:
            o = _sample_outcome(p, pcg64.random(draws.env_words), model.pair_ptr, model.cum)
            next_state, reward = model.out_next[o], np.float64(model.out_reward[o])
        done = model.terminal[next_state]
        # agent.remember: the replay buffer's next slot
        memory.state[pos] = state
        if memory.full:
            memory.action[pos] = action
            memory.reward[pos] = reward
            memory.next_state[pos] = next_state
            memory.done[pos] = done
        pos = pos + 1 if pos + 1 < memory.capacity else 0
        if size < memory.capacity:
            size += 1
        # exploration.observe: Go-Explore's archive step, the curiosity module's batch
        if logged >= 0:
            pending.log_action[logged] = action
            pending.log_next[logged] = next_state
            pending.log_reward[logged] = reward
            logged += 1
        if count >= 0:
            pending.state[count], pending.action[count], pending.next_state[count] = state, action, next_state
            count += 1
            if count == pending.state.size:
                flags |= UPDATE
        ret += reward
        length += 1
        global_step += 1
        if (
            global_step % limits.learn_every == 0
            and size >= limits.batch_size
            and global_step >= limits.learning_starts
        ):
            flags |= LEARN
        state = next_state
        if done or length >= limits.horizon:
            flags |= END
    counters[0], counters[1], counters[2], counters[3], counters[4], counters[5] = (
        length, global_step, pos, size, count, logged,
    )  # fmt: skip
    return state, ret, flags


class CompiledSteps:
    """:func:`decision_steps` bound to one run's model, streams, agent and buffer."""

    def __init__(
        self,
        model: Any,
        env: pcg64.Stream,
        explore: pcg64.Stream,
        agent: Any,
        acting: Any,
        buffer_fields: tuple[str, ...],
        invalid_action_reward: float,
        horizon: int,
    ) -> None:
        self.agent, self.explore_stream, self.env_stream = agent, explore, env
        self._weights = acting.weights
        buffer = agent.buffer
        fields = buffer.fields(buffer_fields)
        full = len(fields) == 5
        if not full:  # dummies of the full buffer's types
            fields += [np.zeros(0, dtype) for dtype in (np.int64, np.float32, np.int64, np.bool_)]
        self.buffer = buffer
        self.memory = Memory(*fields, full, buffer.capacity)
        cfg = agent.cfg
        self.limits = Limits(
            int(horizon), int(cfg.learn_every), int(cfg.batch_size), int(cfg.learning_starts)
        )
        m = model
        self.model = ModelArrays(
            m.pair_index, m.pair_ptr, m.outcome_cum, m.out_next, m.out_reward, m.out_prob, m.terminal,
            m.state_ptr, m.pair_action, m.action_mask, float(invalid_action_reward),
        )  # fmt: skip
        self.acting = Acting(
            bool(acting.value), bool(acting.masked), acting.features, float(acting.gamma),
            np.full(m.num_states, -1, dtype=np.int64), np.zeros(m.num_states, dtype=np.int64),
        )  # fmt: skip
        self.draws = Draws(explore.meta, explore.words, env.words)
        self.counters = np.zeros(6, dtype=np.int64)
        none_i, none_f = np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.float64)
        self._no_pending, self._no_log = (none_i, none_i, none_i), (none_i, none_i, none_f)
        self._warm_up(int(m.init_states[0]))

    @classmethod
    def build(cls, model: Any, env_rng: np.random.Generator, explore_rng: np.random.Generator, agent: Any,
              invalid_action_reward: float, horizon: int) -> CompiledSteps | None:  # fmt: skip
        """The kernel for this run, or None where its decisions need the Python loop."""
        if not hasattr(model, "outcome_cum"):
            return None
        acting, fields = agent.compiled_acting(), agent.compiled_buffer_fields()
        if acting is None or fields is None:
            return None
        env, explore = pcg64.stream(env_rng), pcg64.stream(explore_rng)
        if env is None or explore is None:
            return None
        return cls(model, env, explore, agent, acting, fields, invalid_action_reward, horizon)

    def _warm_up(self, state: int) -> None:
        """Compile (or load) the kernel now: one decision on copies of the streams, buffer and cache."""
        words = [np.array(a) for a in self.draws]
        memory = self.memory._replace(
            **{f: np.zeros(1, a.dtype) for f, a in zip(Memory._fields[:5], self.memory)}
        )
        acting = self.acting._replace(cache_stamp=np.full_like(self.acting.cache_stamp, -1))
        acting = acting._replace(cache_action=np.zeros_like(acting.cache_action))
        pending = Pending(*self._no_pending, *self._no_log)
        counters = np.array([0, 0, 0, 0, -1, -1], dtype=np.int64)
        decision_steps(
            counters, state, 0.0, 0.5, True, 0, self.limits._replace(horizon=1), Draws(*words), self.model,
            acting, tuple(self._weights()), memory._replace(capacity=1), pending,
        )  # fmt: skip

    def run(self, state: int, ret: float, length: int, global_step: int, plan: Any) -> tuple[int, float, int]:
        """:func:`decision_steps` under the technique's ``plan`` (:meth:`Exploration.compiled_plan`)."""
        c, b = self.counters, self.buffer
        c[0], c[1] = length, global_step
        c[2], c[3] = b.cursor()
        c[4], pend = (-1, self._no_pending) if plan.pending is None else (plan.pending[0], plan.pending[1])
        c[5], log = (-1, self._no_log) if plan.log is None else (0, plan.log)
        state, ret, flags = decision_steps(
            c, state, ret, float(plan.epsilon), plan.draw_epsilon, self.agent.learner.version, self.limits,
            self.draws, self.model, self.acting, tuple(self._weights()), self.memory, Pending(*pend, *log),
        )  # fmt: skip
        b.set_cursor(int(c[2]), int(c[3]))
        return int(state), ret, int(flags)
