"""Environment benchmark (issue 2): dbql's compiled envs against momba.gym (MoGym).

Per thesis model, in one run and interleaved (so machine noise hits both sides alike):

- random-policy steps/s of one env: MoGym's ``create_generic_env`` (old gym API) vs
  dbql's :class:`~dbql_cli.envs.gym_env.DbqlEnv`; the policy picks uniformly among the
  available actions (MoGym: ``env.available_actions``; dbql: ``info["action_mask"]``),
  episodes end on termination or after 100 decisions;
- steps/s of a :class:`~dbql_cli.envs.vector.BatchEnv` of 1,024 copies with
  ``random_actions()``, counting only live copies' steps (the batch is reset when all
  copies are done);
- transition-function queries/s on states a random policy visits: MoGym's
  ``available_transitions`` vs dbql's ``model.transitions(s)`` (the comparable dict API)
  and the batched ``model.successors(states)`` on 1,024 states (per-state rate);
- compile time (an empty temporary cache) and cache load time.

Each speed is the best of ``REPEATS`` interleaved rounds of equal time budget. For scale, the
"API floor" is the same random-policy loop on a do-nothing env whose ``step`` only returns
fresh copies of one observation and one action mask (what any Gymnasium env returns):
no env with this API, however it computes its dynamics, steps faster than that.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import random
import statistics
import tempfile
import time
import warnings
from collections.abc import Callable, Iterator
from typing import Any

import numpy as np

from bench.common import measure_models

MODELS = ("elevators", "firewire", "blocksworld", "cdrive", "racetrack_mogym")
BATCH = 1024
# Rounds per measurement and seconds per round (× 7 measurements per model): many short
# rounds, best taken, make the ratios robust to other processes on the machine.
REPEATS = {False: 8, True: 3}
BUDGET = {False: 0.4, True: 0.1}
SEED = 0
CHECK_EVERY = 32  # look at the clock every this many steps

# Targets of issue 2.
SINGLE_RATIO = 50.0  # single env ≥ 50× MoGym's steps/s, every model
QUERY_RATIO = 500.0  # T(s) queries ≥ 500× MoGym's, on QUERY_MODEL
QUERY_MODEL = "racetrack_mogym"
BATCH_RATE = 1_000_000.0  # batch ≥ 1,000,000 steps/s on BATCH_MODEL
BATCH_MODEL = "elevators"
COMPILE_MODEL = "firewire"
COMPILE_SECONDS = 60.0
LOAD_SECONDS = 2.0


@dataclasses.dataclass
class Result:
    name: str
    states: int = 0
    actions: int = 0
    mogym_steps: float = 0.0
    single_steps: float = 0.0
    floor_steps: float = 0.0
    batch_steps: float = 0.0
    mogym_queries: float = 0.0
    dict_queries: float = 0.0
    batched_queries: float = 0.0
    compile_s: float | None = None  # None: not measured (quick run, model was cached)
    load_s: float = 0.0
    error: str | None = None


# -- measurements ---------------------------------------------------------------------


class Rate:
    """Best-of-rounds throughput of a measurement that keeps its state between rounds."""

    def __init__(self, round_fn: Callable[[float], tuple[int, float]]) -> None:
        self.round_fn = round_fn  # (budget seconds) → (count, seconds)
        self.best = 0.0

    def round(self, budget: float) -> None:
        count, seconds = self.round_fn(budget)
        if seconds > 0:
            self.best = max(self.best, count / seconds)


def _pick(mask: np.ndarray, rnd: random.Random) -> int:
    """A uniformly random available action (the same policy code for both sides)."""
    acts = mask.nonzero()[0]
    return int(acts[int(rnd.random() * len(acts))])


class MogymSide:
    """MoGym's env for a model: random-policy stepping and T(s) queries."""

    def __init__(self, cfg: Any, text: str) -> None:
        from momba import jani
        from momba.engine import explore
        from momba.gym import create_generic_env

        # Otherwise momba caches every explored state without bound (spec §2).
        explore.disable_exploration_cache()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")  # momba warns about real constants and uniform resolution
            network = jani.load_model(text)
            self._create(cfg, network, create_generic_env)

    def _create(self, cfg: Any, network: Any, create_generic_env: Any) -> None:
        instances = [
            i for i in network.instances if cfg.automaton is None or i.automaton.name == cfg.automaton
        ]
        if len(instances) != 1:
            raise RuntimeError(
                f"cannot tell the controlled automaton of {cfg.name} ({len(instances)} candidates)"
            )
        random.seed(SEED)  # MoGym draws from Python's global `random`
        self.env = create_generic_env(
            network, instances[0], cfg.property, parameters=dict(cfg.parameters) or None
        )
        self.query_env = create_generic_env(
            network, instances[0], cfg.property, parameters=dict(cfg.parameters) or None
        )
        self.max_steps = cfg.max_steps
        self.rnd = random.Random(SEED)
        self.env.reset()
        self.k = 0
        self.query_env.reset()
        self.qk = 0

    def steps(self, budget: float) -> tuple[int, float]:
        env, rnd, max_steps = self.env, self.rnd, self.max_steps
        n, k = 0, self.k
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            start = time.perf_counter()
            deadline = start + budget
            while True:
                _, _, done, _ = env.step(_pick(env.available_actions, rnd))
                n += 1
                k += 1
                if done or k >= max_steps:
                    env.reset()
                    k = 0
                if n % CHECK_EVERY == 0 and time.perf_counter() > deadline:
                    break
            seconds = time.perf_counter() - start
        self.k = k
        return n, seconds

    def queries(self, budget: float) -> tuple[int, float]:
        """T(s) on the decision states a random policy visits (only the queries are timed)."""
        env, rnd, max_steps = self.query_env, self.rnd, self.max_steps
        n, spent, k = 0, 0.0, self.qk
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            while spent < budget:
                t0 = time.perf_counter()
                env.available_transitions  # noqa: B018 (the query is a property)
                spent += time.perf_counter() - t0
                n += 1
                _, _, done, _ = env.step(_pick(env.available_actions, rnd))
                k += 1
                if done or k >= max_steps:
                    env.reset()
                    k = 0
        self.qk = k
        return n, spent


