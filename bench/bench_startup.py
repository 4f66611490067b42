"""Start-up of a ``dbql run`` process (issue 19, item 8): the whole process and where its
time goes, phase by phase, for this tree and a baseline tree in the same run.

The command is the issue's, ``dbql run env=elevators agent=dqn train.steps=200000``
(``--quick``: 20,000 steps), in a fresh process with ``PYTHONPATH`` set to the tree
measured, so the baseline (by default the tag ``v0.1.0``, extracted with ``git archive``;
``--baseline DIR`` for a checkout such as a worktree of 42b24b0) runs exactly as this tree
does, in the same venv. Per tree:

1. one warm-up run, not counted (the first run of a tree compiles its kernels into
   numba's cache, and a model not yet in the compile cache is compiled: what every later
   job loads instead);
2. ``REPEATS`` rounds, trees interleaved: a plain run (``python -m dbql_cli.cli run ...``,
   its wall time) and a run under ``bench/startup_probe.py``, which samples the main
   thread's stack every 2 ms and labels the time by phase: the interpreter's start-up,
   imports by top-level package (the first package outside ``dbql_cli`` that an import
   is loading), Hydra/OmegaConf, dbql's CLI, model loading, the run's set-up, numba
   loading or compiling kernels, file writes, the training loop, the exit.

Medians over the rounds. *Everything but training* is the issue's start-up: the whole
process minus its training loop (the episodes), so it includes what happens lazily
inside the loop's time span but is not training (a kernel loaded at its first call,
an import at the first checkpoint, checkpoint writes).

    python -m bench.bench_startup [--quick] [--baseline DIR] [--tree DIR]
    python -m bench.run startup [--baseline DIR]
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from bench.common import project_path

ROOT = Path(__file__).resolve().parents[1]
PROBE = Path(__file__).resolve().parent / "startup_probe.py"
BASELINE_REF = "v0.1.0"
STEPS = {False: 200_000, True: 20_000}
REPEATS = {False: 3, True: 1}
TARGET_SECONDS = 3.0
TIMEOUT = 900

#: Import rows: top-level packages → the row that shows them.
IMPORT_GROUPS = {
    "torch": "torch",
    "numba": "numba (+ llvmlite)",
    "llvmlite": "numba (+ llvmlite)",
    "hydra": "Hydra/OmegaConf (+ plugins, antlr4, yaml)",
    "hydra_plugins": "Hydra/OmegaConf (+ plugins, antlr4, yaml)",
    "omegaconf": "Hydra/OmegaConf (+ plugins, antlr4, yaml)",
    "antlr4": "Hydra/OmegaConf (+ plugins, antlr4, yaml)",
    "yaml": "Hydra/OmegaConf (+ plugins, antlr4, yaml)",
    "momba": "momba",
    "gymnasium": "gymnasium",
    "numpy": "numpy",
    "scipy": "scipy",
    "pandas": "pandas/matplotlib/statsmodels (report)",
    "matplotlib": "pandas/matplotlib/statsmodels (report)",
    "statsmodels": "pandas/matplotlib/statsmodels (report)",
    "rliable": "pandas/matplotlib/statsmodels (report)",
    "optuna": "optuna/ray/submitit/joblib (sweeps)",
    "ray": "optuna/ray/submitit/joblib (sweeps)",
    "submitit": "optuna/ray/submitit/joblib (sweeps)",
    "joblib": "optuna/ray/submitit/joblib (sweeps)",
    "sqlalchemy": "optuna/ray/submitit/joblib (sweeps)",
    "dbql_cli": "dbql_cli's own modules",
}
#: The table's rows in order; the probe's phases and the import groups.
ROWS = (
    "interpreter start-up",
    "import torch",
    "import numba (+ llvmlite)",
    "import Hydra/OmegaConf (+ plugins, antlr4, yaml)",
    "import momba",
    "import gymnasium",
    "import numpy",
    "import scipy",
    "import pandas/matplotlib/statsmodels (report)",
    "import optuna/ray/submitit/joblib (sweeps)",
    "import dbql_cli's own modules",
    "import (other packages)",
    "Hydra/OmegaConf (composition, job set-up)",
    "dbql CLI (overrides, validation, job plan)",
    "model loading",
    "run set-up (agent, exploration, buffers)",
    "numba: load/compile kernels",
    "file writes during training",
    "final writes (after the last episode)",
    "other",
    "interpreter exit",
)
TRAINING = "training (episodes)"


def command(steps: int, run_dir: Path) -> list[str]:
    return ["run", "env=elevators", "agent=dqn", f"train.steps={steps}", f"hydra.run.dir={run_dir}"]


def _env(tree: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["PYTHONPATH"] = str(tree)
    env.setdefault("DBQL_MODEL_PATH", str(ROOT.parent / "shared" / "models"))
    return env


def baseline_tree(baseline: str | None, tmp: Path) -> tuple[Path | None, str]:
    """The baseline's source tree and its label: ``baseline`` if given, else
    ``BASELINE_REF`` extracted from git into ``tmp`` (None if that fails)."""
    if baseline:
        path = Path(baseline).expanduser().resolve()
        if not (path / "dbql_cli" / "cli.py").is_file():
            raise SystemExit(f"--baseline {baseline}: not a dbql source tree (no dbql_cli/cli.py)")
        rev = subprocess.run(
            ["git", "-C", str(path), "rev-parse", "--short", "HEAD"], capture_output=True, text=True
        ).stdout.strip()
        return path, f"{project_path(path)}{f' ({rev})' if rev else ''}"
    out = tmp / "baseline"
    out.mkdir()
    archive = subprocess.run(
        ["git", "-C", str(ROOT), "archive", BASELINE_REF, "dbql_cli", "conf"], capture_output=True
    )
    if archive.returncode != 0:
        return None, f"{BASELINE_REF} (not available: {archive.stderr.decode().strip()[:80]})"
    subprocess.run(["tar", "-x", "-C", str(out)], input=archive.stdout, check=True)
    return out, f"{BASELINE_REF} (`git archive`)"


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def plain_run(tree: Path, steps: int, work: Path, name: str) -> tuple[float, float, dict]:
    """Wall and CPU seconds of one ``dbql run`` process, and its summary.json."""
    run_dir = work / name
    cmd = [sys.executable, "-m", "dbql_cli.cli", *command(steps, run_dir)]
    cpu0, started = _child_cpu(), time.perf_counter()
    proc = subprocess.run(cmd, cwd=work, env=_env(tree), capture_output=True, text=True, timeout=TIMEOUT)
    wall, cpu = time.perf_counter() - started, _child_cpu() - cpu0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    return wall, cpu, json.loads((run_dir / "summary.json").read_text())


def probed_run(tree: Path, steps: int, work: Path, name: str) -> dict[str, dict[str, float]]:
    """One run under the stack sampler: wall and CPU seconds per row (``phases``)."""
    run_dir, out = work / name, work / f"{name}.json"
    cmd = [sys.executable, str(PROBE), str(out), *command(steps, run_dir)]
    env = _env(tree)
    cpu0 = _child_cpu()
    env["DBQL_PROBE_SPAWN"] = repr(time.time())
    proc = subprocess.run(cmd, cwd=work, env=env, capture_output=True, text=True, timeout=TIMEOUT)
    ended, cpu = time.time(), _child_cpu() - cpu0
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({proc.returncode}): {proc.stderr.strip()[-400:]}")
    return phases(json.loads(out.read_text()), ended, cpu)


def phases(record: dict, ended: float, total_cpu: float) -> dict[str, dict[str, float]]:
    """The table's rows from a probe record (``startup_probe.py``): ``{"wall": …, "cpu": …}``."""
    wall = dict.fromkeys((*ROWS, TRAINING), 0.0)
    cpu = dict.fromkeys((*ROWS, TRAINING), 0.0)
    segments = record["segments"]
    training = [s for s in segments if s[0] == TRAINING]
    last_episode = training[-1][2] if training else float("inf")
    for phase, start, end, cpu_start, cpu_end in segments:
        if phase.startswith("import "):
            package = phase.removeprefix("import ")
            row = (
                f"import {IMPORT_GROUPS[package]}" if package in IMPORT_GROUPS else "import (other packages)"
            )
        elif phase == "file writes":
            row = (
                "final writes (after the last episode)"
                if start >= last_episode
                else "file writes during training"
            )
        elif phase in wall:
            row = phase
        else:
            row = "other"
        wall[row] += end - start
        cpu[row] += cpu_end - cpu_start
    wall["interpreter start-up"] = record["first_line"] - record["spawn"] + record["sampled_from"]
    cpu["interpreter start-up"] = record["first_cpu"]
    wall["interpreter exit"] = ended - record["main_returned"]
    cpu["interpreter exit"] = max(0.0, total_cpu - record["returned_cpu"])
    wall["total"], cpu["total"] = ended - record["spawn"], total_cpu
    for rows in (wall, cpu):
        rows["everything but training"] = rows["total"] - rows[TRAINING]
    wall["before the first episode"] = (
        record["first_line"]
        - record["spawn"]
        + (training[0][1] if training else record["main_returned"] - record["first_line"])
    )
    cpu["before the first episode"] = training[0][3] if training else record["returned_cpu"]
    return {"wall": wall, "cpu": cpu}


