"""Statistical model checking of a deterministic policy on the batch env (spec §6).

N runs are simulated at once on :class:`~dbql_cli.envs.vector.BatchEnv`. A policy is
one action per state, or a function from state indices to actions, called once on all
decision states (:func:`~dbql_cli.dsmc.exact.policy_actions`); simulation is then pure
array indexing.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable

import numpy as np
import scipy.sparse as sp
from scipy.sparse import csgraph

from ..envs.model import CompiledModel, concat_ranges
from ..envs.vector import BatchEnv
from ..errors import DbqlError
from .bounds import Estimate, Precision, SequentialSchedule, estimate, narrow_enough
from .exact import check_inputs, policy_actions

Policy = np.ndarray | Callable[[np.ndarray], np.ndarray]

# Unbounded SMC needs *some* end: runs are capped here and the cap is reported (cut_off).
DEFAULT_MAX_RUN_LENGTH = 10_000
DEFAULT_BATCH_SIZE = 1 << 15


def check_available(model: CompiledModel, actions: np.ndarray) -> None:
    """Every non-terminal state's action is available (a one-line DbqlError otherwise)."""
    states = np.flatnonzero(~model.terminal)
    acts = actions[states]
    ok = (acts >= 0) & (acts < model.num_actions)
    ok[ok] = model.action_mask[states[ok], acts[ok]]
    if not ok.all():
        s = int(states[~ok][0])
        raise DbqlError(
            f"policy picks unavailable action {int(actions[s])} in state {s} "
            f"({int((~ok).sum())} non-terminal states affected)"
        )


def return_bounds(model: CompiledModel, horizon: int | None) -> tuple[float, float]:
    """[a, b] containing every run's return (needed by the Hoeffding bound)."""
    term = model.entry_reward[model.terminal].astype(np.float64)
    step = model.entry_reward[~model.terminal].astype(np.float64)
    lo = min(0.0, float(term.min())) if term.size else 0.0
    hi = max(0.0, float(term.max())) if term.size else 0.0
    s_lo = min(0.0, float(step.min())) if step.size else 0.0
    s_hi = max(0.0, float(step.max())) if step.size else 0.0
    if s_lo or s_hi:
        if horizon is None:
            raise DbqlError("unbounded SMC of returns needs rewards on terminal states only")
        lo, hi = lo + horizon * s_lo, hi + horizon * s_hi
    if lo == hi:
        hi = lo + 1.0  # a degenerate range would make every bound 0/0
    return lo, hi


def never_terminating(model: CompiledModel, actions: np.ndarray) -> np.ndarray:
    """States from which the policy's chain can never reach a terminal state.

    A graph pre-pass (no probabilities): a run that enters such a state neither reaches
    the goal nor collects a reward again, so simulating it further only burns time — and
    in unbounded SMC it would otherwise end as an uninformative cut-off.
    """
    S = model.num_states
    live = np.flatnonzero(~model.terminal)
    pairs = model.pair_index[live, actions[live]]
    counts = np.diff(model.pair_ptr)[pairs]
    src = np.repeat(live, counts)
    starts = model.pair_ptr[pairs]
    outs = concat_ranges(starts, counts)
    dst = model.out_next[outs].astype(np.int64)
    # Reverse edges, plus a super-source S → every terminal state; BFS from it.
    terminal = np.flatnonzero(model.terminal)
    rows = np.concatenate([dst, np.full(terminal.size, S)])
    cols = np.concatenate([src, terminal])
    rev = sp.csr_matrix((np.ones(rows.size, dtype=np.int8), (rows, cols)), shape=(S + 1, S + 1))
    reach = csgraph.breadth_first_order(rev, S, directed=True, return_predecessors=False)
    stuck = np.ones(S + 1, dtype=bool)
    stuck[reach] = False
    return stuck[:S]


@dataclasses.dataclass
class RunStats:
    """Sufficient statistics of simulated runs."""

    n: int = 0
    goals: int = 0
    return_sum: float = 0.0
    return_sq_sum: float = 0.0
    cut_off: int = 0

    def add(self, other: RunStats) -> None:
        self.n += other.n
        self.goals += other.goals
        self.return_sum += other.return_sum
        self.return_sq_sum += other.return_sq_sum
        self.cut_off += other.cut_off