class FloorSide:
    """The API floor: a Gymnasium-shaped ``step`` with no dynamics, driven by the same policy."""

    def __init__(self, model: Any) -> None:
        s = int(model.init_states[0])
        self.obs, self.mask = model.features[s].copy(), model.action_mask[s].copy()
        self.rnd = random.Random(SEED)

    def step(self, action: int) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return (
            self.obs.copy(),
            0.0,
            False,
            False,
            {"action_mask": self.mask.copy(), "state": 0, "is_goal": False},
        )

    def steps(self, budget: float) -> tuple[int, float]:
        rnd, info = self.rnd, {"action_mask": self.mask}
        n = 0
        start = time.perf_counter()
        deadline = start + budget
        while True:
            _, _, terminated, truncated, info = self.step(_pick(info["action_mask"], rnd))
            n += 1
            if terminated or truncated:  # never: kept so that the loop is the one DbqlSide runs
                info = {"action_mask": self.mask}
            if n % CHECK_EVERY == 0 and time.perf_counter() > deadline:
                break
        return n, time.perf_counter() - start


class DbqlSide:
    """dbql's envs for a compiled model: one env, a batch, T(s) queries."""

    def __init__(self, model: Any, max_steps: int) -> None:
        from dbql_cli.envs.gym_env import DbqlEnv
        from dbql_cli.envs.vector import BatchEnv

        self.model = model
        self.env = DbqlEnv(model, max_steps)
        self.info = self.env.reset(seed=SEED)[1]
        self.rnd = random.Random(SEED)
        self.batch = BatchEnv(model, BATCH, max_steps, seed=SEED)
        self.batch.reset()
        self.visited = self._visited(max_steps)
        self.qi = 0
        rng = np.random.default_rng(SEED)
        self.query_batches = [rng.choice(self.visited, BATCH) for _ in range(8)]
        self.qb = 0

    def _visited(self, max_steps: int, count: int = 20_000) -> np.ndarray:
        """Decision states a random policy visits (as MoGym's queries see them)."""
        from dbql_cli.envs.gym_env import DbqlEnv

        env, rnd = DbqlEnv(self.model, max_steps), random.Random(SEED + 1)
        states: list[int] = []
        info = env.reset(seed=SEED + 1)[1]
        while len(states) < count:
            states.append(env.state)
            _, _, terminated, truncated, info = env.step(_pick(info["action_mask"], rnd))
            if terminated or truncated:
                info = env.reset()[1]
        return np.asarray(states, dtype=np.int64)

    def steps(self, budget: float) -> tuple[int, float]:
        env, rnd, info = self.env, self.rnd, self.info
        n = 0
        start = time.perf_counter()
        deadline = start + budget
        while True:
            _, _, terminated, truncated, info = env.step(_pick(info["action_mask"], rnd))
            n += 1
            if terminated or truncated:
                info = env.reset()[1]
            if n % CHECK_EVERY == 0 and time.perf_counter() > deadline:
                break
        seconds = time.perf_counter() - start
        self.info = info
        return n, seconds

    def batch_steps(self, budget: float) -> tuple[int, float]:
        batch = self.batch
        n = 0
        start = time.perf_counter()
        deadline = start + budget
        while time.perf_counter() < deadline:
            live = BATCH - int(np.count_nonzero(batch.done))
            if live == 0:
                batch.reset()
                continue
            batch.step(batch.random_actions())
            n += live
        return n, time.perf_counter() - start

    def dict_queries(self, budget: float) -> tuple[int, float]:
        transitions, visited = self.model.transitions, self.visited.tolist()
        n, i, size = 0, self.qi, len(visited)
        start = time.perf_counter()
        deadline = start + budget
        while True:
            transitions(visited[i])
            i = (i + 1) % size
            n += 1
            if n % CHECK_EVERY == 0 and time.perf_counter() > deadline:
                break
        seconds = time.perf_counter() - start
        self.qi = i
        return n, seconds

    def batched_queries(self, budget: float) -> tuple[int, float]:
        successors, batches = self.model.successors, self.query_batches
        n, b = 0, self.qb
        start = time.perf_counter()
        deadline = start + budget
        while time.perf_counter() < deadline:
            successors(batches[b])
            b = (b + 1) % len(batches)
            n += BATCH
        self.qb = b
        return n, time.perf_counter() - start