def measure(trees: dict[str, Path], quick: bool) -> dict[str, dict]:
    steps, repeats = STEPS[quick], REPEATS[quick]
    results: dict[str, dict] = {
        label: {"plain": [], "plain_cpu": [], "summary": [], "probe": []} for label in trees
    }
    with tempfile.TemporaryDirectory(prefix="dbql-bench-startup-") as tmp:
        work = Path(tmp)
        for label, tree in trees.items():
            t0 = time.perf_counter()
            plain_run(tree, steps, work, f"warmup-{label}")
            print(f"  startup {label}: warm-up {time.perf_counter() - t0:.1f} s", file=sys.stderr, flush=True)
        for r in range(repeats):
            for label, tree in trees.items():
                wall, cpu, summary = plain_run(tree, steps, work, f"plain-{label}-{r}")
                probe = probed_run(tree, steps, work, f"probe-{label}-{r}")
                results[label]["plain"].append(wall)
                results[label]["plain_cpu"].append(cpu)
                results[label]["summary"].append(summary)
                results[label]["probe"].append(probe)
                print(
                    f"  startup {label} round {r + 1}: {wall:.1f} s plain ({cpu:.1f} s CPU), "
                    f"{probe['wall']['total']:.1f} s probed, "
                    f"{probe['wall']['everything but training']:.1f} s not training "
                    f"({probe['cpu']['everything but training']:.1f} s CPU)",
                    file=sys.stderr,
                    flush=True,
                )
    return results


