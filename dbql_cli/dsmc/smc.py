"""Statistical model checking of a deterministic policy (one action per state, or a batched
function of state indices, :func:`~dbql_cli.dsmc.exact.policy_actions`) on a compiled model:
N runs at once, by array indexing (spec §6)."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np

from ..envs.model import CompiledModel
from ..envs.optimal import chain_of_pairs, policy_pairs, reaching
from ..errors import DbqlError
from .bounds import Estimate, Precision, SequentialSchedule, estimate, narrow_enough
from .exact import Policy, check_inputs, policy_actions
from .selfloops import invalid_choices

# Unbounded SMC needs *some* end: runs are capped here and the cap is reported (cut_off).
DEFAULT_MAX_RUN_LENGTH = 10_000
DEFAULT_BATCH_SIZE = 1 << 15


def check_available(model: CompiledModel, actions: np.ndarray) -> None:
    """Every non-terminal state's action is available (a one-line DbqlError otherwise)."""
    bad = np.union1d(np.flatnonzero(~model.terminal & (actions < 0)), invalid_choices(model, actions))
    if bad.size:
        s = int(bad[0])
        raise DbqlError(
            f"policy picks unavailable action {int(actions[s])} in state {s} "
            f"({bad.size} non-terminal states affected)"
        )


def return_bounds(model: CompiledModel, horizon: int | None) -> tuple[float, float]:
    """[a, b] containing every run's return (needed by the Hoeffding bound)."""
    term = model.entry_reward[model.terminal].astype(np.float64)
    step = model.entry_reward[~model.terminal].astype(np.float64)
    lo, hi = float(term.min(initial=0.0)), float(term.max(initial=0.0))
    s_lo, s_hi = float(step.min(initial=0.0)), float(step.max(initial=0.0))
    if s_lo or s_hi:
        if horizon is None:
            raise DbqlError("unbounded SMC of returns needs rewards on terminal states only")
        lo, hi = lo + horizon * s_lo, hi + horizon * s_hi
    if lo == hi:
        hi = lo + 1.0  # a degenerate range would make every bound 0/0
    return lo, hi


def never_terminating(model: CompiledModel, actions: np.ndarray) -> np.ndarray:
    """States from which the policy's chain can never reach a terminal state (a graph pre-pass):
    a run there never reaches the goal or a reward again, and unbounded it would end cut off."""
    rows, cols, _ = chain_of_pairs(model, policy_pairs(model, actions))
    return ~reaching(model.num_states, rows, cols, np.flatnonzero(model.terminal))


@dataclasses.dataclass
class RunStats:
    """Sufficient statistics of simulated runs."""

    n: int = 0
    goals: int = 0
    return_sum: float = 0.0
    return_sq_sum: float = 0.0
    cut_off: int = 0

    def add(self, other: RunStats) -> None:
        for f in dataclasses.fields(self):
            setattr(self, f.name, getattr(self, f.name) + getattr(other, f.name))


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
    """``n`` runs of at most ``max_steps`` decisions, in batches; a run that enters a ``stuck``
    state (:func:`never_terminating`) stops there, cut off if ``stuck_is_cut_off`` (bounded),
    else without goal or reward (unbounded). Only live runs are stepped, in index order: the
    draws and results of :class:`~dbql_cli.envs.vector.BatchEnv`, whatever ``batch_size``."""
    stats = RunStats()
    stuck = np.zeros(model.num_states, dtype=bool) if stuck is None else stuck
    while stats.n < n:
        m = min(batch_size, n - stats.n)
        states = model.sample_initial(rng, m).astype(np.int64)
        returns = np.zeros(m, dtype=np.float64)
        live = np.flatnonzero(~model.terminal[states])
        stopped = stuck[states[live]]
        live, goals, steps = live[~stopped], 0, 0
        cut = int(np.count_nonzero(stopped)) if stuck_is_cut_off else 0
        current = states[live]
        while live.size:
            current, rewards = model.step(current, actions[current], rng)
            returns[live] += rewards
            steps += 1
            terminal = model.terminal[current]
            # A goal counts only when entered by a decision, as in the exact evaluation.
            goals += int(np.count_nonzero(terminal & model.goal[current]))
            ended = terminal | (steps >= max_steps)
            cut += int(np.count_nonzero(ended & ~terminal))
            newly = ~ended & stuck[current]
            cut += int(np.count_nonzero(newly)) if stuck_is_cut_off else 0
            ended |= newly
            live, current = live[~ended], current[~ended]
        stats.add(RunStats(m, goals, float(returns.sum()), float(np.dot(returns, returns)), cut))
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
    """GRP and expected return of ``policy`` within ``horizon`` decisions (None: unbounded):
    the Okamoto N of runs, or (``sequential``) up to the first look of :class:`SequentialSchedule`
    within ±ε. ``detect_stuck`` (:func:`never_terminating`): bounded, the same distribution,
    faster; unbounded, such runs end without goal or reward instead of being capped."""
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
        sums = (stats.goals, stats.n, stats.return_sum, stats.return_sq_sum, stats.cut_off)
        return estimate(*sums, delta, p, unknown_cut_off=unknown, **kwargs)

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
