"""The training loop's decisions as one compiled kernel (``train.backprop=numba``).

Between two learning steps, ``Trainer.run_episode`` makes up to ``learn_every`` decisions:
choose an action (ε-greedy, or greedy with NoisyNet's held sample), sample the model's
outcome, store the transition, hand it to the technique. In Python that costs ~6 µs per
decision, more than its arithmetic. On a compiled model, for the agents whose memory is a
plain replay buffer (``dbql``/``dbql_dp``, ``dqn``) and the techniques whose step is
array bookkeeping (``egreedy``; ``noisynet`` with one sample per learning step; ``icm``
and ``rnd`` collecting their update's batch; Go-Explore's exploring phase logging its
archive steps), :func:`decision_steps` runs the decisions up to the next event that needs
Python — a learning step, a curiosity update, the episode's end — in one call.

It makes the same random draws in the same order from the same generators: the kernel
advances the run's PCG64 generators on their own state (:mod:`dbql_cli.pcg64`, NumPy's
``random()`` and ``integers(0, n)``; a run on another bit generator keeps the Python loop).
The greedy action is the same kernel
the agents call (``compiled.greedy_action`` / ``q_greedy_action``), kept per state until
the weights change (:attr:`Agent.weights_version`), like the agents' own cache. So a run's
numbers are those of the Python loop, bit for bit (tests/test_compiled_steps.py).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numba import njit

from . import pcg64
from .agents import compiled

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


@njit(cache=True, error_model="numpy")
def decision_steps(
    counters, state, ret,
    horizon, learn_every, batch_size, learning_starts,
    explore_meta, explore_words, epsilon, draw_epsilon,
    env_words, pair_index, pair_ptr, cum, out_next, out_reward, terminal, invalid_reward,
    value_acting, state_ptr, pair_action, out_prob, features, gamma, action_mask, masked,
    w1, b1, w2, b2, w3, b3,
    cache_stamp, cache_action, version,
    buf_state, buf_action, buf_reward, buf_next, buf_done, full_transitions, capacity,
    pend_state, pend_action, pend_next, log_action, log_next, log_reward,
):  # fmt: skip
    """Decisions from ``state`` until an event (the returned flags, see :data:`END` …).

    ``counters`` (int64, updated in place): [length, global_step, buffer pos, buffer size,
    pending count (−1: no pending batch), logged steps (−1: no log)]. Returns
    (state, return, flags); the return accumulates each reward in order, as the loop does.
    """
    length, global_step = counters[0], counters[1]
    pos, size, pending, logged = counters[2], counters[3], counters[4], counters[5]
    flags = 0
    while flags == 0:
        n_choices = state_ptr[state + 1] - state_ptr[state] if masked else action_mask.shape[1]
        if n_choices == 0:
            flags = PYTHON
            break
        # EGreedy.select_action: one uniform draw, then a uniform choice or the greedy action
        explore = False
        if draw_epsilon:
            explore = pcg64.random(explore_words) < epsilon
        if explore:
            action = _kth_available(
                action_mask, masked, state, pcg64.integers(explore_meta, explore_words, n_choices)
            )
        elif cache_stamp[state] == version:
            action = cache_action[state]
        else:
            if value_acting:
                action = compiled.greedy_action(
                    state, state_ptr, pair_ptr, pair_action, out_next, out_prob, out_reward, terminal,
                    features, w1, b1, w2, b2, w3, b3, gamma,
                )  # fmt: skip
            else:
                action = compiled.q_greedy_action(
                    state, features, action_mask, masked, w1, b1, w2, b2, w3, b3
                )
            cache_stamp[state] = version
            cache_action[state] = action
        # Stepper.step: an unavailable action keeps the state (no draw)
        p = pair_index[state, action]
        if p < 0:
            next_state, reward = state, invalid_reward
        else:
            o = _sample_outcome(p, pcg64.random(env_words), pair_ptr, cum)
            next_state, reward = out_next[o], np.float64(out_reward[o])
        done = terminal[next_state]
        # agent.remember: the replay buffer's next slot
        buf_state[pos] = state
        if full_transitions:
            buf_action[pos] = action
            buf_reward[pos] = reward
            buf_next[pos] = next_state
            buf_done[pos] = done
        pos = pos + 1 if pos + 1 < capacity else 0
        if size < capacity:
            size += 1
        # exploration.observe: Go-Explore's archive step, the curiosity module's batch
        if logged >= 0:
            log_action[logged], log_next[logged], log_reward[logged] = action, next_state, reward
            logged += 1
        if pending >= 0:
            pend_state[pending], pend_action[pending], pend_next[pending] = state, action, next_state
            pending += 1
            if pending == pend_state.size:
                flags |= UPDATE
        ret += reward
        length += 1
        global_step += 1
        if global_step % learn_every == 0 and size >= batch_size and global_step >= learning_starts:
            flags |= LEARN
        state = next_state
        if done or length >= horizon:
            flags |= END
    counters[0], counters[1], counters[2], counters[3], counters[4], counters[5] = (
        length, global_step, pos, size, pending, logged,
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
        acting: tuple[bool, bool, Any],
        buffer_fields: tuple[str, ...],
        invalid_action_reward: float,
        horizon: int,
    ) -> None:
        self.agent, self.explore, self.env = agent, explore, env
        self.value_acting, self.masked, self._weights = acting
        buffer = agent.buffer
        fields = [buffer.data[name] for name in buffer_fields]
        self.full = len(fields) == 5
        if not self.full:  # dummies of the full buffer's types
            fields += [
                np.zeros(0, np.int64),
                np.zeros(0, np.float32),
                np.zeros(0, np.int64),
                np.zeros(0, np.bool_),
            ]
        self.buffer, self.fields = buffer, tuple(fields)
        m, cfg = model, agent.cfg
        self.limits = (int(horizon), int(cfg.learn_every), int(cfg.batch_size), int(cfg.learning_starts))
        self.model_args = (
            m.pair_index, m.pair_ptr, m.outcome_cum, m.out_next, m.out_reward, m.terminal, float(invalid_action_reward),
        )  # fmt: skip
        self.acting_args = (
            m.state_ptr, m.pair_action, m.out_prob, agent._features, float(agent.gamma), m.action_mask,
        )  # fmt: skip
        # the greedy action of each state under weights_version cache_stamp[state]
        self.cache_stamp = np.full(m.num_states, -1, dtype=np.int64)
        self.cache_action = np.zeros(m.num_states, dtype=np.int64)
        self.counters = np.zeros(6, dtype=np.int64)
        self._none = (np.zeros(0, dtype=np.int64),) * 5 + (np.zeros(0, dtype=np.float64),)
        self._warm_up(int(m.init_states[0]))

    @classmethod
    def build(cls, model: Any, env_rng: np.random.Generator, explore_rng: np.random.Generator, agent: Any,
              invalid_action_reward: float, horizon: int) -> CompiledSteps | None:  # fmt: skip
        """The kernel for this run, or None where its decisions need the Python loop."""
        env, explore = pcg64.stream(env_rng), pcg64.stream(explore_rng)
        if env is None or explore is None or not hasattr(model, "outcome_cum"):
            return None
        acting, fields = agent.compiled_acting(), agent.compiled_buffer_fields()
        if acting is None or fields is None:
            return None
        return cls(model, env, explore, agent, acting, fields, invalid_action_reward, horizon)

    def _warm_up(self, state: int) -> None:
        """Compile (or load) the kernel now, off the training clock: one decision on
        throwaway streams, buffer and cache."""
        env, explore = (
            pcg64.stream(np.random.Generator(np.random.PCG64()))
            for _ in range(2)
        )  # fmt: skip
        fields = tuple(np.zeros(1, f.dtype) for f in self.fields)
        counters = np.array([0, 0, 0, 0, -1, -1], dtype=np.int64)
        decision_steps(
            counters, state, 0.0, 1, 1, 1, 0,
            explore.meta, explore.words, 0.5, True, env.words, *self.model_args,
            self.value_acting, *self.acting_args, self.masked, *self._weights(),
            np.full_like(self.cache_stamp, -1), np.zeros_like(self.cache_action), 0,
            *fields, self.full, 1, *self._none,
        )  # fmt: skip

    def run(self, state: int, ret: float, length: int, global_step: int, plan: Any) -> tuple[int, float, int]:
        """Decisions from ``state`` (``length`` made in the episode so far) under the
        technique's ``plan`` (:meth:`Exploration.compiled_plan`) up to the next event:
        (state, return, flags); the counters hold the rest."""
        c, b = self.counters, self.buffer
        c[0], c[1], c[2], c[3] = length, global_step, b.pos, b.size
        pending, log, none = plan.pending, plan.log, self._none
        c[4], pend = (-1, none[:3]) if pending is None else (pending[0], pending[1])
        c[5], log_arrays = (-1, none[3:]) if log is None else (0, log)
        state, ret, flags = decision_steps(
            c, state, ret, *self.limits,
            self.explore.meta, self.explore.words, float(plan.epsilon), plan.draw_epsilon, self.env.words,
            *self.model_args,
            self.value_acting, *self.acting_args, self.masked, *self._weights(),
            self.cache_stamp, self.cache_action, self.agent.weights_version,
            *self.fields, self.full, b.capacity,
            *pend, *log_arrays,
        )  # fmt: skip
        b.pos, b.size = int(c[2]), int(c[3])
        return int(state), ret, int(flags)
