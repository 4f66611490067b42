"""`dbql report` benchmark (issue 5): 50 runs × 10,000 episodes in under 30 s.

A synthetic multirun directory is written to a temporary directory (the layout of the
thesis's n-step experiments: 2 envs × 1 agent × n = 1..5 × 5 seeds = 50 runs, 10,000
episodes each, a DSMC checkpoint every 500 episodes with statistical and optimal rows,
timers), then ``dbql report`` runs on it as a user runs it: a fresh process, every
figure kind on both x-axes, all tables, report.html and report.md. The wall time of
that process (imports included) is the measured number, best of ``REPEATS``; the stage
times come from one in-process run.

    python -m bench.bench_report [--quick]
"""

from __future__ import annotations

import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
RUNS = {False: (2, 5, 5, 10_000), True: (1, 2, 3, 2_000)}  # envs, n values, seeds, episodes
REPEATS = {False: 3, True: 1}
TARGET_SECONDS = 30.0


def make_sweep(root: Path, quick: bool) -> tuple[int, int, float]:
    """Write the synthetic sweep; returns (runs, episodes per run, seconds it took)."""
    sys.path.insert(0, str(ROOT))
    from tests.report_fixtures import synthetic_sweep

    envs, ns, seeds, episodes = RUNS[quick]
    t0 = time.perf_counter()
    dirs = synthetic_sweep(
        root,
        envs=("cdrive", "racetrack")[:envs],
        agents=("dbql_dp",),
        ns=tuple(range(1, ns + 1)),
        seeds=tuple(range(1, seeds + 1)),
        episodes=episodes,
        checkpoint_every=500 if not quick else 200,
    )
    return len(dirs), episodes, time.perf_counter() - t0


def time_cli(sweep: Path) -> tuple[float, float]:
    """Wall and CPU seconds of one `dbql report` process."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run(
        [sys.executable, "-m", "dbql_cli.cli", "report", str(sweep), "-q"],
        check=True,
        cwd=ROOT,
        stdout=subprocess.DEVNULL,
    )
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    cpu = (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)
    return wall, cpu


def run(quick: bool = False) -> str:
    """Measure and return the Markdown section."""
    from dbql_cli.report.build import make_report

    with tempfile.TemporaryDirectory(prefix="dbql-bench-report-") as tmp:
        sweep = Path(tmp) / "multirun" / "2026-12-14" / "10-00-00"
        runs, episodes, gen = make_sweep(sweep, quick)
        size = sum(f.stat().st_size for f in sweep.rglob("*") if f.is_file())
        load_before = os.getloadavg()[0]
        times = [time_cli(sweep) for _ in range(REPEATS[quick])]
        wall, cpu = min(times)
        result = make_report([sweep], kinds=("training", "dsmc", "nstep", "timers"))
        stages = result.seconds
        figures = len(result.figures)
        out_size = sum(f.stat().st_size for f in result.out.rglob("*") if f.is_file())
        load_after = os.getloadavg()[0]

    verdict = "meets" if wall < TARGET_SECONDS else "MISSES"
    rows = "\n".join(f"| {k} | {v:.2f} |" for k, v in stages.items())
    return f"""## `dbql report` (issue 5)

{runs} runs × {episodes:,} episodes (synthetic multirun: {RUNS[quick][0]} env(s) × dbql_dp × n = 1..{RUNS[quick][1]} \
× {RUNS[quick][2]} seeds; DSMC every {500 if not quick else 200} episodes; {size / 1e6:.0f} MB of run files, \
written in {gen:.1f} s). `dbql report DIR` in a fresh process, all figure kinds on both x-axes \
({figures} figures as PNG + PDF), all tables, report.html + report.md ({out_size / 1e6:.1f} MB).

| measure | value |
|---|---|
| wall time, best of {len(times)} | **{wall:.1f} s** ({verdict} the < {TARGET_SECONDS:.0f} s target) |
| CPU time (user + sys) of that run | {cpu:.1f} s |
| all wall times | {", ".join(f"{w:.1f} s" for w, _ in times)} |
| load average before / after | {load_before:.1f} / {load_after:.1f} |

Stages of one in-process run (seconds):

| stage | seconds |
|---|---|
{rows}
"""


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv[1:]))
