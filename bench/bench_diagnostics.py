"""What the learning diagnostics in episodes.csv cost (issue 21: at most 5 % of ms/episode):
ms/episode of the same training runs in this tree and in a baseline tree from before them,
interleaved round by round in one run (these machines are noisy).

    python -m bench.run diagnostics --baseline ../base   # a checkout from before the diagnostics

Each run is ``dbql run`` in a subprocess with ``PYTHONPATH`` at the tree; ms/episode is the
run's own training clock (summary.json ``wall_time``, which excludes start-up and file
writes). One warm-up run per tree and cell first (numba's compile cache), not counted.
"""

from __future__ import annotations

import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from bench.bench_startup import _env, baseline_tree
from bench.common import PROJECT_ROOT

#: (label, overrides, episodes): a value agent with a bonus, the expected and sample n-step
#: targets, DQN
CELLS = (
    ("elevators dbql egreedy", ["env=elevators", "agent=dbql"], 1000),
    ("blocksworld dbql icm", ["env=blocksworld", "agent=dbql", "exploration=icm"], 400),
    ("racetrack dbql_dp n=3", ["env=racetrack", "agent=dbql_dp", "n=3"], 1000),
    ("cdrive dbql_s n=3 rnd", ["env=cdrive", "agent=dbql_s", "n=3", "exploration=rnd"], 600),
    ("elevators dqn", ["env=elevators", "agent=dqn"], 1000),
)
TARGET = 1.05


def ms_per_episode(tree: Path, overrides: list[str], episodes: int, work: Path) -> float:
    run_dir = Path(tempfile.mkdtemp(dir=work))
    cmd = [sys.executable, "-m", "dbql_cli.cli", "run", *overrides, f"train.episodes={episodes}"]
    cmd += ["train.progress=none", f"hydra.run.dir={run_dir}"]
    subprocess.run(cmd, cwd=tree, env=_env(tree), check=True, capture_output=True)
    summary = json.loads((run_dir / "summary.json").read_text())
    return 1000.0 * summary["wall_time"] / summary["episodes"]


def run(quick: bool = False, baseline: str | None = None) -> str:
    rounds = 1 if quick else 3
    with tempfile.TemporaryDirectory() as tmp:
        base, label = baseline_tree(baseline, Path(tmp))
        if base is None:
            raise SystemExit(f"no baseline tree: {label}")
        trees = {"this tree": PROJECT_ROOT, "baseline": base}
        times: dict[str, dict[str, list[float]]] = {c[0]: {t: [] for t in trees} for c in CELLS}
        for name, overrides, episodes in CELLS:
            episodes = max(50, episodes // 5) if quick else episodes
            for tree in trees.values():  # warm-up: compile caches
                ms_per_episode(tree, overrides, 20, Path(tmp))
            for r in range(rounds):
                order = list(trees.items()) if r % 2 == 0 else list(trees.items())[::-1]
                for key, tree in order:
                    times[name][key].append(ms_per_episode(tree, overrides, episodes, Path(tmp)))
    lines = [
        "What the learning diagnostics (episodes.csv's last seven columns, docs/run-directory.md)",
        f"cost: ms/episode of the same runs in this tree and in {label}, from before them, interleaved,",
        f"{rounds} round(s) each, the median; the target is at most {TARGET:.2f}×.",
        "",
        "| cell | this tree (ms/episode) | baseline (ms/episode) | ratio |",
        "|---|---:|---:|---:|",
    ]
    ratios = []
    for name, _, _ in CELLS:
        new, old = (statistics.median(times[name][k]) for k in trees)
        ratios.append(new / old)
        lines.append(f"| {name} | {new:.2f} | {old:.2f} | {new / old:.3f}× |")
    geo = statistics.geometric_mean(ratios)
    verdict = "met" if geo <= TARGET else "missed"
    lines += ["", f"Geometric mean of the ratios: **{geo:.3f}×** (target ≤ {TARGET:.2f}×: {verdict})."]
    return "\n".join(lines)


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
