"""Learning of two code trees side by side: the final exact GRP (H = 100) of a few cells on
3 seeds, for issue 19's "learning is unchanged in substance" (the new default must land
within the old code's seed range).

    python -m bench.compare_learning --tree /work/old --out /tmp/learn_old
    python -m bench.compare_learning --tree . --out /tmp/learn_new
    python -m bench.compare_learning --table /tmp/learn_old /tmp/learn_new

Each cell is trained by ``dbql run`` of that tree (``PYTHONPATH=TREE``) and its last
checkpoint evaluated by ``dbql dsmc --method exact --horizon 100``.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
from pathlib import Path

import pandas as pd

#: cell name → overrides (budgets as the issue states them)
CELLS = {
    "elevators dbql": ["env=elevators", "agent=dbql", "train.episodes=10000"],
    "elevators dqn": ["env=elevators", "agent=dqn", "train.episodes=10000"],
    "racetrack dbql_dp n=1": ["env=racetrack", "agent=dbql_dp", "n=1", "train.episodes=5000"],
    "racetrack dbql_dp n=3": ["env=racetrack", "agent=dbql_dp", "n=3", "train.episodes=5000"],
    "blocksworld dbql goexplore_icm": [
        "env=blocksworld",
        "agent=dbql",
        "exploration=goexplore_icm",
        "train.episodes=10000",
    ],
}
SEEDS = (1, 2, 3)


def run_tree(tree: Path, out: Path, cells: list[str]) -> None:
    tree = tree.resolve()  # cwd too: `python -m` puts the working directory first on sys.path
    env = {**os.environ, "PYTHONPATH": str(tree)}
    for cell in cells:
        for seed in SEEDS:
            run_dir = out / cell.replace(" ", "_").replace("=", "") / f"seed{seed}"
            if not (run_dir / "dsmc.csv").is_file():
                overrides = [*CELLS[cell], f"seed={seed}", "train.progress=none", f"hydra.run.dir={run_dir}"]
                if not (run_dir / "summary.json").is_file():
                    subprocess.run(
                        [sys.executable, "-m", "dbql_cli.cli", "run", *overrides],
                        env=env,
                        cwd=tree,
                        check=True,
                    )
                subprocess.run(
                    [sys.executable, "-m", "dbql_cli.cli", "dsmc", str(run_dir), "--method", "exact",
                     "--horizon", "100", "--no-progress", "--jobs", "1"],
                    env=env, cwd=tree, check=True,
                )  # fmt: skip
            print(cell, seed, final_grp(run_dir), flush=True)


def final_grp(run_dir: Path) -> float:
    frame = pd.read_csv(run_dir / "dsmc.csv")
    rows = frame[(frame["method"] == "exact") & (frame["horizon"].astype(str) == "100")]
    return float(rows.loc[rows["episode"].idxmax(), "grp"])


def table(old: Path, new: Path) -> str:
    lines = [
        "| cell | old: final exact GRP (seeds 1, 2, 3) | new | new within old range |",
        "|---|---|---|---|",
    ]
    for cell in CELLS:
        key = cell.replace(" ", "_").replace("=", "")
        values = []
        for root in (old, new):
            values.append(
                [
                    final_grp(root / key / f"seed{s}")
                    for s in SEEDS
                    if (root / key / f"seed{s}" / "dsmc.csv").is_file()
                ]
            )
        o, n = values
        if not o or not n:
            continue
        inside = sum(min(o) - 1e-9 <= v <= max(o) + 1e-9 for v in n)
        fmt = lambda vs: ", ".join(f"{v:.3f}" for v in vs)  # noqa: E731
        lines.append(f"| {cell} | {fmt(o)} | {fmt(n)} | {inside}/{len(n)} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tree", type=Path)
    parser.add_argument("--out", type=Path)
    parser.add_argument("--cells", nargs="*", default=list(CELLS))
    parser.add_argument("--table", nargs=2, type=Path)
    args = parser.parse_args()
    if args.table:
        print(table(*args.table))
    else:
        run_tree(args.tree, args.out, args.cells)


if __name__ == "__main__":
    main()
