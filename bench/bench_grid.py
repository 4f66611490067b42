"""Full-scale projection of the thesis's Fig. 6.4 grid (issue 10): time each cell of the
experiment presets over a sample of episodes and project all four presets at full scale.

The cells come from the presets themselves (``conf/experiment/*.yaml``: the sweeper's
``params``, the cells of ``conf/experiment/cell/`` and the budgets of
``conf/experiment/timeout/``), so the projection follows them when they change. Per
(env, agent, exploration, n) one seed is timed (seeds cost alike; the projection multiplies
by the number of seeds):

- *episode presets* (``thesis_exploration``, ``thesis_nstep_episodes``): a run of
  ``SAMPLE`` episodes (at most the preset's own) from scratch
  (:func:`dbql_cli.jobs.train_in_process`, the real training loop); its per-episode
  ``wall_time`` (training only, file writes are off the clock) is read in three windows.
  Episode cost changes as learning progresses (ε decays per episode to its floor; a cell
  that learns has ever shorter episodes), so the sample is long enough to pass that point and
  the projection uses the **last window** (the most trained episodes of the sample) for
  all the preset's episodes — an assumption, labelled as such in the output. The samples
  run ``PARALLEL_JOBS`` at a time, as the grid's jobs do;
- ``thesis_nstep_timeout``: its budgets (training seconds) are the time, plus the measured
  file-writing (io) fraction and start-up per job;
- ``thesis_tuning``: trials × seeds × steps × ms/step of its agent's sample run.

Jobs run 2 at a time (joblib, one per core on this 2-core machine): projected hours =
Σ job seconds / 2. Cells whose agent or exploration is not registered in this build are
reported as **not measured** and left out of the sum (re-run after merging them). The
CPU time of each sample run is shown too: on a loaded machine wall time overstates what
an idle core needs; the verdict states both projections.

Besides its ``docs/benchmarks.md`` section, the run rewrites the "Projected full-scale
time" section of ``docs/reproduce.md`` (between ``<!-- bench:grid -->`` markers).

    python -m bench.bench_grid [--quick]
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ROOT / "conf" / "experiment"
REPRODUCE = ROOT / "docs" / "reproduce.md"
PARALLEL_JOBS = 2
SAMPLE = {False: 10_000, True: 90}  # episodes per sample run (at most the preset's)
TARGET_HOURS = 6.0
SEED = 1
TUNING_FALLBACK = {"trials": 20, "seeds": 3, "steps": 100_000, "env": "elevators", "agent": "dbql"}

_MARK = "<!-- bench:grid -->", "<!-- /bench:grid -->"


# -- the presets -------------------------------------------------------------------------


@dataclasses.dataclass(frozen=True)
class Cell:
    env: str
    agent: str
    exploration: str
    n: int
    extra: tuple[str, ...] = ()  # a preset cell's own settings, e.g. ("agent.mask=false",)

    @property
    def label(self) -> str:
        return " ".join([f"{self.env} {self.agent}+{self.exploration} n={self.n}", *self.extra])


def _choices(value: object) -> list[str]:
    return [v.strip() for v in str(value).split(",") if v.strip()]


def _preset(name: str) -> dict | None:
    path = EXPERIMENTS / f"{name}.yaml"
    return yaml.safe_load(path.read_text()) if path.is_file() else None


def _overrides(path: Path) -> dict[str, str]:
    """``{group: choice}`` of a preset fragment's ``override /group: choice`` defaults."""
    out = {}
    for entry in (yaml.safe_load(path.read_text()) or {}).get("defaults", []):
        if isinstance(entry, dict):
            for key, value in entry.items():
                out[key.removeprefix("override ").strip("/")] = str(value)
    return out