def _median(values: list[float]) -> float:
    return statistics.median(values) if values else float("nan")


def _ratio(new: float, old: float) -> str:
    if not (old > 0.005 and new == new):
        return ""
    return f"{new / old:.2f}×"


def render(results: dict[str, dict], labels: dict[str, str], quick: bool, load: tuple[float, float]) -> str:
    order = list(results)
    pair = len(order) == 2

    def medians(kind: str) -> dict[str, dict[str, float]]:
        return {
            k: {row: _median([p[kind][row] for p in v["probe"]]) for row in v["probe"][0][kind]}
            for k, v in results.items()
        }

    wall, cpu = medians("wall"), medians("cpu")
    plain = {k: _median(v["plain"]) for k, v in results.items()}
    plain_cpu = {k: _median(v["plain_cpu"]) for k, v in results.items()}
    trained = {k: _median([s["wall_time"] for s in v["summary"]]) for k, v in results.items()}
    io = {k: _median([s.get("io_seconds", 0.0) for s in v["summary"]]) for k, v in results.items()}
    names = [labels[k] for k in order]
    head = "| phase | " + " | ".join(f"wall s: {n}" for n in names)
    head += " | wall ratio | " if pair else " | "
    head += " | ".join(f"CPU s: {n}" for n in names) + (" | CPU ratio |" if pair else " |")
    cols = len(order) * 2 + (2 if pair else 0)
    lines = [head, "|---|" + "--:|" * cols]

    def row(name: str, w: dict[str, float], c: dict[str, float] | None, bold: bool = False) -> None:
        def cells(values: dict[str, float] | None) -> list[str]:
            if values is None:
                return [""] * (len(order) + (1 if pair else 0))
            out = [f"**{values[k]:.2f}**" if bold else f"{values[k]:.2f}" for k in order]
            return out + ([_ratio(values[order[1]], values[order[0]])] if pair else [])

        lines.append("| " + " | ".join([name, *cells(w), *cells(c)]) + " |")

    for name in ROWS:
        if any(wall[k][name] >= 0.005 or cpu[k][name] >= 0.005 for k in order):
            row(name, {k: wall[k][name] for k in order}, {k: cpu[k][name] for k in order})
    row(TRAINING, {k: wall[k][TRAINING] for k in order}, {k: cpu[k][TRAINING] for k in order})
    row(
        "whole process (under the sampler)",
        {k: wall[k]["total"] for k in order},
        {k: cpu[k]["total"] for k in order},
    )
    every = "everything but training"
    row(every, {k: wall[k][every] for k in order}, {k: cpu[k][every] for k in order}, bold=True)
    before = "before the first episode"
    row(f"of which {before}", {k: wall[k][before] for k in order}, {k: cpu[k][before] for k in order})
    row("whole process, plain run (no sampler)", plain, plain_cpu, bold=True)
    row("training wall_time (summary.json)", trained, None)
    row("io_seconds (summary.json: checkpoints, logs)", io, None)

    new, old = order[-1], order[0]
    verdict = {
        k: "meets" if v <= TARGET_SECONDS else "misses"
        for k, v in (("wall", wall[new][every]), ("cpu", cpu[new][every]))
    }
    baseline_note = (
        f" (baseline: {wall[old][every]:.1f} s wall, {cpu[old][every]:.1f} s CPU; whole process "
        f"{plain[old]:.1f} s)"
        if pair
        else ""
    )
    rounds = len(results[new]["plain"])
    largest = sorted(((cpu[new][r], r) for r in ROWS), reverse=True)[:4]
    largest_text = ", ".join(f"{name} {seconds:.2f} s" for seconds, name in largest)
    return f"""## Start-up of `dbql run` (issue 19)

`dbql run env=elevators agent=dqn train.steps={STEPS[quick]:,}`, a fresh process per run with \
`PYTHONPATH` set to the tree measured (same venv, same machine, trees interleaved), after one \
warm-up run per tree (numba's cache and the model's compile cache filled). Median of \
{rounds} round(s). Phases from a stack sampler (`bench/startup_probe.py`, every 2 ms; imports by \
the first package outside `dbql_cli` being loaded, wherever they happen, e.g. torch's at the \
first checkpoint); the plain run is the same command without the sampler. *Everything but \
training* = the whole process minus its episode loop: the issue's start-up. Wall seconds \
grow with the machine's load; the process's CPU seconds much less (on an idle machine the \
wall time of this single-threaded start-up is about its CPU time).

{chr(10).join(lines)}

Everything but training on this tree: **{wall[new][every]:.1f} s wall, {cpu[new][every]:.1f} s CPU** \
(the ≤ {TARGET_SECONDS:.0f} s target: wall {verdict["wall"]}, CPU {verdict["cpu"]}){baseline_note}. \
Its largest parts (CPU): {largest_text}. Load average (1 min) before / after: \
{load[0]:.1f} / {load[1]:.1f} on {os.cpu_count()} CPUs.
""" + ("" if pair else "\n_No baseline measured (see the stderr of the run)._\n")


