"""Stochastic Go-Explore (thesis §5.2–5.3, Alg. 5; spec §4): return to a promising
trajectory's end, then explore from there.

    episode start:  explore directly with probability 1 − ε (always while the archive
                    holds fewer than ``min_size`` entries); otherwise sample a stored
                    trajectory [(s0, a0, s1), …, (s_{n−1}, a_{n−1}, s_n)] ∝ priority and
                    *return*: replay a_k while the state reached equals the stored s_{k+1}
    derailment:     at the first mismatch (or at step 0 if the episode's random start state
                    is not s0) the return ends and ε-greedy exploration takes over
    while exploring: after every step the episode's trajectory so far enters the archive
                    with priority = intrinsic value of its last step (ICM/RND, the module of
                    the ``icm``/``rnd`` technique) + return term − replay penalty
    completed return: the replayed entry's priority is refreshed with the current module

Everything else — ε-greedy exploration, the curiosity module's training and its bonus in
the TD targets — is exactly the ``icm``/``rnd`` technique (``cfg.kind``), which this class
wraps: Go-Explore = that technique + the archive.

The archive (trajectories as trie nodes in a sum tree, bounded memory, compiled steps)
is :class:`~dbql_cli.exploration.archive.Archive`.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from ..config import ExplorationConfig
from ..timers import Timers
from .archive import ADD, FOLLOW, REFRESH, Archive
from .base import LOOP_RULES, CompiledPlan, Exploration

__all__ = ["Archive", "GoExplore"]


class GoExplore(Exploration):
    """``goexplore_icm`` / ``goexplore_rnd``: the ``icm``/``rnd`` technique + the archive."""

    name = "goexplore"
    compiled_rules = LOOP_RULES  # the exploring phase's steps (a return keeps Python)
    #: the wrapped technique (``goexplore_<kind>``) → its class, filled in by the package
    inner_classes: dict[str, type[Exploration]] = {}

    def __init__(
        self,
        cfg: ExplorationConfig,
        model: Any,
        rng: np.random.Generator,
        timers: Timers | None = None,
        backprop: str = "numba",
    ) -> None:
        super().__init__(cfg, model, rng, timers, backprop)
        self.name = str(cfg.name)
        self.kind = self.name.removeprefix("goexplore_")
        self.inner = self.inner_classes[self.kind](cfg, model, rng, self.timers, backprop)
        # The archive takes a step when the technique has scored its intrinsic value: at
        # once with train.backprop=torch, else in one batch at the module's next update or
        # at the episode's end (bonus.py), with the module the step saw — the values of
        # one call per step up to float32 rounding, without a forward pass per step. Until
        # then the step waits in ``_steps``; nothing reads the archive in between (it is
        # sampled at episode start, saved between episodes).
        self.inner.on_scored = self._archive_steps
        self.archive = Archive(
            int(cfg.capacity),
            return_weight=float(cfg.return_weight),
            replay_penalty=float(cfg.replay_penalty),
        )
        self.counts = {"returns": 0, "completed": 0, "derailments": 0, "derailed_at_start": 0}
        self._reset_episode(-1)
        #: (actions, next states, rewards) of the compiled loop's exploring steps, sized on first use
        self._log: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None

    def _reset_episode(self, start: int) -> None:
        self.start = start
        self.node = -1  # the archive node of the episode's trajectory so far (-1: empty)
        self.plan: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # actions, states, nodes
        self.target = -1  # the sampled entry
        self.k = 0  # steps of the plan reproduced so far
        self.returned = self.derailed = False
        # steps not yet in the archive: (ADD, action, state, reward) or (FOLLOW | REFRESH, node, 0, 0)
        self._steps: list[tuple[int, int, int, float]] = []

    # -- delegated to icm/rnd ---------------------------------------------------------------

    @property
    def epsilon(self) -> float:
        return self.inner.epsilon

    @property
    def bonus_fn(self):
        return self.inner.bonus_fn

    @property
    def module(self):
        return self.inner.module

    # -- the loop's hooks -------------------------------------------------------------------

    def start_episode(self, state: int) -> None:
        self.inner.start_episode(state)
        self._reset_episode(state)
        if len(self.archive) < int(self.cfg.min_size):
            return
        p_return = self.inner.epsilon if self.cfg.return_epsilon is None else float(self.cfg.return_epsilon)
        if self.rng.random() >= p_return:
            return  # explore directly (probability 1 − ε)
        self.target = self.archive.sample(self.rng)
        self.archive.replayed(self.target)
        self.returned = True
        self.counts["returns"] += 1
        start, actions, states, nodes = self.archive.path(self.target)
        if start != state:  # a random initial state other than the trajectory's s0
            self.derailed = True
            self.counts["derailments"] += 1
            self.counts["derailed_at_start"] += 1
            return
        self.plan = (actions, states, nodes)

    def select_action(self, agent: Any, state: int) -> int:
        if self.plan is not None:
            return int(self.plan[0][self.k])
        return self.inner.select_action(agent, state)

    def observe(self, state: int, action: int, reward: float, next_state: int, terminated: bool) -> float:
        step = (ADD, action, next_state, reward)  # exploring: the trajectory so far enters the archive
        if self.plan is not None:
            actions, states, nodes = self.plan
            if next_state == states[self.k]:
                node = int(nodes[self.k])
                self.k += 1
                step = (FOLLOW, node, 0, 0.0)
                if self.k == actions.size:  # the stored trajectory's end: refresh, explore
                    step = (REFRESH, node, 0, 0.0)
                    self.counts["completed"] += 1
                    self.plan = None
            else:
                self.derailed = True  # derailment: this step already starts a new trajectory
                self.counts["derailments"] += 1
                self.plan = None
        self._steps.append(step)  # before the technique's observe, which may score it
        r_i = self.inner.observe(state, action, reward, next_state, terminated)
        if not self.inner.defer:
            self._archive_steps((r_i,))
        return r_i

    def compiled_plan(self) -> CompiledPlan | None:
        inner = self.inner.compiled_plan()
        own = self._loop_rules_declared()
        if self.plan is not None or inner is None or inner.pending is None or not own:
            return None  # returning (Python) or a technique without a pending batch
        size = inner.pending[1][0].size  # a segment logs at most the pending batch's size
        if self._log is None or self._log[0].size < size:
            self._log = (np.zeros(size, np.int64), np.zeros(size, np.int64), np.zeros(size, np.float64))
        return inner._replace(log=self._log)  # exploring: each step's ADD goes to the log

    def compiled_steps_done(self, pending: int, logged: int, update: bool) -> None:
        actions, next_states, rewards = (column[:logged].tolist() for column in self._log)
        self._steps.extend(zip([ADD] * logged, actions, next_states, rewards))
        self.inner.compiled_steps_done(pending, logged, update)

    def _archive_steps(self, rewards: np.ndarray | tuple[float, ...]) -> None:
        """Apply the waiting steps, in order, with their intrinsic values ``rewards``."""
        steps, self._steps = self._steps, []
        if len(steps) != len(rewards):
            raise RuntimeError(f"{len(rewards)} intrinsic values for {len(steps)} waiting archive steps")
        if not steps:
            return
        ops, values, next_states, step_rewards = zip(*steps)
        self.node = self.archive.apply(ops, values, next_states, step_rewards, rewards, self.start, self.node)

    def end_episode(self) -> None:
        self.inner.end_episode()

    def episode_intrinsic(self) -> float:
        return self.inner.episode_intrinsic()

    @property
    def return_length(self) -> int:
        return self.k

    def episode_stats(self) -> tuple[bool, int, bool]:
        return self.returned, self.k, self.derailed

    def stats(self) -> dict[str, Any]:
        return {"archive": {**self.archive.stats(), **self.counts}}

    # -- resume -------------------------------------------------------------------------------

    def state_dict(self) -> dict[str, Any]:
        return {
            "inner": self.inner.state_dict(),
            "archive": self.archive.state_dict(),
            "counts": dict(self.counts),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.inner.load_state_dict(state["inner"])
        self.archive.load_state_dict(state["archive"])
        self.counts = {k: int(v) for k, v in state["counts"].items()}
