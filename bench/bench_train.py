"""Training benchmark (issue 3): episodes/s of ``dbql run agent=dbql_dp`` (n = 1, 2, 3)
against the thesis-style reference (bench/reference_dbql.py), in one run.

Per model (cdrive, racetrack_mogym) and n, both sides train from scratch with the same
hyperparameters (thesis §9.1) and seed for the same number of episodes:

- *dbql*: our runner (:func:`dbql_cli.jobs.train_in_process`: the training loop with
  its ``wall_time``, which excludes file writes, batched DP targets on the compiled model), best of ``REPEATS``;
- *reference*: recursive DP per sampled state with dict memo, one forward pass per leaf,
  on MoGym (``momba.gym``) with a dict cache of T(s) keyed by the state vector, starting
  cold as a fresh thesis run would (momba's own exploration cache off: it is faster
  without, and bounded in memory);
- *recursive DP on compiled arrays*: the same reference loop with T(s) from our compiled
  model (``model.transitions``): what batching alone buys, without MoGym's engine.

A longer run of ours (``LONG`` episodes) gives steadier figures once the agent's episodes
get longer. The thesis reports ~57 ms/episode (Cdrive) and ~187 ms/episode (Racetrack)
for 1-step DBQL, averaged over 10,000 episodes on its machine.

    python -m bench.bench_train [--quick]
"""

from __future__ import annotations

import dataclasses
import sys
import tempfile
import time
from pathlib import Path

from bench.common import Timing, error_text

MODELS = ("cdrive", "racetrack_mogym")
NS = (1, 2, 3)
EPISODES = {False: 100, True: 10}  # both sides, from scratch
LONG = {False: 2000, True: 200}  # ours only
REPEATS = {False: 3, True: 1}
REFERENCE_CAP = {False: 240.0, True: 30.0}  # seconds per reference configuration
SEED = 1
THESIS_MS = {"cdrive": 57.0, "racetrack_mogym": 187.0}  # 1-step DBQL, thesis machine
TARGET_MODEL = "racetrack_mogym"
TARGETS = {1: 10.0, 3: 20.0}  # dbql ≥ this × the reference's episodes/s


@dataclasses.dataclass
class Side(Timing):
    target_ms: float = float("nan")
    hit_rate: float = float("nan")


@dataclasses.dataclass
class Row:
    model: str
    n: int
    ours: Side
    reference: Side
    compiled: Side
    long: Side


def ours(model: str, n: int, episodes: int) -> Side:
    """Our runner, in process (wall time of the training loop, as summary.json reports)."""
    import json

    from dbql_cli.jobs import train_in_process

    with tempfile.TemporaryDirectory() as tmp:
        overrides = [f"env={model}", "agent=dbql_dp", f"n={n}", f"seed={SEED}", f"train.episodes={episodes}"]
        s = train_in_process(overrides, Path(tmp) / "run")
        timers = json.loads((Path(tmp) / "run" / "timers.json").read_text())
    return Side(
        episodes=s["episodes"],
        steps=s["global_step"],
        seconds=s["wall_time"],
        target_ms=1000.0 * timers["means"].get("target", float("nan")),
        hit_rate=timers["cache"]["hit_rate"],
    )


def reference(oracle, num_features: int, n: int, episodes: int, cap: float) -> Side:
    from bench.reference_dbql import ReferenceDBQL

    agent = ReferenceDBQL(oracle, num_features, n, seed=SEED)
    side = Side()
    started = time.perf_counter()
    while side.episodes < episodes and time.perf_counter() - started < cap:
        _, length = agent.episode()
        side.episodes += 1
        side.steps += length
    side.seconds = time.perf_counter() - started
    side.hit_rate = agent.dp.hits / max(1, agent.dp.hits + agent.dp.misses)
    return side


def measure(model: str, n: int, quick: bool) -> Row:
    import momba.engine.explore as explore

    from bench.reference_dbql import CompiledOracle, MogymOracle
    from dbql_cli.envs.registry import load_model

    E = EPISODES[quick]
    best = min((ours(model, n, E) for _ in range(REPEATS[quick])), key=lambda s: s.seconds)
    long = ours(model, n, LONG[quick])
    explore.disable_exploration_cache()
    mogym = MogymOracle.from_env_name(model)  # a fresh, cold T(s) cache per configuration
    ref = reference(mogym, len(mogym.reset()), n, E, REFERENCE_CAP[quick])
    compiled_model = load_model(model)
    comp = reference(CompiledOracle(compiled_model), compiled_model.num_features, n, E, REFERENCE_CAP[quick])
    return Row(model, n, best, ref, comp, long)


def _ratio(ours_ms: float, other_ms: float) -> str:
    return f"{other_ms / ours_ms:,.0f}×" if ours_ms > 0 and other_ms == other_ms else "—"