def _settings(path: Path) -> tuple[str, ...]:
    """A preset fragment's own values besides its defaults, as overrides (``agent.mask=false``)."""
    data = {k: v for k, v in (yaml.safe_load(path.read_text()) or {}).items() if k != "defaults"}
    out, todo = [], [("", data)]
    while todo:
        prefix, node = todo.pop()
        for key, value in node.items():
            if isinstance(value, dict):
                todo.append((f"{prefix}{key}.", value))
            else:
                out.append(f"{prefix}{key}={str(value).lower() if isinstance(value, bool) else value}")
    return tuple(sorted(out))


def _scaled_default(text: str, key: str) -> float | None:
    """The full-scale value of ``key: ${scaled:VALUE,...}`` (or a plain number) in ``text``."""
    m = re.search(rf"^\s*{key}:\s*(?:\$\{{scaled:)?([0-9.eE+-]+)", text, re.MULTILINE)
    return float(m.group(1)) if m else None


def episode_jobs(name: str) -> tuple[dict[Cell, int], int, int]:
    """({cell: seeds}, episodes per job, checkpoints per job) of an episode-budget preset."""
    preset = _preset(name)
    params = preset["hydra"]["sweeper"]["params"]
    text = (EXPERIMENTS / f"{name}.yaml").read_text()
    episodes = int(_scaled_default(text, "episodes"))
    seeds = len(_choices(params.get("seed", SEED)))
    base = _overrides(EXPERIMENTS / f"{name}.yaml")
    ns = [int(v) for v in _choices(params.get("n", preset.get("n", 1)))]
    if "+experiment/cell" in params:
        pairs = []
        for cell in _choices(params["+experiment/cell"]):
            path = EXPERIMENTS / "cell" / f"{cell}.yaml"
            o = _overrides(path)
            pairs.append(
                (o["agent"], o.get("exploration", base.get("exploration", "egreedy")), _settings(path))
            )
    else:
        pairs = [(a, base.get("exploration", "egreedy"), ()) for a in _choices(params["agent"])]
    cells = {
        Cell(env, agent, exploration, n, extra): seeds
        for env in _choices(params["env"])
        for agent, exploration, extra in pairs
        for n in ns
    }
    every = _scaled_default(text, "checkpoint_every_episodes") or 500
    return cells, episodes, int(episodes // every)


def timeout_jobs(name: str = "thesis_nstep_timeout") -> list[tuple[str, float, float, int]]:
    """[(env, training seconds per job, checkpoint interval, jobs)] of the timeout preset."""
    preset = _preset(name)
    if preset is None:
        return []
    params = preset["hydra"]["sweeper"]["params"]
    per_env = 1
    for key, value in params.items():
        if key != "+experiment/timeout":
            per_env *= len(_choices(value))
    out = []
    for env in _choices(params["+experiment/timeout"]):
        text = (EXPERIMENTS / "timeout" / f"{env}.yaml").read_text()
        every = _scaled_default(text, "checkpoint_every_seconds")
        out.append((env, _scaled_default(text, "seconds"), every, per_env))
    return out


def tuning_plan() -> tuple[dict, str]:
    """The tuning preset's size, or the issue's description if the preset is not here yet."""
    path = EXPERIMENTS / "thesis_tuning.yaml"
    if not path.is_file():
        return dict(TUNING_FALLBACK), "assumed (conf/experiment/thesis_tuning.yaml not in this build)"
    text = path.read_text()
    preset = yaml.safe_load(text) or {}
    plan = dict(TUNING_FALLBACK)
    trials = re.search(r"n_trials:\s*(?:\$\{scaled:)?(\d+)", text)
    steps = _scaled_default(text, "steps")
    seeds = re.search(r"seeds:\s*\[?([0-9, ]+)", text)
    if trials:
        plan["trials"] = int(trials.group(1))
    if steps:
        plan["steps"] = int(steps)
    if seeds:
        plan["seeds"] = len(_choices(seeds.group(1)))
    overrides = _overrides(path)
    plan["env"] = str(preset.get("env", overrides.get("env", plan["env"])))
    plan["agent"] = str(preset.get("agent", overrides.get("agent", plan["agent"])))
    return plan, "from conf/experiment/thesis_tuning.yaml"


# -- measuring ---------------------------------------------------------------------------


@dataclasses.dataclass
class Sample:
    episodes: int
    steps: int
    window_ms: list[float]  # ms/episode in the three windows
    window_steps: list[float]  # mean episode length in the windows
    cpu_ratio: float  # CPU seconds / elapsed seconds of the sample run (< 1 on a loaded machine)
    io_per_checkpoint: float  # seconds of off-the-clock file writes per checkpoint (log flushes included)

    @property
    def late_ms(self) -> float:
        return self.window_ms[-1]

    @property
    def late_cpu_ms(self) -> float:
        """The last window scaled by the run's CPU/wall ratio (what an idle core needs)."""
        return self.late_ms * self.cpu_ratio

    @property
    def ms_per_step(self) -> float:
        return self.late_ms / self.window_steps[-1] if self.window_steps[-1] else float("nan")

    @property
    def cpu_ms_per_step(self) -> float:
        return self.late_cpu_ms / self.window_steps[-1] if self.window_steps[-1] else float("nan")


def registered(cell: Cell) -> str | None:
    """Why ``cell`` cannot be timed in this build, or None."""
    from dbql_cli.agents import AGENT_CLASSES
    from dbql_cli.exploration import EXPLORATION_CLASSES

    missing = []
    if cell.agent not in AGENT_CLASSES:
        missing.append(f"agent {cell.agent}")
    if cell.exploration not in EXPLORATION_CLASSES:
        missing.append(f"exploration {cell.exploration}")
    return " and ".join(missing) + " not registered" if missing else None


def measure(cell: Cell, episodes: int) -> Sample:
    import numpy as np
    import pandas as pd

    from dbql_cli.jobs import train_in_process

    overrides = [
        f"env={cell.env}",
        f"agent={cell.agent}",
        f"exploration={cell.exploration}",
        f"n={cell.n}",
        f"seed={SEED}",
        f"train.episodes={episodes}",
        f"train.checkpoint_every_episodes={max(1, episodes // 3)}",
        *cell.extra,
    ]
    with tempfile.TemporaryDirectory() as tmp:
        cpu0 = time.process_time()
        summary = train_in_process(overrides, Path(tmp) / "run")
        cpu = time.process_time() - cpu0
        df = pd.read_csv(Path(tmp) / "run" / "episodes.csv")
    wall = np.concatenate([[0.0], df["wall_time"].to_numpy()])
    bounds = np.linspace(0, len(df), 4).astype(int)
    window_ms = [1000.0 * (wall[b] - wall[a]) / max(1, b - a) for a, b in zip(bounds[:-1], bounds[1:])]
    lengths = df["length"].to_numpy()
    window_steps = [float(lengths[a:b].mean()) for a, b in zip(bounds[:-1], bounds[1:])]
    train_s = summary["wall_time"]
    return Sample(
        episodes=len(df),
        steps=int(summary["global_step"]),
        window_ms=window_ms,
        window_steps=window_steps,
        cpu_ratio=min(1.0, cpu / (train_s + summary["io_seconds"])) if train_s > 0 else 1.0,
        io_per_checkpoint=summary["io_seconds"] / max(1, summary["checkpoints"]),
    )


def measure_all(cells: dict[Cell, int]) -> dict[Cell, Sample]:
    """``{cell: its sample}`` of ``{cell: episodes}``, ``PARALLEL_JOBS`` samples at a time
    (each in its own process, as the grid's jobs run), the longest first."""
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    order = sorted(cells, key=lambda c: -cells[c])
    samples: dict[Cell, Sample] = {}
    context = multiprocessing.get_context("spawn")  # a fresh interpreter per worker, like a job
    with ProcessPoolExecutor(PARALLEL_JOBS, mp_context=context) as pool:
        started = time.perf_counter()
        futures = {pool.submit(measure, cell, cells[cell]): cell for cell in order}
        for future, cell in futures.items():
            samples[cell] = future.result()
            elapsed = time.perf_counter() - started
            print(f"  grid {cell.label}: done at {elapsed:.0f} s", file=sys.stderr, flush=True)
    return samples


def startup_seconds() -> tuple[float, float]:
    """A ``dbql run`` process's time outside its training loop (imports, model load from the
    compile cache, config, kernels from numba's cache): (first, second) of two 1-episode
    runs, process wall time minus training time. The first of a fresh checkout also
    compiles the kernels into numba's on-disk cache, which every later job loads: the
    grid's jobs pay the second."""
    first = _startup_once()
    return first, _startup_once()


def _startup_once() -> float:
    with tempfile.TemporaryDirectory() as tmp:
        env = os.environ | {"PYTHONPATH": str(ROOT)}
        cmd = [sys.executable, "-m", "dbql_cli.cli", "run", "env=elevators", "train.episodes=1"]
        cmd += ["train.progress=none", f"hydra.run.dir={tmp}/run"]
        started = time.perf_counter()
        subprocess.run(cmd, check=True, env=env, capture_output=True)
        elapsed = time.perf_counter() - started
        summary = json.loads((Path(tmp) / "run" / "summary.json").read_text())
    return elapsed - summary["wall_time"] - summary["io_seconds"]


# -- the projection ----------------------------------------------------------------------


def _hours(seconds: float) -> str:
    return f"{seconds / 3600:,.1f} h"


def run(quick: bool = False) -> str:
    started = time.perf_counter()
    sample_episodes = SAMPLE[quick]
    cold_startup, startup = startup_seconds()
    rows: list[str] = []
    totals: dict[str, tuple[float, float, int, int]] = {}  # preset → (wall s, cpu s, measured, missing jobs)
    missing_all: set[str] = set()
    presets = {p: episode_jobs(p) for p in ("thesis_exploration", "thesis_nstep_episodes") if _preset(p)}
    plan, plan_source = tuning_plan()
    tune_cell = Cell(plan["env"], plan["agent"], "egreedy", 1)
    wanted = {tune_cell: sample_episodes}
    for cells, episodes, _ in presets.values():
        for cell in cells:
            wanted[cell] = max(wanted.get(cell, 0), min(sample_episodes, episodes))
    samples = measure_all({c: e for c, e in wanted.items() if registered(c) is None})
    for preset, (cells, episodes, checkpoints) in presets.items():
        wall_s = cpu_s = 0.0
        measured = missing = 0
        for cell, seeds in cells.items():
            why = registered(cell)
            if why is not None:
                missing += seeds
                missing_all.add(why)
                rows.append(
                    f"| {preset} | {cell.label} | {seeds} | {episodes:,} | not measured: {why} | | | | | |"
                )
                continue
            s = samples[cell]
            io = checkpoints * s.io_per_checkpoint
            job_wall = episodes * s.late_ms / 1000.0 + io + startup
            job_cpu = episodes * s.late_cpu_ms / 1000.0 + io + startup
            wall_s += seeds * job_wall
            cpu_s += seeds * job_cpu
            measured += seeds
            windows = " / ".join(f"{ms:.2f}" for ms in s.window_ms)
            lengths = " / ".join(f"{n:.0f}" for n in s.window_steps)
            rows.append(
                f"| {preset} | {cell.label} | {seeds} | {episodes:,} | {windows} | {lengths} | {s.late_cpu_ms:.2f} "
                f"| {io:,.0f} s | {_hours(seeds * job_wall)} | {_hours(seeds * job_cpu)} |"
            )
        totals[preset] = (wall_s, cpu_s, measured, missing)

    timeout_s = 0.0
    timeout_jobs_n = 0
    io_per_checkpoint = max((s.io_per_checkpoint for s in samples.values()), default=0.0)
    timeout_lines = []
    for env, seconds, every, jobs in timeout_jobs():
        job = seconds + (seconds // every if every else 1) * io_per_checkpoint + startup
        timeout_s += jobs * job
        timeout_jobs_n += jobs
        timeout_lines.append(f"{env}: {jobs} jobs × {seconds:g} s")
    if timeout_lines:
        totals["thesis_nstep_timeout"] = (timeout_s, timeout_s, timeout_jobs_n, 0)

    tuning_note = ""
    if tune_cell in samples:
        s = samples[tune_cell]
        jobs = plan["trials"] * plan["seeds"]
        io = s.io_per_checkpoint * max(1.0, plan["steps"] / s.window_steps[-1] / 500)  # default cadence
        tune_wall = jobs * (plan["steps"] * s.ms_per_step / 1000.0 + io + startup)
        tune_cpu = jobs * (plan["steps"] * s.cpu_ms_per_step / 1000.0 + io + startup)
        totals["thesis_tuning"] = (tune_wall, tune_cpu, jobs, 0)
        tuning_note = (
            f"{plan['trials']} trials × {plan['seeds']} seeds × {plan['steps']:,} steps of {tune_cell.label} "
            f"at {s.ms_per_step:.3f} ms/step wall, {s.cpu_ms_per_step:.3f} CPU ({plan_source}), measured at the "
            "agent's default hyperparameters: sampled trials that learn more often (e.g. `agent.learn_every=1`) "
            "or on larger batches cost more per step"
        )

    grand_wall = sum(t[0] for t in totals.values()) / PARALLEL_JOBS
    grand_cpu = sum(t[1] for t in totals.values()) / PARALLEL_JOBS
    missing_jobs = sum(t[3] for t in totals.values())

    def extrapolated(t: tuple[float, float, int, int], which: int = 1) -> float:
        """Seconds (1: CPU, 0: wall) of all the preset's jobs, the unmeasured ones at the measured mean."""
        return t[which] * (t[2] + t[3]) / t[2] if t[2] else float("nan")

    grand_extra = sum(extrapolated(t) for t in totals.values()) / PARALLEL_JOBS
    wall_extra = sum(extrapolated(t, 0) for t in totals.values()) / PARALLEL_JOBS

    def verdict(seconds: float) -> str:
        return f"{_hours(seconds)}, {'met' if seconds / 3600 < TARGET_HOURS else 'MISSED'}"

    load = os.getloadavg()[0] if hasattr(os, "getloadavg") else float("nan")

    summary_rows = [
        "| preset | jobs measured | jobs not measured | measured jobs (wall, this run) "
        "| measured jobs (CPU, idle machine) | all jobs, unmeasured at the measured mean (wall) "
        "| all jobs, unmeasured at the measured mean (CPU) |",
        "|---|--:|--:|--:|--:|--:|--:|",
    ]
    for preset, t in totals.items():
        w, c, measured, missing = t
        summary_rows.append(
            f"| {preset} | {measured} | {missing} | {_hours(w / PARALLEL_JOBS)} | {_hours(c / PARALLEL_JOBS)} "
            f"| {_hours(extrapolated(t, 0) / PARALLEL_JOBS)} | {_hours(extrapolated(t) / PARALLEL_JOBS)} |"
        )
    summary_rows.append(
        f"| **all four** | | {missing_jobs} | **{_hours(grand_wall)}** | **{_hours(grand_cpu)}** "
        f"| **{_hours(wall_extra)}** | **{_hours(grand_extra)}** |"
    )
    assumptions = [
        f"Projected, not measured at full scale: per cell one sample run (seed {SEED}) from scratch of "
        f"{sample_episodes:,} episodes, or the preset's own episodes where fewer (so thesis_nstep_episodes is "
        "measured at full scale for seed 1), "
        f"{PARALLEL_JOBS} at a time; its wall ms/episode in three windows "
        "(first / middle / last third); the **last window** (most trained, lowest ε) is applied to all of the "
        "preset's episodes, so cells whose episodes keep getting shorter (longer) as they learn are over- "
        "(under-) estimated. Seeds are assumed to cost alike.",
        "Each job adds its file-writing time (io: off the training clock, but elapsed; the sample's io "
        "seconds per checkpoint, log flushes included, × the preset's checkpoints per job) and "
        f"{startup:.1f} s of start-up (imports, model from the compile cache, kernels from numba's "
        f"cache; the second of two runs: the first took {cold_startup:.1f} s, compiling what the "
        "checkout had not compiled yet, once for all jobs). Jobs run "
        f"{PARALLEL_JOBS} at a time: hours = Σ job seconds / {PARALLEL_JOBS}.",
        "thesis_nstep_timeout: its budgets are training seconds, so its time is the budgets "
        f"({'; '.join(timeout_lines) or 'preset not in this build'}) plus io (largest measured per checkpoint, "
        f"{io_per_checkpoint:.2f} s, × its checkpoints) and start-up, whatever the speed of the code.",
        f"thesis_tuning: {tuning_note or 'not measured (its agent is not registered)'}.",
        f"The CPU column scales each sample's wall time by its CPU/wall ratio: the machine's load average was "
        f"{load:.1f} on {os.cpu_count()} CPUs during this run (other jobs), which inflates wall time.",
    ]
    body = [
        "## Full-scale projection of the thesis grid (Fig. 6.4, issue 10)",
        "",
        f"Target: all four presets at full scale under {TARGET_HOURS:g} h on this 2-core machine "
        f"({PARALLEL_JOBS} jobs in parallel). **Projection from CPU times (an idle machine): "
        f"{verdict(grand_extra)}; from this run's wall times: {verdict(wall_extra)}** (the "
        f"{missing_jobs} unmeasured jobs at their preset's measured mean — a lower bound if they are the "
        f"costlier techniques; measured jobs alone: {_hours(grand_cpu)} CPU, {_hours(grand_wall)} wall). "
        f"Whole benchmark: {time.perf_counter() - started:.0f} s.",
        "",
        *summary_rows,
        "",
        *[f"- {a}" for a in assumptions],
    ]
    if missing_all:
        body += [
            "- Not measured in this build (left out of the sums; re-run `python -m bench.run grid` after "
            f"merging): {'; '.join(sorted(missing_all))}."
        ]
    body += [
        "",
        "| preset | cell | seeds | episodes/job | wall ms/episode (1st / 2nd / 3rd third) "
        "| mean length (decisions) | CPU ms/episode, last third | io per job | projected (wall) | projected (CPU) |",
        "|---|---|--:|--:|--:|--:|--:|--:|--:|--:|",
        *rows,
    ]
    text = "\n".join(body)
    write_reproduce_section(text, quick)
    return text


def write_reproduce_section(text: str, quick: bool) -> None:
    """Replace (or add) the "Projected full-scale time" section of docs/reproduce.md."""
    from dbql_cli.atomic import atomic_write_text

    stamp = time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime())
    section = "\n".join(
        [
            _MARK[0],
            "## Projected full-scale time",
            "",
            f"_Written by `python -m bench.run grid{' --quick' if quick else ''}` ({stamp}; "
            f"{'quick, rough' if quick else 'full'} run); projected, not measured at full scale._",
            "",
            text.split("\n", 2)[2].strip(),  # the benchmark section without its heading
            _MARK[1],
        ]
    )
    old = REPRODUCE.read_text(encoding="utf-8") if REPRODUCE.is_file() else "# Reproducing the thesis\n"
    pattern = re.compile(re.escape(_MARK[0]) + r".*?" + re.escape(_MARK[1]), re.DOTALL)
    new = pattern.sub(lambda _: section, old) if pattern.search(old) else old.rstrip() + "\n\n" + section
    atomic_write_text(REPRODUCE, new.rstrip() + "\n")


if __name__ == "__main__":
    import logging
    import warnings

    warnings.simplefilter("ignore")
    logging.basicConfig(level=logging.WARNING)
    print(run(quick="--quick" in sys.argv[1:]))
