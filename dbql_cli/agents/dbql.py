"""Description-based Q-learning (spec §3 agents 2–5): V_θ acts through the known transition
function, a = argmax_a Σ_{s'} T(s, a)(s')·[r + γ·V_θ(s')] (thesis Eq. 2.4, V(terminal) = 0),
and learns by sample updates (``DBQLSample``, Alg. 2, with n > 1 also the NBuffer's
windows) or by exact n-step expected updates (``DBQLExpected``, Alg. 3).
"""

from __future__ import annotations

import numpy as np

from ..envs.bellman import greedy_actions
from ..nn import kernels
from .base import LOOP_RULES, Agent, CompiledActing, Regression
from .buffers import NStepBuffer, NStepWindow, ReplayBuffer
from .targets import dp_targets, sample_targets


class ValueAgent(Agent):
    """Acting through the transition function with V_θ (shared by all DBQL agents)."""

    kind = "value"

    def compute_greedy_action(self, state: int) -> int:
        if self.kernel_features is not None:
            m = self.model
            return kernels.greedy_action(
                state, m.state_ptr, m.pair_ptr, m.pair_action, m.out_next, m.out_prob, m.out_reward, m.terminal,
                self.kernel_features, *self.acting_weights(), self.gamma,
            )  # fmt: skip
        return int(greedy_actions(np.asarray([state]), self.values("online"), self.model, self.gamma)[0])

    def acting_weights(self) -> list[np.ndarray]:
        """Kernel weights of the value that acting follows: the online network, or with separate
        values one network that computes V_E + V_I (the two side by side: hidden layers
        concatenated, the second block-diagonal, the outputs summed)."""
        if self.intrinsic is None:
            return self.learner.kernel_weights("online")
        version = (self.learner.version, self.intrinsic.version)
        if getattr(self, "_joint_version", None) != version:
            (w1, b1, w2, b2, w3, b3), (v1, c1, v2, c2, v3, c3) = (
                learner.kernel_weights("online") for learner in (self.learner, self.intrinsic)
            )
            hidden = np.zeros((w2.shape[0] + v2.shape[0], w2.shape[1] + v2.shape[1]), np.float32)
            hidden[: w2.shape[0], : w2.shape[1]], hidden[w2.shape[0] :, w2.shape[1] :] = w2, v2
            self._joint = [
                np.concatenate([w1, v1]), np.concatenate([b1, c1]), hidden, np.concatenate([b2, c2]),
                np.ascontiguousarray(np.concatenate([w3, v3], axis=1)), b3 + c3,
            ]  # fmt: skip
            self._joint_version = version
        return self._joint

    def implementations(self) -> dict[str, str]:
        return {
            **super().implementations(),
            "acting": "numba" if self.kernel_features is not None else "reference",
        }

    def compiled_acting(self) -> CompiledActing | None:
        if self.kernel_features is None or not self._loop_rules_declared():
            return None
        return CompiledActing(True, True, self.acting_weights, self.kernel_features, self.gamma)


class DBQLExpected(ValueAgent):
    """``dbql`` (n = 1) and ``dbql_dp`` (any n): the buffer holds visited states, the target is
    computed from the model at learning time."""

    name = "dbql_dp"
    compiled_rules = LOOP_RULES

    def __init__(self, *args, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.kernel_target = self.kernel_features is not None
        if self.kernel_target:
            m, none = self.model, np.zeros(0, dtype=np.int64)
            self._mark = np.full(m.num_states, -1, dtype=np.int64)
            self._scratch = np.zeros(m.num_states)
            self._no_bonus = np.zeros(0)
            if self.intrinsic is not None:  # the intrinsic head's rewards (separate values)
                self._no_reward = np.zeros_like(m.out_reward)
            nodes, ptr, _, _ = self._tree(none)  # compile or load the kernels now
            self._values(nodes, ptr, self._no_bonus)
            kernels.outcome_transitions(none, m.state_ptr, m.pair_ptr, m.pair_action, m.out_next)

    def make_buffer(self) -> ReplayBuffer:
        return ReplayBuffer(self.cfg.buffer_capacity, {"state": np.int64})

    def remember(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> None:
        self.buffer.add_one(state)

    def compiled_buffer_fields(self) -> tuple[str, ...] | None:
        return ("state",)

    def implementations(self) -> dict[str, str]:
        return {**super().implementations(), "target": "numba" if self.kernel_target else "reference"}

    def regressions(self) -> list[Regression]:
        states = self.buffer.sample_one(self.cfg.batch_size, self.rng)
        with self.timers.section("target"):
            if self.kernel_target:
                td_target = self._kernel_targets(states)
            else:
                value = self.values("target")
                head = self.head
                td_target = dp_targets(
                    states, value, self.model, self.gamma, self.n,
                    bonus_fn=head.bonus_fn, stats=self.cache, extrinsic=head.extrinsic,
                )  # fmt: skip
        return [Regression(states, td_target)]

    def _kernel_targets(self, states: np.ndarray) -> np.ndarray:
        """:func:`dp_targets` (same bonus, same cache statistics) as kernels."""
        m = self.model
        nodes, ptr, root_inv, lookups = self._tree(states)
        bonus = self._no_bonus
        if self.head.bonus_fn is not None:
            inner = nodes[: ptr[self.n]]
            s, a, s2 = kernels.outcome_transitions(inner, m.state_ptr, m.pair_ptr, m.pair_action, m.out_next)
            bonus = np.asarray(self.head.bonus_fn(s, a, s2), dtype=np.float64)
        self.cache.hits += lookups - nodes.size
        self.cache.misses += nodes.size
        return self._values(nodes, ptr, bonus)[root_inv]

    def _tree(self, states: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
        m = self.model
        return kernels.dp_tree(states, self.n, m.state_ptr, m.pair_ptr, m.out_next, m.terminal, self._mark)

    def _values(self, nodes: np.ndarray, ptr: np.ndarray, bonus: np.ndarray) -> np.ndarray:
        m, head = self.model, self.head
        return kernels.dp_values(
            nodes, ptr, m.state_ptr, m.pair_ptr, m.out_next, m.out_prob,
            m.out_reward if head.extrinsic else self._no_reward, m.terminal,
            self.kernel_features, *head.learner.kernel_weights("target"), self.gamma, bonus, self._scratch,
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
        fields = dict(state=np.int64, action=np.int64, reward=np.float64, next_state=np.int64, done=np.bool_)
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
            head = self.head
            rewards = head.rewards(batch["reward"])
            if head.bonus_fn is not None:
                rewards = rewards + head.bonus_fn(batch["state"], batch["action"], batch["next_state"])
            y1 = sample_targets(
                rewards, batch["next_state"], batch["done"], self.values("target"), self.gamma
            )
        terms = [Regression(batch["state"], y1)]
        if self.n > 1:
            nbatch = self.nbuffer.sample(self.cfg.batch_size, self.rng)
            with self.timers.section("target"):
                done = nbatch["discount"] == 0.0
                ret = self.nbuffer.returns(nbatch, head.bonus_fn, extrinsic=head.extrinsic)
                yn = sample_targets(
                    ret, nbatch["last_state"], done, self.values("target"), nbatch["discount"]
                )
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