def section(rows: list[Row], errors: list[str], quick: bool, seconds: float) -> str:
    E = EPISODES[quick]
    lines = [
        "## Training: `dbql run agent=dbql_dp` vs the thesis-style reference (issue 3)",
        "",
        f"Both sides train from scratch (seed {SEED}, thesis hyperparameters: batch 25, learn every 20 steps, "
        f"ε 1.0 → ×0.999 per episode) for the same {E} episodes. *dbql*: our runner, in process, wall time of "
        f"the training loop (its `wall_time`: checkpoint and log writes are off the clock) (best of {REPEATS[quick]}). *Reference*: "
        "`bench/reference_dbql.py`, recursive DP per sampled state (dict memo per learning step, one "
        "forward pass per leaf) on MoGym with a dict cache of T(s), cold at the start as in a fresh run "
        "(momba's exploration cache off). *Recursive on compiled*: the same reference loop with T(s) from "
        "our compiled model — what batching alone buys. Episode lengths differ between sides (their random "
        "streams differ), hence ms/step too. Speed ratios are of ms/episode. "
        f"Whole benchmark: {seconds:.0f} s.",
        "",
        "| model | n | dbql ms/episode | reference ms/episode | ratio | target | dbql ms/step | reference ms/step "
        "| recursive on compiled ms/episode | ratio |",
        "|---|--:|--:|--:|--:|:-:|--:|--:|--:|--:|",
    ]
    verdicts = []
    for r in rows:
        target = TARGETS.get(r.n) if r.model == TARGET_MODEL else None
        ratio = r.reference.ms_per_episode / r.ours.ms_per_episode if r.ours.ms_per_episode > 0 else 0.0
        mark = "" if target is None else (f"≥ {target:g}× ✅" if ratio >= target else f"≥ {target:g}× ❌")
        if target is not None:
            verdicts.append(
                f"n = {r.n}: {ratio:,.0f}× ({'met' if ratio >= target else 'MISSED'}, target {target:g}×)"
            )
        capped = "" if r.reference.episodes == E else f" ({r.reference.episodes} ep., capped)"
        lines.append(
            f"| {r.model} | {r.n} | {r.ours.ms_per_episode:.2f} | {r.reference.ms_per_episode:,.1f}{capped} "
            f"| {_ratio(r.ours.ms_per_episode, r.reference.ms_per_episode)} | {mark} | {r.ours.ms_per_step:.3f} "
            f"| {r.reference.ms_per_step:,.1f} | {r.compiled.ms_per_episode:,.1f} "
            f"| {_ratio(r.ours.ms_per_episode, r.compiled.ms_per_episode)} |"
        )
    lines += [
        "",
        f"### dbql over {LONG[quick]:,} episodes (ε down to {max(0.1, 0.999 ** LONG[quick]):.2f}: longer, learned episodes)",
        "",
        "| model | n | episodes/s | ms/episode | ms/step | DP target ms (mean per learning step) | value-cache hit rate |",
        "|---|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {r.model} | {r.n} | {1000.0 / r.long.ms_per_episode:,.0f} | {r.long.ms_per_episode:.2f} "
            f"| {r.long.ms_per_step:.3f} | {r.long.target_ms:.2f} | {r.long.hit_rate:.0%} |"
        )
    ref1 = {r.model: r.reference.ms_per_episode for r in rows if r.n == 1}
    lines += [
        "",
        "Thesis, for scale (its machine, 1-step DBQL, mean over 10,000 episodes): "
        + ", ".join(
            f"{m} {THESIS_MS[m]:g} ms/episode (reference here, first {E} episodes: {ref1[m]:,.0f} ms)"
            for m in MODELS
            if m in ref1
        )
        + ".",
    ]
    if verdicts:
        lines += ["", f"Targets on {TARGET_MODEL}: " + "; ".join(verdicts) + "."]
    for e in errors:
        lines += ["", f"**not measured** — {e}"]
    return "\n".join(lines)


def run(quick: bool = False) -> str:
    started = time.perf_counter()
    rows, errors = [], []
    for model in MODELS:
        for n in NS:
            t0 = time.perf_counter()
            try:
                row = measure(model, n, quick)
            except Exception as exc:  # a missing model file must not hide the rest
                errors.append(f"{model} n={n}: {error_text(exc)}")
                print(f"  train {model} n={n}: {errors[-1]}", file=sys.stderr, flush=True)
                continue
            rows.append(row)
            print(
                f"  train {model} n={n}: {time.perf_counter() - t0:.0f} s, dbql {row.ours.ms_per_episode:.2f} ms/ep, "
                f"reference {row.reference.ms_per_episode:,.1f} ms/ep",
                file=sys.stderr,
                flush=True,
            )
    return section(rows, errors, quick, time.perf_counter() - started)


if __name__ == "__main__":
    import logging
    import warnings

    warnings.simplefilter("ignore")
    logging.basicConfig(level=logging.WARNING)
    print(run(quick="--quick" in sys.argv[1:]))
