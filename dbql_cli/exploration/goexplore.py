"""Stochastic Go-Explore (thesis §5.2–5.3, Alg. 5; spec §4; docs/goexplore.md): the wrapped
``icm``/``rnd`` technique (ε-greedy, the curiosity module, its TD-target bonus) + the archive:
return to a sampled entry at an episode's start, explore from where the return ends.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from .archive import ADD, END, FOLLOW, REFRESH, Archive
from .base import LOOP_RULES, CompiledPlan, Exploration

__all__ = ["Archive", "GoExplore"]
COUNTS = ("returns", "completed", "derailments", "derailed_at_start", "replayed_steps")


class GoExplore(Exploration):
    """``goexplore_icm`` / ``goexplore_rnd``: the ``icm``/``rnd`` technique + the archive."""

    name = "goexplore"
    compiled_rules = LOOP_RULES  # the exploring phase's steps (a return keeps Python)
    #: the wrapped technique (``goexplore_<kind>``) → its class, filled in by the package
    inner_classes: dict[str, type[Exploration]] = {}

    def __init__(self, *args: Any, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        cfg = self.cfg
        self.name = str(cfg.name)
        self.kind = self.name.removeprefix("goexplore_")
        self.inner = self.inner_classes[self.kind](cfg, self.model, self.rng, self.timers, self.backprop)
        # A step waits (``_waiting``) until the technique has scored its intrinsic value: at
        # once with train.backprop=torch, else in one batch at the module's next update or
        # the episode's end (bonus.py), with the module the step saw; so at most a module
        # batch waits. Nothing reads the archive in between (it is sampled at episode
        # start, saved between episodes).
        self.inner.on_scored = self._archive_steps
        size = int(cfg.update_every)
        self._waiting = (*(np.zeros(size, np.int64) for _ in range(3)), np.zeros(size))
        self._n = 0  # steps waiting: (op, action or node, next state, reward) in the arrays
        self.archive = Archive(
            int(cfg.capacity),
            return_weight=float(cfg.return_weight),
            replay_penalty=float(cfg.replay_penalty),
            return_to_terminal=bool(cfg.return_to_terminal),
        )
        self.counts = dict.fromkeys(COUNTS, 0)
        self._reset_episode(-1)

    def _reset_episode(self, start: int) -> None:
        self.start = start
        self.node = -1  # the archive node of the episode's trajectory so far (-1: empty)
        self.plan: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None  # actions, states, nodes
        self.k = 0  # steps of the plan reproduced so far
        self.returned = self.derailed = False

    @property
    def epsilon(self) -> float:
        return self.inner.epsilon

    @property
    def bonus_fn(self):
        return self.inner.bonus_fn

    @property
    def module(self):
        return self.inner.module

    def start_episode(self, state: int) -> None:
        self.inner.start_episode(state)
        self._reset_episode(state)
        if len(self.archive) < int(self.cfg.min_size) or not self.archive.priorities.total > 0:
            return  # too few entries, or only terminal ones
        p_return = self.inner.epsilon if self.cfg.return_epsilon is None else float(self.cfg.return_epsilon)
        if self.rng.random() >= p_return:
            return  # explore directly (probability 1 − ε)
        target = self.archive.sample(self.rng)
        self.archive.replayed(target)
        self.returned = True
        self.counts["returns"] += 1
        start, actions, states, nodes = self.archive.path(target)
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
        step = (END if terminated else ADD, action, next_state, reward)  # exploring: the archive gets it
        if self.plan is not None:
            actions, states, nodes = self.plan
            if next_state == states[self.k]:
                self.k += 1
                step = (FOLLOW, int(nodes[self.k - 1]), 0, 0.0)
                if self.k == actions.size:  # the stored trajectory's end: refresh, explore
                    step = (REFRESH, step[1], 0, 0.0)
                    self.counts["completed"] += 1
                    self.plan = None
            else:
                self.derailed = True  # derailment: this step already starts a new trajectory
                self.counts["derailments"] += 1
                self.plan = None
        for column, value in zip(self._waiting, step):  # before the technique's observe, which may score it
            column[self._n] = value
        self._n += 1
        r_i = self.inner.observe(state, action, reward, next_state, terminated)
        if not self.inner.defer:
            self._archive_steps((r_i,))
        return r_i

    def compiled_plan(self) -> CompiledPlan | None:
        inner = self.inner.compiled_plan()
        if self.plan is not None or inner is None or inner.pending is None or not self._loop_rules_declared():
            return None  # returning (Python) or a technique without a pending batch
        # Exploring: the kernel logs (action, next state, reward) of each step after the
        # waiting ones (it stops when the module's batch is full, before these arrays are).
        return inner._replace(log=tuple(column[self._n :] for column in self._waiting[1:]))

    def compiled_steps_done(self, pending: int, logged: int, update: bool) -> None:
        ops, _, next_states, _ = self._waiting
        i, self._n = self._n, self._n + logged
        ops[i : self._n] = np.where(self.model.is_terminal(next_states[i : self._n]), END, ADD)
        self.inner.compiled_steps_done(pending, logged, update)

    def _archive_steps(self, rewards: np.ndarray | tuple[float, ...]) -> None:
        """Apply the waiting steps, in order, with their intrinsic values ``rewards``."""
        n, self._n = self._n, 0
        if n != len(rewards):
            raise RuntimeError(f"{len(rewards)} intrinsic values for {n} waiting archive steps")
        if n:
            steps = (column[:n] for column in self._waiting)
            self.node = self.archive.apply(*steps, rewards, self.start, self.node)

    def end_episode(self) -> None:
        self.inner.end_episode()
        self.counts["replayed_steps"] += self.k

    def episode_intrinsic(self) -> float:
        return self.inner.episode_intrinsic()

    def episode_stats(self) -> tuple[bool, int, bool]:
        return self.returned, self.k, self.derailed

    def stats(self) -> dict[str, Any]:
        """The archive's, the counts, and what a return achieved: the share that reached
        its entry's end and the mean replayed length."""
        returns = max(1, self.counts["returns"])
        achieved = {
            "completed_share": self.counts["completed"] / returns,
            "mean_replayed_length": self.counts["replayed_steps"] / returns,
        }
        return {"archive": {**self.archive.stats(), **self.counts, **achieved}}

    def state_dict(self) -> dict[str, Any]:
        return {
            "inner": self.inner.state_dict(),
            "archive": self.archive.state_dict(),
            "counts": dict(self.counts),
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.inner.load_state_dict(state["inner"])
        self.archive.load_state_dict(state["archive"])
        self.counts.update({k: int(v) for k, v in state["counts"].items()})
