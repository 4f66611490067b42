"""Matrix vs DP agent (issue 9): ms/episode of ``dbql run agent=dbql_m`` against
``agent=dbql_dp`` at the same n (1, 2, 3) on cdrive and racetrack_mogym, in one run.

Both agents train from scratch with the same seed and hyperparameters (thesis §9.1) for
the same number of episodes; their episodes are identical until the first learning step
changes the networks differently, so the ratio is of ms/episode over the whole run.
Reported per side: ms/episode, the mean target time per learning step (dbql_m also its
``matrix_build`` time: path enumeration of the states not yet cached, cache lookups), and
for dbql_m the path cache's memory, entries, stored paths and hit rate (timers.json).
The thesis's timer data (Fig. 7.13–7.19) has the matrix agent faster at every n; the
target here: dbql_m no slower than dbql_dp at the same n.

    python -m bench.bench_agents [--quick]
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

from bench.common import Timing, error_text

MODELS = ("cdrive", "racetrack_mogym")
NS = (1, 2, 3)
EPISODES = {False: 1000, True: 60}
REPEATS = {False: 2, True: 1}
SEED = 1
TOLERANCE = 1.05  # "no slower": within 5 % (timing noise on a shared machine)


@dataclasses.dataclass
class Side(Timing):
    target_ms: float = float("nan")
    build_ms: float = float("nan")
    cache: dict = dataclasses.field(default_factory=dict)


def train(model: str, agent: str, n: int, episodes: int) -> Side:
    from dbql_cli.jobs import train_in_process

    with tempfile.TemporaryDirectory() as tmp:
        overrides = [f"env={model}", f"agent={agent}", f"n={n}", f"seed={SEED}", f"train.episodes={episodes}"]
        s = train_in_process(overrides, Path(tmp) / "run")
        timers = json.loads((Path(tmp) / "run" / "timers.json").read_text())
    means = timers["means"]
    return Side(
        episodes=s["episodes"],
        steps=s["global_step"],
        seconds=s["wall_time"],
        target_ms=1000.0 * means.get("target", float("nan")),
        build_ms=1000.0 * means.get("matrix_build", float("nan")),
        cache=timers["cache"],
    )


def best(model: str, agent: str, n: int, quick: bool) -> Side:
    return min(
        (train(model, agent, n, EPISODES[quick]) for _ in range(REPEATS[quick])), key=lambda s: s.seconds
    )


def section(rows: list[tuple[str, int, Side, Side]], errors: list[str], quick: bool, seconds: float) -> str:
    E = EPISODES[quick]
    lines = [
        "## Agents: matrix agent `dbql_m` vs `dbql_dp` at the same n (issue 9)",
        "",
        f"Both agents train from scratch (seed {SEED}, thesis hyperparameters, ε 1.0 → ×0.999 per episode) "
        f"for {E:,} episodes, in process, best of {REPEATS[quick]}; ms/episode is the training loop's wall "
        "time (as summary.json reports) per episode. *target*: mean per learning step; *build*: `dbql_m`'s "
        "`matrix_build` timer (enumerating the paths of sampled states not yet cached, and the cache lookup), "
        "also per learning step. Cache: the path cache at the end of the run (pruned paths: per leaf and "
        f"weight only the best R̂, see `targets.enumerate_paths`). Target: `dbql_m` ≤ {TOLERANCE:.2f} × `dbql_dp`'s "
        f"ms/episode. Whole benchmark: {seconds:.0f} s.",
        "",
        "| model | n | dbql_dp ms/episode | dbql_m ms/episode | dp / m | no slower | dbql_dp target ms "
        "| dbql_m target ms | dbql_m build ms | cache MB | cached states | stored paths | hit rate |",
        "|---|--:|--:|--:|--:|:-:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    verdicts = []
    for model, n, dp, m in rows:
        ok = m.ms_per_episode <= TOLERANCE * dp.ms_per_episode
        verdicts.append(f"{model} n={n}: {'met' if ok else 'MISSED'}")
        c = m.cache
        lines.append(
            f"| {model} | {n} | {dp.ms_per_episode:.2f} | {m.ms_per_episode:.2f} "
            f"| {dp.ms_per_episode / m.ms_per_episode:.2f}× | {'✅' if ok else '❌'} | {dp.target_ms:.2f} "
            f"| {m.target_ms:.2f} | {m.build_ms:.2f} | {c.get('bytes', 0) / 2**20:.1f} | {c.get('entries', 0):,} "
            f"| {c.get('paths', 0):,} | {c.get('hit_rate', 0.0):.1%} |"
        )
    lines += ["", "Target (dbql_m no slower than dbql_dp): " + "; ".join(verdicts) + "."]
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
                dp, m = best(model, "dbql_dp", n, quick), best(model, "dbql_m", n, quick)
            except Exception as exc:  # a missing model file must not hide the rest
                errors.append(f"{model} n={n}: {error_text(exc)}")
                print(f"  agents {model} n={n}: {errors[-1]}", file=sys.stderr, flush=True)
                continue
            rows.append((model, n, dp, m))
            print(
                f"  agents {model} n={n}: {time.perf_counter() - t0:.0f} s, dbql_dp {dp.ms_per_episode:.2f} "
                f"ms/ep, dbql_m {m.ms_per_episode:.2f} ms/ep",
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