def simulate(
    model: CompiledModel,
    actions: np.ndarray,
    n: int,
    max_steps: int,
    rng: np.random.Generator,
    batch_size: int = DEFAULT_BATCH_SIZE,
    *,
    stuck: np.ndarray | None = None,
    stuck_is_cut_off: bool = True,
) -> RunStats:
    """``n`` runs of at most ``max_steps`` decisions each, in batches.

    Runs that enter a ``stuck`` state (see :func:`never_terminating`) are stopped there;
    they count as cut off if ``stuck_is_cut_off`` (bounded horizon: they would have hit
    it), else as runs that end without goal or reward (unbounded: that is what they do).
    """
    stats = RunStats()
    while stats.n < n:
        m = min(batch_size, n - stats.n)
        env = BatchEnv(model, m, max_steps=max_steps)
        env.rng = rng  # one stream across batches: results do not depend on batch_size
        env.reset()
        returns = np.zeros(m, dtype=np.float64)
        goal = np.zeros(m, dtype=bool)
        cut = np.zeros(m, dtype=bool)
        if stuck is not None:
            env.done |= stuck[env.states]
            cut |= stuck[env.states] & stuck_is_cut_off
        while not env.done.all():
            states, rewards, terminated, truncated = env.step(actions[env.states])
            returns += rewards
            # A goal counts only when entered by a decision, as in the exact evaluation.
            goal |= terminated & model.goal[states]
            cut |= truncated
            if stuck is not None:
                newly = ~env.done & stuck[states]
                env.done |= newly
                cut |= newly & stuck_is_cut_off
        stats.add(
            RunStats(
                m, int(goal.sum()), float(returns.sum()), float(np.dot(returns, returns)), int(cut.sum())
            )
        )
    return stats


@dataclasses.dataclass(frozen=True)
class SmcResult:
    estimate: Estimate
    horizon: int | None
    max_steps: int
    precision: Precision
    sequential: bool
    seconds: float


def smc(
    model: CompiledModel,
    policy: Policy,
    horizon: int | None,
    precision: Precision | None = None,
    *,
    sequential: bool = False,
    seed: int | np.random.SeedSequence | list[int] = 0,
    max_run_length: int = DEFAULT_MAX_RUN_LENGTH,
    batch_size: int = DEFAULT_BATCH_SIZE,
    detect_stuck: bool = True,
) -> SmcResult:
    """GRP and expected return of ``policy`` within ``horizon`` decisions (None: unbounded).

    Fixed mode runs the Okamoto N for ``precision``; sequential mode stops at the first
    look of :class:`SequentialSchedule` where the intervals are within ±ε (sound by a
    union bound over the looks; see :mod:`dbql_cli.dsmc.bounds`). With ``detect_stuck``
    runs are stopped once they enter a state from
    which they can never terminate (:func:`never_terminating`): within a horizon the
    results are the same in distribution, only faster; unbounded, such runs count as
    ending without goal or reward (which they do) instead of as capped runs of unknown
    outcome.
    """
    started = time.perf_counter()
    check_inputs(model, horizon, "SMC")
    actions = policy_actions(model, policy)
    check_available(model, actions)
    lo, hi = return_bounds(model, horizon)
    p = dataclasses.replace(precision or Precision(), return_low=lo, return_high=hi)
    max_steps = horizon if horizon is not None else int(max_run_length)
    unknown = horizon is None
    rng = np.random.default_rng(seed)
    stuck = never_terminating(model, actions) if detect_stuck else None
    sim = dict(stuck=stuck, stuck_is_cut_off=horizon is not None)
    stats = RunStats()

    def estimate_now(delta: float, **kwargs: bool) -> Estimate:
        return estimate(
            stats.goals,
            stats.n,
            stats.return_sum,
            stats.return_sq_sum,
            stats.cut_off,
            delta,
            p,
            unknown_cut_off=unknown,
            **kwargs,
        )

    if not sequential:
        stats = simulate(model, actions, p.fixed_n(), max_steps, rng, batch_size, **sim)
        est = estimate_now(p.delta)
    else:
        schedule = SequentialSchedule.for_precision(p)
        for k, (look, delta_k) in enumerate(zip(schedule.looks, schedule.deltas)):
            stats.add(simulate(model, actions, look - stats.n, max_steps, rng, batch_size, **sim))
            last = k == len(schedule.looks) - 1
            # The last look's Hoeffding interval guarantees the stop.
            est = estimate_now(delta_k, bernstein=not last)
            if last or narrow_enough(est, p):
                break
    return SmcResult(est, horizon, max_steps, p, sequential, time.perf_counter() - started)


def horizon_label(horizon: int | None) -> str:
    """How a horizon is written in dsmc.csv: decisions, or ``inf`` for unbounded."""
    return "inf" if horizon is None or horizon == math.inf else str(int(horizon))
