"""Exploration benchmark (issue 8): ms/episode of every exploration technique against
``egreedy`` in the same run, ``agent=dbql``, on elevators and firewire.

Every technique registered in ``dbql_cli.exploration.EXPLORATION_CLASSES`` is measured
(so new techniques join automatically). Each configuration trains from scratch with the
same seed and hyperparameters for the same number of episodes, in process
(:func:`dbql_cli.jobs.train_in_process`, wall time of the training loop including its
file writes); configurations are run round-robin ``REPEATS`` times and the best is kept,
so that load on the machine hits all of them alike.

Two regimes, because the cost of ε-greedy depends on ε (a random action is free, a
greedy one scores every successor) while NoisyNet always acts greedily:

- *start*: the defaults (ε from 1.0), i.e. the first episodes of a run, mostly random
  actions for the ε-greedy techniques;
- *late*: ε-greedy techniques at ε = ``exploration.end`` (``exploration.start=<end>``), the
  floor that the default decay reaches after the episodes :func:`floor_episode` computes,
  i.e. the bulk of a long run.

Targets (issue 8): noisynet, icm, rnd ≤ 2× egreedy's ms/episode; Go-Explore ≤ 3×.

    python -m bench.bench_exploration [--quick]
"""

from __future__ import annotations

import math
import os
import sys
import tempfile
import time
from pathlib import Path

from bench.common import Timing, error_text

MODELS = ("elevators", "firewire")
AGENT = "dbql"
EPISODES = {False: 80, True: 15}
REPEATS = {False: 3, True: 1}
SEED = 1


def floor_episode() -> tuple[float, int]:
    """(ε floor, the episode from which the default schedule is at it): start · decay^n ≤ end."""
    from dbql_cli.config import EGreedyConfig

    cfg = EGreedyConfig()
    return cfg.end, math.ceil(math.log(cfg.end / cfg.start) / math.log(cfg.decay))


REGIMES = {"start": [], "late": [f"exploration.start={floor_episode()[0]}"]}


#: Options measured beside the defaults: (technique, extra overrides); rows without a target.
VARIANTS = {"noisynet, resample=decision": ("noisynet", ["exploration.resample=decision"])}


def target_of(name: str) -> float | None:
    if name == "egreedy" or name in VARIANTS:
        return None
    return 3.0 if name.startswith("goexplore") else 2.0


def train(model: str, technique: str, regime: str, episodes: int) -> Timing:
    """``technique``: a registered name or a :data:`VARIANTS` key."""
    from dbql_cli.jobs import train_in_process

    name, extra = VARIANTS.get(technique, (technique, []))
    overrides = [
        f"env={model}",
        f"agent={AGENT}",
        f"exploration={name}",
        f"seed={SEED}",
        f"train.episodes={episodes}",
        "train.checkpoint_every_episodes=null",
        *extra,
    ]
    if name != "noisynet":  # noisynet has no ε
        overrides += REGIMES[regime]
    with tempfile.TemporaryDirectory() as tmp:
        s = train_in_process(overrides, Path(tmp) / "run")
    return Timing(s["episodes"], s["global_step"], s["wall_time"])


def measure_model(model: str, techniques: list[str], quick: bool) -> dict[str, dict[str, Timing]]:
    """{regime: {technique: best Timing}}; round-robin over techniques, REPEATS times."""
    best: dict[str, dict[str, Timing]] = {r: {} for r in REGIMES}
    for _ in range(REPEATS[quick]):
        for regime in REGIMES:
            for technique in techniques:
                m = train(model, technique, regime, EPISODES[quick])
                old = best[regime].get(technique)
                if old is None or m.seconds < old.seconds:
                    best[regime][technique] = m
    return best


def load_average() -> str:
    try:
        return f"{os.getloadavg()[0]:.1f}"
    except (AttributeError, OSError):  # not on this platform
        return "n/a"