@contextlib.contextmanager
def _cache_dir(path: str | None) -> Iterator[None]:
    """Point dbql's compile cache at ``path`` (None: leave it) for the block."""
    old = os.environ.get("DBQL_CACHE_DIR")
    if path is not None:
        os.environ["DBQL_CACHE_DIR"] = path
    try:
        yield
    finally:
        if path is not None:
            if old is None:
                os.environ.pop("DBQL_CACHE_DIR", None)
            else:
                os.environ["DBQL_CACHE_DIR"] = old


def _build(cfg: Any, quick: bool, result: Result) -> Any:
    """Compile into an empty cache, then load from it (quick: the user's cache)."""
    from dbql_cli.envs import registry

    with contextlib.ExitStack() as stack:
        tmp = None if quick else stack.enter_context(tempfile.TemporaryDirectory(prefix="dbql-bench-"))
        stack.enter_context(_cache_dir(tmp))
        first = registry.build(cfg)
        if not first.from_cache:
            result.compile_s = first.seconds
        elif not quick:
            raise RuntimeError("an empty cache directory had the model")
        loads = []
        for _ in range(1 if quick else 3):
            again = registry.build(cfg)
            if not again.from_cache:
                raise RuntimeError("the compiled model was not loaded from the cache")
            loads.append(again.seconds)
        result.load_s = statistics.median(loads)
        return again.model


