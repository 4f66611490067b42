"""DBQL_M^n, the matrix agent (spec §3 agent 6, thesis §4.3 and Alg. 4).

y = max(R̂ + C ⊙ V_θ'(S)) over the paths of length ≤ n from s (R̂ weighted discounted
rewards, C leaf weights, S leaves): a max over paths, not actions, so not the Bellman
target (thesis Fig. 4.2). The matrices are built in batches into a bounded ``PathCache``;
a bonus (ICM/RND) is added to R̂ per step at learning time.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..nn import kernels
from .base import Regression
from .buffers import PathCache
from .dbql import DBQLExpected
from .targets import Paths, enumerate_paths, matrix_targets, path_bonus


class DBQLMatrix(DBQLExpected):
    """``dbql_m``: ``dbql_dp``'s buffer of visited states, their path matrices in a path cache."""

    name = "dbql_m"

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self.weighted = bool(getattr(self.cfg, "weighted", True))
        limit = int(float(getattr(self.cfg, "cache_mb", 512.0)) * 2**20)
        self.paths = PathCache(limit, self.build_matrices)
        self.cache = self.paths  # timers.json "cache": the path cache's usage
        self._built_at = 0  # the buffer slot of the first state stored since the last build
        if self.kernel_target:
            self._uniq = np.empty(self.model.num_states, dtype=np.int64)

    def stored_since_build(self) -> list[int]:
        """The states stored since the last build: prefetched by the next one."""
        pos, size = self.buffer.cursor()
        (stored,) = self.buffer.fields(("state",))
        start = self._built_at
        return (
            stored[start:pos] if start <= pos else np.concatenate([stored[start:size], stored[:pos]])
        ).tolist()

    def build_matrices(self, states: np.ndarray) -> Paths:
        """R̂, C, S (Alg. 4 line 14 ``update_matrices``) of a batch of states."""
        bonus = self.bonus_fn is not None  # each step's bonus is added at learning time
        return enumerate_paths(
            states, self.model, self.gamma, self.n, weighted=self.weighted, steps=bonus, prune=not bonus
        )

    def regressions(self) -> list[Regression]:
        states = self.buffer.sample_one(self.cfg.batch_size, self.rng)
        with self.timers.section("matrix_build"):
            builds = self.paths.builds
            paths = self.paths.get(states, prefetch=self.stored_since_build)
            if self.paths.builds != builds:
                self._built_at = self.buffer.cursor()[0]
        with self.timers.section("target"):
            head = self.head
            # R̂, or for the intrinsic head (separate values) 0, plus each path's bonus
            ret = head.rewards(paths.ret)
            if head.bonus_fn is not None:
                ret = ret + path_bonus(paths, head.bonus_fn)
            if self.kernel_target:
                td_target = kernels.path_values(
                    paths.ptr, ret, paths.coef, paths.leaf, self.kernel_features,
                    *head.learner.kernel_weights("target"), self._mark, self._uniq,
                )  # fmt: skip
            else:
                td_target = matrix_targets(paths._replace(ret=ret), self.values("target"))
        return [Regression(states, td_target)]

    def state_dict(self) -> dict[str, Any]:
        state = super().state_dict()
        state["cache"] = self.paths.counters()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        counters = state["cache"]
        super().load_state_dict({**state, "cache": {k: counters[k] for k in ("hits", "misses")}})
        self.cache = self.paths  # the base class restores a DP CacheStats here
        self.paths.load_counters(counters)
