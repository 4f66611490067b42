"""Hard exploration (issues 8, 20): what does Go-Explore's archive add?

``run`` (``python -m bench.run hardexplore``): ``egreedy``, ``icm``, ``rnd``,
``goexplore_icm`` and ``goexplore_rnd`` on the combination-lock chain (``env=chain``,
dbql_cli/envs/generators/chain.py), every cell with the same overrides (:data:`COMMON`)
and thesis defaults otherwise, seeds 1–3. ``icm``/``rnd`` are the Go-Explore cells
without the archive, so the difference between them is the archive's.

``--returns``: ``exploration.return_to_terminal`` false (the default) vs true (the thesis
literally) for ``goexplore_icm`` (``--kinds icm,rnd`` adds ``goexplore_rnd``) on the
chain, elevators and blocksworld, seeds 1–3.

Every job is ``dbql run …`` then ``dbql dsmc <run> --method exact --horizon 100``
(:data:`PARALLEL` at a time, each in its own process): the exact GRP of each checkpoint's
greedy policy at the horizon T = 100 of the runs.

    python -m bench.bench_hardexplore [--quick]
    python -m bench.bench_hardexplore --returns [--kinds icm,rnd] [--episodes ENV=N ...] [--out DIR]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pandas as pd

ROOT = Path(__file__).resolve().parents[1]
TECHNIQUES = ("egreedy", "icm", "rnd", "goexplore_icm", "goexplore_rnd")
SEEDS = (1, 2, 3)
PARALLEL = 2
THRESHOLD = 0.9
#: Every cell's overrides: a chain episode is a few steps long, so the default learning
#: step every 20 steps would give a few hundred learning steps in the budget.
COMMON = ("agent.learn_every=2",)
#: (episodes, checkpoint every) per env; the first of --quick
BUDGETS = {
    "chain": {False: (800, 50), True: (300, 50)},
    "elevators": {False: (10_000, 500), True: (1_000, 250)},
    "blocksworld": {False: (100_000, 1_000), True: (1_000, 250)},
}


def _status(run_dir: Path) -> str | None:
    path = run_dir / "summary.json"
    return json.loads(path.read_text()).get("status") if path.is_file() else None


def job(env: str, technique: str, seed: int, episodes: int, every: int, root: Path, extra=()) -> dict:
    """Train and evaluate one run (what ``root`` already holds of it is kept)."""
    name = "-".join([env, technique, *[e.split(".")[-1].replace("=", "") for e in extra], f"seed{seed}"])
    run_dir = root / name
    overrides = [f"env={env}", "agent=dbql", f"exploration={technique}", f"seed={seed}"]
    overrides += [f"train.episodes={episodes}", f"train.checkpoint_every_episodes={every}"]
    overrides += [*(COMMON if env == "chain" else ()), *extra, "train.progress=none"]
    cli = [sys.executable, "-m", "dbql_cli.cli"]
    env_vars = os.environ | {"PYTHONPATH": str(ROOT)}
    if not (run_dir / "dsmc.csv").is_file():
        if _status(run_dir) != "complete":  # a run killed midway resumes from its last snapshot
            train = [*cli, "run", *overrides, f"hydra.run.dir={run_dir}"]
            if (run_dir / "episodes.csv").is_file():
                train = [*cli, "run", "--resume", str(run_dir)]
            subprocess.run(train, env=env_vars, check=True, stdout=subprocess.DEVNULL)  # the log is dbql.log
        dsmc = ["dsmc", str(run_dir), "--method", "exact", "--horizon", "100", "--no-progress", "-j", "1"]
        subprocess.run([*cli, *dsmc], env=env_vars, check=True, capture_output=True)
    frame = pd.read_csv(run_dir / "dsmc.csv")
    curve = frame[frame["method"] == "exact"].set_index("episode")["grp"].sort_index()
    reached = curve[curve >= THRESHOLD]
    summary = json.loads((run_dir / "summary.json").read_text())
    goals = pd.read_csv(run_dir / "episodes.csv", usecols=["goal"])["goal"].to_numpy()
    archive = summary.get("archive", {})
    return {
        "env": env,
        "technique": technique,
        "setting": " ".join(extra),
        "seed": seed,
        "episodes": episodes,
        "grp": float(curve.iloc[-1]),
        "first": int(reached.index[0]) if reached.size else None,
        "goal episodes": int(goals.sum()),
        "returns": archive.get("returns"),
        "completed": archive.get("completed_share"),
        "replayed": archive.get("mean_replayed_length"),
        "seconds": float(summary["wall_time"]),
        "command": "dbql run " + " ".join(overrides),
    }


def run_jobs(specs: list[tuple], root: Path) -> list[dict]:
    with ThreadPoolExecutor(PARALLEL) as pool:
        return list(pool.map(lambda spec: job(*spec[:5], root, spec[5:]), specs))


def _first(value) -> str:
    return "—" if value is None or value != value else f"{int(value):,}"


def _share(value) -> str:
    return "" if value is None else f"{value:.2f}"


def fair_section(rows: list[dict], seconds: float) -> str:
    df = pd.DataFrame(rows)
    episodes = int(df.episodes.iloc[0])
    lines = [
        "## Hard exploration: Go-Explore vs its curiosity bonus alone on the chain (issues 8, 20)",
        "",
        f"`dbql run env=chain agent=dbql exploration=<t> seed=<s> train.episodes={episodes} "
        f"{' '.join(COMMON)}` for every cell (thesis defaults otherwise), then `dbql dsmc <run> --method "
        "exact --horizon 100`: a 10-position combination lock with 4 actions (a wrong action ends the "
        "episode with a decoy reward, the goal pays 100), one-hot observation, noise 0.05; the optimal "
        f"GRP is ≈ 1. *first ≥ {THRESHOLD}*: the first checkpoint whose exact GRP reaches it. "
        f"Whole benchmark: {seconds:.0f} s.",
        "",
        f"| technique | seed | final exact GRP | first ≥ {THRESHOLD} | goal episodes | returns "
        "| completed returns | mean replayed length | training s |",
        "|---|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['technique']} | {r['seed']} | {r['grp']:.3f} | {_first(r['first'])} | {r['goal episodes']} "
            f"| {r['returns'] if r['returns'] is not None else ''} | {_share(r['completed'])} "
            f"| {_share(r['replayed'])} | {r['seconds']:.1f} |"
        )
    by = df.groupby("technique")
    hits, means = (by.grp.apply(lambda g: int((g >= THRESHOLD).sum())), by.grp.mean())
    goals, firsts = by["goal episodes"].mean(), by["first"].median()
    lines += [
        "",
        f"| technique | seeds with final GRP ≥ {THRESHOLD} | mean final GRP | median first ≥ {THRESHOLD} "
        "| mean goal episodes |",
        "|---|--:|--:|--:|--:|",
    ]
    lines += [
        f"| {t} | {hits[t]} / {len(SEEDS)} | {means[t]:.3f} | {_first(firsts[t])} | {goals[t]:.1f} |"
        for t in TECHNIQUES
    ]
    added = "; ".join(
        f"goexplore_{k} {hits['goexplore_' + k]}/{len(SEEDS)} seeds (mean GRP {means['goexplore_' + k]:.2f}, "
        f"median first ≥ {THRESHOLD} {_first(firsts['goexplore_' + k])}, {goals['goexplore_' + k]:.1f} goal "
        f"episodes) vs {k} alone {hits[k]}/{len(SEEDS)} ({means[k]:.2f}, {_first(firsts[k])}, {goals[k]:.1f})"
        for k in ("icm", "rnd")
    )
    lines += [
        "",
        f"*What the archive adds over the curiosity bonus alone* (same module, same bonus in the TD "
        f"targets, same ε schedule; the archive and its returns are the only difference): {added}; "
        f"ε-greedy: {hits['egreedy']}/{len(SEEDS)} (mean {means['egreedy']:.2f}).",
    ]
    return "\n".join(lines)


def returns_section(rows: list[dict], seconds: float) -> str:
    df = pd.DataFrame(rows)
    lines = [
        "## Go-Explore: returns into terminal states, off (default) vs on (the thesis)",
        "",
        "Per env: `dbql run env=<env> agent=dbql exploration=<t> exploration.return_to_terminal=<b> "
        "seed=<s> train.episodes=<N> train.checkpoint_every_episodes=<C>` (chain: also "
        f"`{' '.join(COMMON)}`), then `dbql dsmc <run> --method exact --horizon 100`. *first ≥ {THRESHOLD}*: "
        "the first checkpoint whose exact GRP reaches it; *completed returns*: the share of returns that "
        "reached their entry's end; *mean replayed length*: steps replayed per return (summary.json). "
        f"Whole measurement: {seconds:.0f} s.",
        "",
        f"| env | technique | return_to_terminal | seed | episodes | final exact GRP | first ≥ {THRESHOLD} "
        "| returns | completed returns | mean replayed length | training s |",
        "|---|---|---|--:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['env']} | {r['technique']} | {r['setting'].split('=')[-1]} | {r['seed']} | {r['episodes']:,} "
            f"| {r['grp']:.3f} | {_first(r['first'])} | {r['returns']} | {_share(r['completed'])} "
            f"| {_share(r['replayed'])} | {r['seconds']:.0f} |"
        )
    lines += [
        "",
        f"| env | technique | return_to_terminal | mean final GRP | seeds ≥ {THRESHOLD} "
        f"| median first ≥ {THRESHOLD} (seeds that reached it) | mean completed returns |",
        "|---|---|---|--:|--:|--:|--:|",
    ]
    for (env, technique, setting), g in df.groupby(["env", "technique", "setting"], sort=False):
        first = g["first"].dropna()
        lines.append(
            f"| {env} | {technique} | {setting.split('=')[-1]} | {g.grp.mean():.3f} "
            f"| {int((g.grp >= THRESHOLD).sum())} / {len(g)} "
            f"| {_first(first.median()) if first.size else '—'} ({first.size}) | {g.completed.mean():.2f} |"
        )
    return "\n".join(lines)


def run(quick: bool = False, root: Path | None = None) -> str:
    episodes, every = BUDGETS["chain"][quick]
    started = time.perf_counter()
    with tempfile.TemporaryDirectory() as tmp:
        specs = [("chain", t, s, episodes, every) for t in TECHNIQUES for s in SEEDS]
        rows = run_jobs(specs, root or Path(tmp))
    return fair_section(rows, time.perf_counter() - started)


def run_returns(kinds: list[str], budgets: dict[str, tuple[int, int]], root: Path) -> str:
    specs = [
        (env, f"goexplore_{kind}", seed, *budget, f"exploration.return_to_terminal={flag}")
        for env, budget in budgets.items()
        for kind in kinds
        for flag in ("false", "true")
        for seed in SEEDS
    ]
    started = time.perf_counter()
    rows = run_jobs(specs, root)
    return returns_section(rows, time.perf_counter() - started)


def main(argv: list[str]) -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true")
    parser.add_argument("--returns", action="store_true", help="return_to_terminal off vs on")
    parser.add_argument("--kinds", default="icm", help="Go-Explore's curiosity modules (icm,rnd)")
    parser.add_argument("--envs", default="chain,elevators,blocksworld")
    parser.add_argument("--episodes", nargs="*", default=[], metavar="ENV=N[:EVERY]")
    parser.add_argument("--out", type=Path, help="run directories (kept; complete runs are reused)")
    args = parser.parse_args(argv)
    if not args.returns:
        print(run(quick=args.quick, root=args.out))
        return
    budgets = {env: BUDGETS[env][args.quick] for env in args.envs.split(",")}
    for item in args.episodes:
        env, _, size = item.partition("=")
        n, _, every = size.partition(":")
        budgets[env] = (int(n), int(every) if every else budgets[env][1])
    with tempfile.TemporaryDirectory() as tmp:
        print(run_returns(args.kinds.split(","), budgets, args.out or Path(tmp)))


if __name__ == "__main__":
    main(sys.argv[1:])