def measure(name: str, quick: bool) -> Result:
    from dbql_cli.envs import registry
    from dbql_cli.envs.model import CompiledModel

    result = Result(name)
    cfg = registry.env_config(name)
    text, _ = registry.model_text(cfg)
    model = _build(cfg, quick, result)
    if not isinstance(model, CompiledModel):
        raise RuntimeError(f"{name} was not compiled (backend {model.backend})")
    result.states, result.actions = model.num_states, model.num_actions
    mogym, ours = MogymSide(cfg, text), DbqlSide(model, cfg.max_steps)
    sizes = (mogym.env.action_space.n, mogym.env.observation_space.shape[0])
    if sizes != (model.num_actions, model.num_features):
        raise RuntimeError(
            f"MoGym's env has (actions, features) {sizes}, dbql's {(model.num_actions, model.num_features)}"
        )
    rates = {
        "mogym_steps": Rate(mogym.steps),
        "single_steps": Rate(ours.steps),
        "floor_steps": Rate(FloorSide(model).steps),
        "batch_steps": Rate(ours.batch_steps),
        "mogym_queries": Rate(mogym.queries),
        "dict_queries": Rate(ours.dict_queries),
        "batched_queries": Rate(ours.batched_queries),
    }
    budget = BUDGET[quick]
    for warm in rates.values():  # first calls: imports, lazy tables, momba's JIT state
        warm.round(min(budget, 0.05))
        warm.best = 0.0
    for _ in range(REPEATS[quick]):  # interleaved rounds: noise hits both sides alike
        for rate in rates.values():
            rate.round(budget)
    for field, rate in rates.items():
        setattr(result, field, rate.best)
    return result


# -- the Markdown section -------------------------------------------------------------


def _num(x: float) -> str:
    if x >= 100:
        return f"{x:,.0f}"
    if x >= 10:
        return f"{x:.1f}"
    return f"{x:.2f}"


def _ratio(ours: float, base: float) -> str:
    if base <= 0:
        return "—"
    r = ours / base
    return f"{r:,.0f}×" if r >= 10 else f"{r:.1f}×"


def _mark(ok: bool) -> str:
    return "✅" if ok else "❌"


def _sec(x: float | None) -> str:
    return "(cached)" if x is None else f"{x:.2f}" if x < 10 else f"{x:.1f}"