def section(
    results: dict[str, dict], errors: list[str], techniques: list[str], quick: bool, seconds: float, load: str
) -> str:
    E = EPISODES[quick]
    floor, floor_at = floor_episode()
    lines = [
        "## Exploration: ms/episode of each technique vs `egreedy` (issue 8)",
        "",
        f"`agent={AGENT}`, seed {SEED}, {E} episodes from scratch per configuration, in process (wall time of "
        f"the training loop with its file writes; best of {REPEATS[quick]}, configurations interleaved). "
        "*start*: default ε schedule (ε from its start: the ε-greedy techniques act mostly at random, which "
        f"costs nothing, while `noisynet` always scores every successor); *late*: ε-greedy techniques at "
        f"ε = {floor:g} (`exploration.start={floor:g}`), the floor the default decay reaches after "
        f"{floor_at:,} episodes. "
        "Episode lengths differ between techniques (different policies), hence ms/step too. "
        "Targets: `noisynet`, `icm`, `rnd` ≤ 2× egreedy; Go-Explore ≤ 3×. "
        f"Whole benchmark: {seconds:.0f} s; 1-minute load average at its start / end: {load} on "
        f"{os.cpu_count()} CPUs (ratios compare configurations interleaved under the same load, but a "
        "loaded machine penalises the techniques with more small NumPy/torch calls per step most).",
        "",
        "| model | regime | technique | ms/episode | ms/step | × egreedy (ms/episode) | target |",
        "|---|---|---|--:|--:|--:|:-:|",
    ]
    verdicts: list[str] = []
    for model, by_regime in results.items():
        for regime, rows in by_regime.items():
            base = rows.get("egreedy")
            for technique in techniques:
                m = rows.get(technique)
                if m is None:
                    continue
                ratio = m.ms_per_episode / base.ms_per_episode if base else float("nan")
                target = target_of(technique)
                mark = "option" if technique in VARIANTS else ""
                if target is not None:
                    ok = ratio <= target
                    mark = f"≤ {target:g}× {'✅' if ok else '❌'}"
                    if not ok:
                        verdicts.append(f"{model}/{regime}/{technique} {ratio:.2f}×")
                lines.append(
                    f"| {model} | {regime} | {technique} | {m.ms_per_episode:.2f} | {m.ms_per_step:.3f} "
                    f"| {ratio:.2f}× | {mark} |"
                )
    lines += ["", "Missed targets: " + ("; ".join(verdicts) if verdicts else "none") + "."]
    lines += ["", reading(results)]
    for e in errors:
        lines += ["", f"**not measured** — {e}"]
    return "\n".join(lines)


def reading(results: dict[str, dict]) -> str:
    """How to read the ratios, with this run's egreedy baselines."""
    base = "; ".join(
        f"{model} {regime} {rows['egreedy'].ms_per_episode:.2f}"
        for model, by_regime in results.items()
        for regime, rows in by_regime.items()
        if "egreedy" in rows
    )
    return (
        f"*Reading the ratios.* They divide by `egreedy`'s ms/episode in this run ({base or 'not measured'}). "
        "In the *start* regime ε-greedy acts almost only at random, which costs nothing, so that is where "
        "the other techniques' additions weigh most: ICM/RND's module update every `update_every` steps and "
        "the bonus of every outcome in each DP target, and Go-Explore's archive step per step on top. "
        "`noisynet, resample=decision` draws new noise before every decision (an option, no target)."
    )


def run(quick: bool = False) -> str:
    from dbql_cli.exploration import EXPLORATION_CLASSES

    techniques = ["egreedy", *sorted(n for n in EXPLORATION_CLASSES if n != "egreedy")]
    techniques += [v for v, (name, _) in VARIANTS.items() if name in EXPLORATION_CLASSES]
    started, load_start = time.perf_counter(), load_average()
    results, errors = {}, []
    for model in MODELS:
        t0 = time.perf_counter()
        try:
            results[model] = measure_model(model, techniques, quick)
        except Exception as exc:  # a missing model file must not hide the rest
            errors.append(f"{model}: {error_text(exc)}")
            print(f"  exploration {model}: {errors[-1]}", file=sys.stderr, flush=True)
            continue
        summary = ", ".join(f"{t} {m.ms_per_episode:.1f}" for t, m in results[model]["start"].items())
        print(
            f"  exploration {model}: {time.perf_counter() - t0:.0f} s (start, ms/ep: {summary})",
            file=sys.stderr,
            flush=True,
        )
    load = f"{load_start} / {load_average()}"
    return section(results, errors, techniques, quick, time.perf_counter() - started, load)


if __name__ == "__main__":
    import logging
    import warnings

    warnings.simplefilter("ignore")
    logging.basicConfig(level=logging.WARNING)
    print(run(quick="--quick" in sys.argv[1:]))