def run(quick: bool = False, baseline: str | None = None, tree: str | None = None) -> str:
    """Measure and return the Markdown section; ``tree``: the tree to measure instead of
    this checkout (e.g. an export of a commit)."""
    load_before = os.getloadavg()[0]
    measured = Path(tree).expanduser().resolve() if tree else ROOT
    if not (measured / "dbql_cli" / "cli.py").is_file():
        raise SystemExit(f"--tree {tree}: not a dbql source tree (no dbql_cli/cli.py)")
    with tempfile.TemporaryDirectory(prefix="dbql-bench-startup-base-") as tmp:
        base, base_label = baseline_tree(baseline, Path(tmp))
        trees: dict[str, Path] = {}
        labels: dict[str, str] = {}
        if base is not None:
            trees["baseline"], labels["baseline"] = base, f"baseline {base_label}"
        else:
            print(f"  startup: no baseline: {base_label}", file=sys.stderr, flush=True)
        trees["this tree"], labels["this tree"] = measured, "this tree" if tree is None else str(measured)
        results = measure(trees, quick)
    return render(results, labels, quick, (load_before, os.getloadavg()[0]))


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--baseline", metavar="DIR", help=f"baseline source tree (default: {BASELINE_REF})")
    parser.add_argument("--tree", metavar="DIR", help="the tree to measure (default: this checkout)")
    args = parser.parse_args()
    print(run(quick=args.quick, baseline=args.baseline, tree=args.tree))
