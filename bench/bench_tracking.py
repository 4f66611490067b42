"""Tracking benchmark (issue 22): ms/episode of the same run with ``logger=[csv]`` (the
baseline), ``[csv,tensorboard]`` and ``[csv,mlflow]`` (MLflow's local file store), in one
run, configurations interleaved, best of ``REPEATS``.

ms/episode is the run's ``wall_time`` (the training loop) plus what the trackers took in the
training process (``tracking`` in timers.json: handing rows over, and at the end waiting for
the tracker process's last writes), over its episodes; the one-off start of the tracker
process (``tracking_setup``) and the tracker process's CPU time are shown beside it.

    python -m bench.bench_tracking [--quick]
"""

from __future__ import annotations

import os
import resource
import sys
import tempfile
import time
from pathlib import Path

AGENT, SEED = "dbql", 1
#: (model, episodes of a full run): cdrive's episodes are among the shortest of every model
#: (the worst case for a per-episode cost), elevators' are the thesis's exploration cell's;
#: runs of 10-20 s, so that the tracker process's one-off start (mlflow: ~2.5 s of CPU) weighs
#: as on a run of the presets (10,000-100,000 episodes) rather than dominating
MODELS = {False: (("cdrive", 20000), ("elevators", 10000)), True: (("cdrive", 300),)}
REPEATS = {False: 3, True: 1}
CONFIGS = {
    "csv": ["logger=[csv]"],
    "csv,tensorboard": ["logger=[csv,tensorboard]"],
    "csv,mlflow": ["logger=[csv,mlflow]"],  # MLflow's default: every 100th episode
    "csv,mlflow every 10": ["logger=[csv,mlflow]", "logger.every_episodes=10"],
}
TARGET = 1.05


def train(model: str, extra: list[str], episodes: int) -> tuple[float, float, float]:
    """(ms/episode, tracker start-up s, tracker process CPU s) of one run from scratch."""
    from omegaconf import OmegaConf

    from dbql_cli.compose import compose_config
    from dbql_cli.train import Trainer

    args = [f"env={model}", f"agent={AGENT}", f"seed={SEED}", f"train.episodes={episodes}", *extra]
    obj, cfg = compose_config([*args, "train.checkpoint_every_episodes=1000", "train.progress=none"])
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    with tempfile.TemporaryDirectory() as tmp:  # mlflow: tmp/mlruns, beside tmp/outputs
        env = OmegaConf.to_container(cfg.env, resolve=True)
        trainer = Trainer(
            obj, Path(tmp) / "outputs" / "run", env_dict=env, config_text=OmegaConf.to_yaml(cfg)
        )
        s = trainer.run()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    child = after.ru_utime + after.ru_stime - before.ru_utime - before.ru_stime
    totals = trainer.timers.totals
    ms = 1000.0 * (s["wall_time"] + totals.get("tracking", 0.0)) / s["episodes"]
    return ms, totals.get("tracking_setup", 0.0), child


def run(quick: bool = False) -> str:
    started, load = time.perf_counter(), f"{os.getloadavg()[0]:.1f}"
    best: dict[tuple[str, str], tuple[float, float, float]] = {}
    for model, episodes in MODELS[quick]:
        for _ in range(REPEATS[quick]):
            for name, extra in CONFIGS.items():
                m = train(model, extra, episodes)
                print(f"  tracking {model} {name}: {m[0]:.3f} ms/episode", file=sys.stderr, flush=True)
                if (model, name) not in best or m[0] < best[model, name][0]:
                    best[model, name] = m
    runs = ", ".join(f"{m} {e:,} episodes" for m, e in MODELS[quick])
    lines = [
        "## Tracking: ms/episode with TensorBoard and MLflow (issue 22)",
        "",
        f"`agent={AGENT}` seed {SEED}, from scratch per configuration ({runs}; "
        f"best of {REPEATS[quick]}, configurations interleaved); ms/episode = the run's `wall_time` plus the "
        "trackers' time in the training process (handing rows to the tracker process, and waiting for its "
        "last writes at the end). MLflow: the local file store (`mlruns/`), every 100th episode (its "
        "default) and every 10th. Target: ≤ "
        f"{TARGET:.2f}× `[csv]`. Whole benchmark: {time.perf_counter() - started:.0f} s; 1-minute load "
        f"average at its start / end: {load} / {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs.",
        "",
        "| env | logger | ms/episode | × csv | tracker start (s) | tracker process CPU (s) | target |",
        "|---|---|--:|--:|--:|--:|:-:|",
    ]
    for (model, name), (ms, setup, child) in best.items():
        ratio = ms / best[model, "csv"][0]
        mark = "" if name == "csv" else ("✅" if ratio <= TARGET else "❌")
        lines.append(f"| {model} | `{name}` | {ms:.3f} | {ratio:.2f}× | {setup:.2f} | {child:.2f} | {mark} |")
    lines += ["", READING]
    return "\n".join(lines)


READING = (
    "*Reading.* The training process only hands rows over; the trackers' work is done by the "
    "tracker process (`logger.background`), whose CPU time is the last column: its one-off start "
    "(importing tensorboard ≈ 0.6 s, mlflow ≈ 2.5 s of CPU) and per episode ≈ 0.1 ms for TensorBoard "
    "(one event of ~20 values) and ≈ 0.2 ms per metric value for MLflow's file store (≈ 4 ms for "
    "an episode's ~20 values: more than the episode), which is why MLflow logs every 100th episode "
    "by default (episodes.csv, attached at the end, has them all). With a free core that work runs "
    "beside training; on a machine whose cores are all busy (load average above the CPU count) it "
    "takes their time from training, and a run shorter than the tracker's work waits at its end for "
    "the last writes, both counted here. A tracking server does the store's work in its own process."
)


if __name__ == "__main__":
    import logging

    logging.basicConfig(level=logging.WARNING)
    print(run(quick="--quick" in sys.argv[1:]))
