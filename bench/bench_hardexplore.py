"""Hard-exploration demonstration (issue 8): Stochastic Go-Explore vs ε-greedy on the
combination-lock chain (``env=chain``, dbql_cli/envs/generators/chain.py).

The chain has 10 positions and 4 actions; a wrong action ends the episode with a decoy
reward of 1 (the goal pays 100), the observation is one-hot (nothing grows along the
chain) and the key fails to advance with probability 0.05. A random walk reaches the goal
with probability 4^-10 ≈ 10^-6 per episode, and a greedy agent that has not seen the goal
takes the decoy; the best policy reaches the goal within T = 100 with probability ≈ 1.

For each technique and seed 1, 2, 3, ``dbql run env=chain agent=dbql exploration=<t>``
trains ``EPISODES`` episodes (the budget; thesis defaults otherwise), then the final
checkpoint's greedy policy is evaluated exactly (``dbql_cli.dsmc.exact``, horizon T).
Claim: ``goexplore_icm`` and ``goexplore_rnd`` reach GRP ≥ 0.9 on at least 2 of 3 seeds,
``egreedy`` stays near 0.

    python -m bench.bench_hardexplore [--quick]
"""

from __future__ import annotations

import sys
import tempfile
import time
from pathlib import Path

import pandas as pd

TECHNIQUES = ("egreedy", "goexplore_icm", "goexplore_rnd")
SEEDS = (1, 2, 3)
EPISODES = {False: 800, True: 300}
#: The stated configuration (besides thesis defaults): learning every 2 steps for every
#: technique (a chain episode is a few steps long, so the default 20 would give only a few
#: hundred learning steps in the budget), and for Go-Explore sampling from 10 entries on
#: (the chain has few distinct trajectories: the archive shares prefixes) and a return
#: weight that keeps the decoy's return (+1) below the intrinsic values while a goal
#: trajectory (+100) still dominates.
COMMON = ["agent.learn_every=2"]
GOEXPLORE = ["exploration.min_size=10", "exploration.return_weight=0.001"]
THRESHOLD = 0.9


def final_grp(run_dir: Path) -> float:
    """Exact GRP (horizon T) of the run's last checkpoint's greedy policy."""
    from dbql_cli.dsmc.exact import exact, policy_actions
    from dbql_cli.dsmc.policy import greedy_policy
    from dbql_cli.dsmc.runner import run_env
    from dbql_cli.envs import registry
    from dbql_cli.nn.checkpoint import load_checkpoint

    cfg = run_env(run_dir)
    model = registry.build(cfg).model
    ckpt = load_checkpoint(sorted((run_dir / "checkpoints").glob("ckpt_*.pt"))[-1])
    actions = policy_actions(model, greedy_policy(ckpt, model))
    return float(exact(model, actions, cfg.max_steps).grp)


def measure(technique: str, seed: int, episodes: int, root: Path) -> dict:
    from dbql_cli.jobs import train_in_process

    run_dir = root / f"{technique}-seed{seed}"
    started = time.perf_counter()
    summary = train_in_process(
        [
            "env=chain",
            "agent=dbql",
            f"exploration={technique}",
            f"seed={seed}",
            f"train.episodes={episodes}",
            f"train.checkpoint_every_episodes={episodes}",
            *COMMON,
            *(GOEXPLORE if technique.startswith("goexplore") else []),
        ],
        run_dir,
    )
    seconds = time.perf_counter() - started
    episodes_df = pd.read_csv(run_dir / "episodes.csv")
    goals = episodes_df["goal"].to_numpy()
    first = int(episodes_df["episode"][goals.argmax()]) if goals.any() else None
    archive = summary.get("archive", {})
    return {
        "technique": technique,
        "seed": seed,
        "grp": final_grp(run_dir),
        "goal episodes": int(goals.sum()),
        "first goal": first if first is not None else "never",
        "archive size": archive.get("size", ""),
        "seconds": round(seconds, 1),
    }


def run(quick: bool = False) -> str:
    episodes = EPISODES[quick]
    with tempfile.TemporaryDirectory() as tmp:
        rows = [measure(t, s, episodes, Path(tmp)) for t in TECHNIQUES for s in SEEDS]
    df = pd.DataFrame(rows)
    lines = [
        "## Hard exploration: Go-Explore vs ε-greedy on the chain (issue 8)",
        "",
        f"`dbql run env=chain agent=dbql exploration=<t> seed=<s> train.episodes={episodes} "
        f"{' '.join(COMMON)}` (+ `{' '.join(GOEXPLORE)}` for Go-Explore): a 10-position combination "
        "lock with 4 actions (a wrong action ends the episode with a decoy reward of 1, the goal pays 100), "
        "one-hot observation, noise 0.05 (dbql_cli/envs/generators/chain.py). Exact GRP (horizon T = 100) "
        "of the final checkpoint's greedy policy (`dbql_cli.dsmc.exact`); the optimal GRP is ≈ 1.",
        "",
        "| technique | seed | exact GRP | goal episodes | first goal | archive size | seconds |",
        "|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        lines.append(
            f"| {r['technique']} | {r['seed']} | {r['grp']:.3f} | {r['goal episodes']} | {r['first goal']} "
            f"| {r['archive size']} | {r['seconds']} |"
        )
    lines += ["", "| technique | seeds with GRP ≥ 0.9 | claim |", "|---|---|---|"]
    for t in TECHNIQUES:
        hits = int((df[df.technique == t].grp >= THRESHOLD).sum())
        if t == "egreedy":
            ok = bool((df[df.technique == t].grp <= 0.1).all())
            claim = "near 0 on every seed" + (" ✓" if ok else " ✗")
        else:
            claim = "≥ 2 of 3" + (" ✓" if hits >= 2 else " ✗")
        lines.append(f"| {t} | {hits} / {len(SEEDS)} | {claim} |")
    return "\n".join(lines)


if __name__ == "__main__":
    print(run(quick="--quick" in sys.argv))
