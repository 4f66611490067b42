"""Learning of two code trees side by side: the final exact GRP (H = 100) of a few cells on
3 seeds, for issue 19's "learning is unchanged in substance" (the new default must land
within the old code's seed range).

    python -m bench.compare_learning --tree ../old --out ../learn_old
    python -m bench.compare_learning --tree . --out ../learn_new
    python -m bench.compare_learning --table ../learn_old ../learn_new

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


def grp_curve(run_dir: Path) -> pd.Series:
    """Exact GRP (H = 100) per checkpoint episode."""
    frame = pd.read_csv(run_dir / "dsmc.csv")
    rows = frame[(frame["method"] == "exact") & (frame["horizon"].astype(str) == "100")]
    return rows.set_index("episode")["grp"].sort_index()


def final_grp(run_dir: Path) -> float:
    return float(grp_curve(run_dir).iloc[-1])


def late_grp(run_dir: Path) -> float:
    """Mean exact GRP over the second half of the checkpoints (less noisy than the last)."""
    curve = grp_curve(run_dir)
    return float(curve.iloc[len(curve) // 2 :].mean())


def table(old: Path, new: Path) -> str:
    lines = [
        "| cell | final GRP, old (seeds 1, 2, 3) | final, new | new in old range "
        "| late mean GRP, old | late mean, new | new in old range |",
        "|---|---|---|---|---|---|---|",
    ]
    fmt = lambda vs: ", ".join(f"{v:.2f}" for v in vs)  # noqa: E731
    for cell in CELLS:
        key = cell.replace(" ", "_").replace("=", "")
        runs = [
            [root / key / f"seed{s}" for s in SEEDS if (root / key / f"seed{s}" / "dsmc.csv").is_file()]
            for root in (old, new)
        ]
        if not all(runs):
            continue
        row = [cell]
        for measure in (final_grp, late_grp):
            o, n = ([measure(r) for r in side] for side in runs)
            inside = sum(min(o) - 1e-9 <= v <= max(o) + 1e-9 for v in n)
            row += [fmt(o), fmt(n), f"{inside}/{len(n)}"]
        lines.append("| " + " | ".join(row) + " |")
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