def section(results: list[Result], quick: bool, seconds: float) -> str:
    ok = [r for r in results if r.error is None]
    lines = [
        "## Environments: dbql vs MoGym (issue 2)",
        "",
        "Random policy (uniform over the available actions, read from `env.available_actions` / "
        '`info["action_mask"]`), episodes of at most 100 decisions. MoGym = '
        "`momba.gym.create_generic_env` (exploration cache off); dbql env = `DbqlEnv`, "
        f"batch = `BatchEnv` of {BATCH:,} copies with `random_actions()`, counting live copies' steps. "
        "T(s) queries on states a random policy visits: MoGym's `available_transitions` vs "
        "`model.transitions(s)` (dict API, the comparable call) and `model.successors(states)` "
        f"on {BATCH:,} states at a time (per-state rate). Each speed is the best of "
        f"{REPEATS[quick]} interleaved rounds of {BUDGET[quick]:g} s, after a warm-up. "
        "*API floor*: the same policy loop on a do-nothing env whose `step` only returns fresh "
        "copies of one observation and one mask — no env with the Gymnasium API and this "
        f"policy steps faster. Whole benchmark: {seconds:.0f} s.",
        "",
        "### Stepping (steps/s)",
        "",
        f"| model | decision states | actions | MoGym | dbql env | ratio | ≥ {SINGLE_RATIO:g}× "
        f"| API floor, ratio | dbql batch of {BATCH:,} | ratio |",
        "|---|--:|--:|--:|--:|--:|:-:|--:|--:|--:|",
    ]
    for r in ok:
        lines.append(
            f"| {r.name} | {r.states:,} | {r.actions} | {_num(r.mogym_steps)} | {_num(r.single_steps)} "
            f"| {_ratio(r.single_steps, r.mogym_steps)} | {_mark(r.single_steps >= SINGLE_RATIO * r.mogym_steps)} "
            f"| {_ratio(r.floor_steps, r.mogym_steps)} "
            f"| {_num(r.batch_steps)} | {_ratio(r.batch_steps, r.mogym_steps)} |"
        )
    lines += [
        "",
        "### Transition function T(s) (queries/s)",
        "",
        "| model | MoGym | dbql dict API | ratio | dbql batched, per state | ratio |",
        "|---|--:|--:|--:|--:|--:|",
    ]
    for r in ok:
        lines.append(
            f"| {r.name} | {_num(r.mogym_queries)} | {_num(r.dict_queries)} | {_ratio(r.dict_queries, r.mogym_queries)} "
            f"| {_num(r.batched_queries)} | {_ratio(r.batched_queries, r.mogym_queries)} |"
        )
    lines += [
        "",
        "### Compilation (seconds)",
        "",
        "| model | compile (empty cache) | load from cache (median of 3) |",
        "|---|--:|--:|",
    ]
    for r in ok:
        lines.append(f"| {r.name} | {_sec(r.compile_s)} | {r.load_s:.3f} |")
    for r in results:
        if r.error is not None:
            lines += ["", f"**{r.name}: not measured** — {r.error}"]

    by_name = {r.name: r for r in ok}
    targets: list[str] = []
    if ok:
        missed = [r.name for r in ok if r.single_steps < SINGLE_RATIO * r.mogym_steps]
        worst = min(ok, key=lambda r: r.single_steps / max(r.mogym_steps, 1e-9))
        all_models = len(ok) == len(MODELS)
        targets.append(
            f"- {_mark(not missed and all_models)} single env ≥ {SINGLE_RATIO:g}× MoGym's steps/s on every model: "
            + (f"not met on {', '.join(missed)}" if missed else "met")
            + f" (lowest: {_ratio(worst.single_steps, worst.mogym_steps)} on {worst.name})"
            + ("" if all_models else "; not every model was measured")
        )

    def target(model: str, check: Callable[[Result], tuple[bool, str]]) -> None:
        if model in by_name:
            met, what = check(by_name[model])
            targets.append(f"- {_mark(met)} {what}")
        else:
            targets.append(f"- ❌ {model}: not measured")

    target(
        QUERY_MODEL,
        lambda r: (
            r.dict_queries >= QUERY_RATIO * r.mogym_queries,
            f"T(s) queries ≥ {QUERY_RATIO:g}× MoGym's on {QUERY_MODEL}: {_ratio(r.dict_queries, r.mogym_queries)}"
            f" with the dict API, {_ratio(r.batched_queries, r.mogym_queries)} batched",
        ),
    )
    target(
        BATCH_MODEL,
        lambda r: (
            r.batch_steps >= BATCH_RATE,
            f"batch ≥ {BATCH_RATE:,.0f} steps/s on {BATCH_MODEL}: {_num(r.batch_steps)}",
        ),
    )
    target(
        COMPILE_MODEL,
        lambda r: (
            r.compile_s is not None and r.compile_s < COMPILE_SECONDS,
            f"{COMPILE_MODEL} compiles in < {COMPILE_SECONDS:g} s: "
            + ("not measured (cached; quick run)" if r.compile_s is None else f"{r.compile_s:.1f} s"),
        ),
    )
    target(
        COMPILE_MODEL,
        lambda r: (
            r.load_s < LOAD_SECONDS,
            f"{COMPILE_MODEL} loads from the cache in < {LOAD_SECONDS:g} s: {r.load_s:.3f} s",
        ),
    )
    lines += ["", "### Targets of issue 2", "", *targets]
    return "\n".join(lines) + "\n"


def run(quick: bool = False) -> str:
    started = time.perf_counter()
    results = measure_models(
        "envs",
        MODELS,
        lambda name: measure(name, quick),
        lambda name, error: Result(name, error=error),
        lambda r: f", env {_ratio(r.single_steps, r.mogym_steps)} MoGym",
    )
    return section(results, quick, time.perf_counter() - started)
