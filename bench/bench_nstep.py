"""The n-step cells of ``thesis_nstep_timeout`` (RQ 2.2, issue 20): ms per episode of each
(env, agent, n) on this tree and on a baseline tree, in the same run.

RQ 2.2 ("does n-step learning lead to faster learning with regard to training time?") is
answered from episodes per second under a fixed budget of seconds, so every cell has to
run on the same implementation: this bench shows each cell's ``summary.json``
``implementation`` next to its time. Per cell and tree, one fresh process (``PYTHONPATH``
set to the tree, same venv) trains ``EPISODES`` episodes of the preset's job with seed 1
(the preset's settings; an episode budget instead of its seconds) and reports training
``wall_time`` per episode and the process's CPU seconds per episode; trees alternate cell
by cell. The baseline is ``--baseline DIR`` (e.g. a worktree of the commit before the
compiled n-step targets), else ``BASELINE_REF`` extracted with ``git archive``.

    python -m bench.bench_nstep [--quick] [--baseline DIR]
    python -m bench.run nstep [--baseline DIR]
"""

from __future__ import annotations

import json
import resource
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.bench_startup import _env, baseline_tree

CELLS = [
    (env, agent, n) for env in ("cdrive", "racetrack") for agent in ("dbql_dp", "dbql_m") for n in (1, 2, 3)
]
EPISODES = {False: 1000, True: 60}
PARTS = ("acting", "target", "learning_step", "decision_loop")


def _child_cpu() -> float:
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def measure(tree: Path, cell: tuple[str, str, int], episodes: int, work: Path) -> dict:
    env, agent, n = cell
    run_dir = work / f"{tree.name}-{env}-{agent}-{n}"
    overrides = [
        "+experiment=thesis_nstep_timeout", f"+experiment/timeout={env}", f"agent={agent}", f"n={n}", "seed=1",
        "train.seconds=null", f"train.episodes={episodes}", "train.checkpoint_every_seconds=null",
        "train.progress=none", "hydra.mode=RUN", f"hydra.run.dir={run_dir}",
    ]  # fmt: skip
    cpu0 = _child_cpu()
    proc = subprocess.run(
        [sys.executable, "-m", "dbql_cli.cli", "run", *overrides],
        cwd=work, env=_env(tree), capture_output=True, text=True, timeout=3600,
    )  # fmt: skip
    if proc.returncode != 0:
        raise RuntimeError(f"{cell} on {tree} failed: {proc.stderr.strip()[-400:]}")
    summary = json.loads((run_dir / "summary.json").read_text())
    return {
        "ms": 1000 * summary["wall_time"] / summary["episodes"],
        "cpu_ms": 1000 * (_child_cpu() - cpu0) / summary["episodes"],
        "implementation": summary.get("implementation", {}),
    }


def _impl(parts: dict) -> str:
    kinds = {parts.get(p, "?") for p in PARTS}
    if kinds == {"numba"}:
        return "numba (all)"
    return ", ".join(f"{p} {parts.get(p, '?')}" for p in PARTS if parts.get(p) != "numba")


def run(quick: bool = False, baseline: str | None = None) -> str:
    episodes = EPISODES[quick]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        old, label = baseline_tree(baseline, work)
        trees = {"this tree": Path(__file__).resolve().parents[1]} | ({label: old} if old else {})
        results: dict[tuple, dict[str, dict]] = {}
        for cell in CELLS:
            for name, tree in trees.items():
                results.setdefault(cell, {})[name] = measure(tree, cell, episodes, work)
                r = results[cell][name]
                print(
                    f"  nstep {cell} {name}: {r['ms']:.2f} ms/episode, {_impl(r['implementation'])}",
                    flush=True,
                )
    names = list(trees)
    head = "| env | agent | n | " + " | ".join(
        f"ms/episode: {t} | CPU ms/episode: {t} | implementation: {t}" for t in names
    )
    lines = [
        "## The n-step cells of `thesis_nstep_timeout` (issue 20)",
        "",
        f"Each cell: {episodes:,} episodes of the preset's job (seed 1, an episode budget instead of "
        "its seconds), a fresh process per cell and tree, trees alternating. *ms/episode* is "
        "training `wall_time` per episode (file writes off the clock); *CPU ms/episode* is the "
        "whole process's CPU time (start-up included) per episode; *implementation* is "
        "`summary.json`'s (parts not on numba).",
        "",
        head + (" | wall ratio |" if len(names) > 1 else " |"),
        "|---|---|--:|" + "--:|--:|---|" * len(names) + ("--:|" if len(names) > 1 else ""),
    ]
    for cell in CELLS:
        row = results[cell]
        cols = [
            f"{row[t]['ms']:.2f} | {row[t]['cpu_ms']:.2f} | {_impl(row[t]['implementation'])}" for t in names
        ]
        ratio = f" {row[names[0]]['ms'] / row[names[1]]['ms']:.2f}× |" if len(names) > 1 else ""
        lines.append(f"| {cell[0]} | {cell[1]} | {cell[2]} | " + " | ".join(cols) + " |" + ratio)
    return "\n".join(lines)


if __name__ == "__main__":
    args = sys.argv[1:]
    base = args[args.index("--baseline") + 1] if "--baseline" in args else None
    print(run(quick="--quick" in args, baseline=base))
