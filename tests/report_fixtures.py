"""Synthetic run directories for the report tests and bench (docs/run-directory.md).

``write_run`` writes one run with known returns: config.yaml, episodes.csv, summary.json,
and optionally dsmc.csv and timers.json. ``write_multirun`` lays runs out like a Hydra
multirun sweep (``<sweep>/multirun.yaml``, ``<sweep>/<job>/.hydra/``). ``synthetic_sweep``
makes a whole experiment with learning curves that get faster with n;
``synthetic_report`` is such a sweep with its full report, made once per session for the
report tests.
"""

from __future__ import annotations

import dataclasses
import json
import math
import subprocess
import sys
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import yaml

REPO = Path(__file__).resolve().parents[1]

EPISODE_COLUMNS = [
    "episode",
    "global_step",
    "return",
    "length",
    "goal",
    "terminated",
    "truncated",
    "epsilon",
    "intrinsic_reward",
    "wall_time",
]
DSMC_COLUMNS = [
    "checkpoint",
    "episode",
    "global_step",
    "wall_time",
    "method",
    "horizon",
    "grp",
    "grp_low",
    "grp_high",
    "return",
    "return_low",
    "return_high",
    "n_runs",
    "cut_off",
    "seconds",
    "eps",
    "delta",
]


def config(
    env: str = "gridworld",
    agent: str = "dbql",
    exploration: str = "egreedy",
    n: int = 1,
    seed: int = 1,
    episodes: int = 1000,
    checkpoint_every: int = 100,
    horizon: int = 100,
    extra: dict[str, Any] | None = None,
) -> dict[str, Any]:
    """A resolved config as `dbql run` writes it (the keys the report reads, and some more)."""
    cfg: dict[str, Any] = {
        "env": {"name": env, "generator": env, "max_steps": 100, "goal_reward": 100.0, "bad_reward": -20.0},
        "agent": {"name": agent, "gamma": 0.99, "lr": 0.005, "tau": 0.005},
        "exploration": {"name": exploration, "eps_start": 1.0, "eps_end": 0.1, "eps_decay": 0.999},
        "n": n,
        "seed": seed,
        "train": {"episodes": episodes, "checkpoint_every_episodes": checkpoint_every},
        "dsmc": {"horizon": horizon, "eps": 0.01, "delta": 0.05},
    }
    for key, value in (extra or {}).items():
        node = cfg
        *parents, leaf = key.split(".")
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    return cfg


def dsmc_rows(
    episodes: Sequence[int],
    grp: Sequence[float],
    ret: Sequence[float],
    *,
    wall_times: Sequence[float] | None = None,
    method: str = "exact",
    horizon: int | str = 100,
    half_width: tuple[float, float] = (0.0, 0.0),
    optimal: tuple[float, float] | None = None,
    random: tuple[float, float] | None = None,
) -> list[dict[str, Any]]:
    """dsmc.csv rows: one per checkpoint, and the ``optimal`` and ``random`` references once
    (as `dbql dsmc` writes them: no checkpoint, episode or wall time)."""
    rows = []
    wall_times = wall_times if wall_times is not None else [float(e) * 0.01 for e in episodes]
    hg, hr = half_width
    for reference, ref in (("optimal", optimal), ("random", random)):
        if ref is None:
            continue
        og, orr = ref
        rows.append(
            {
                **dict.fromkeys(["checkpoint", "episode", "global_step", "wall_time", "eps", "delta"], ""),
                "method": reference,
                "horizon": horizon,
                "grp": og,
                "grp_low": og,
                "grp_high": og,
                "return": orr,
                "return_low": orr,
                "return_high": orr,
                "n_runs": 0,
                "cut_off": 0,
                "seconds": 0.001,
            }
        )
    for e, g, r, t in zip(episodes, grp, ret, wall_times, strict=True):
        rows.append(
            {
                "checkpoint": f"ckpt_{int(e):07d}.pt",
                "episode": int(e),
                "global_step": int(e) * 10,
                "wall_time": float(t),
                "horizon": horizon,
                "seconds": 0.01,
                "eps": 0.01 if method == "smc" else "",
                "delta": 0.05 if method == "smc" else "",
                "method": method,
                "grp": g,
                "grp_low": max(0.0, g - hg),
                "grp_high": min(1.0, g + hg),
                "return": r,
                "return_low": r - hr,
                "return_high": r + hr,
                "n_runs": 18445 if method == "smc" else 0,
                "cut_off": 0,
            }
        )
    return rows


def default_timers(n: int = 1, agent: str = "dbql") -> dict[str, Any]:
    scale = float(n)
    means = {
        "episode": 0.004 * scale,
        "acting": 0.001,
        "learning_step": 0.002 * scale,
        "target": 0.0015 * scale,
        "backprop": 0.0003,
        "soft_update": 0.0001,
    }
    if agent == "dbql_m":
        means["matrix_build"] = 0.0005 * scale
    return {
        "means": means,
        "totals": {k: v * 1000 for k, v in means.items()},
        "counts": {k: 1000 for k in means},
        "cache": {"hits": 900, "misses": 100, "hit_rate": 0.9},
    }


def write_run(
    run_dir: Path,
    returns: Sequence[float],
    *,
    env: str = "gridworld",
    agent: str = "dbql",
    exploration: str = "egreedy",
    n: int = 1,
    seed: int = 1,
    wall_times: Sequence[float] | None = None,
    dsmc: Iterable[dict[str, Any]] | None = None,
    timers: dict[str, Any] | None = None,
    status: str | None = "complete",
    extra_config: dict[str, Any] | None = None,
    episodes_csv: bool = True,
    implementation: dict[str, str] | None = None,
) -> Path:
    """One run directory with the given training returns (episode i has ``returns[i-1]``)."""
    run_dir = Path(run_dir)
    run_dir.mkdir(parents=True, exist_ok=True)
    r = np.asarray(returns, dtype=float)
    k = len(r)
    cfg = config(env, agent, exploration, n, seed, episodes=k, extra=extra_config)
    (run_dir / "config.yaml").write_text(yaml.safe_dump(cfg, sort_keys=False))
    wall = np.asarray(wall_times, float) if wall_times is not None else 0.01 * np.arange(1, k + 1)
    if episodes_csv:
        lengths = np.full(k, 10)
        frame = pd.DataFrame(
            {
                "episode": np.arange(1, k + 1),
                "global_step": np.cumsum(lengths),
                "return": r,
                "length": lengths,
                "goal": (r > 0).astype(int),
                "terminated": 1,
                "truncated": 0,
                "epsilon": 0.999 ** np.arange(1, k + 1),
                "intrinsic_reward": 0.0,
                "wall_time": wall,
            },
            columns=EPISODE_COLUMNS,
        )
        frame.to_csv(run_dir / "episodes.csv", index=False)
    if status is not None:
        summary = {
            "status": status,
            "episodes": k,
            "global_step": int(10 * k),
            "wall_time": float(wall[-1]) if k else 0.0,
            "objective": "goal",
            "sma100_return": float(np.mean(r[-100:])) if k else math.nan,
            "final_epsilon": 0.1,
        }
        if implementation is not None:
            summary["implementation"] = implementation
        (run_dir / "summary.json").write_text(json.dumps(summary))
    if dsmc is not None:
        pd.DataFrame(list(dsmc), columns=DSMC_COLUMNS).to_csv(run_dir / "dsmc.csv", index=False)
    if timers is not None:
        (run_dir / "timers.json").write_text(json.dumps(timers))
    return run_dir


def write_multirun(sweep: Path, jobs: Sequence[dict[str, Any]]) -> list[Path]:
    """A Hydra multirun layout; each job dict holds ``write_run`` keyword arguments."""
    sweep = Path(sweep)
    sweep.mkdir(parents=True, exist_ok=True)
    (sweep / "multirun.yaml").write_text("hydra:\n  mode: MULTIRUN\n")
    dirs = []
    for i, job in enumerate(jobs):
        d = sweep / str(i)
        (d / ".hydra").mkdir(parents=True, exist_ok=True)
        (d / ".hydra" / "config.yaml").write_text("# hydra's copy\n")
        dirs.append(write_run(d, **job))
    return dirs


def learning_curve(episodes: int, midpoint: float, width: float, rng: np.random.Generator) -> np.ndarray:
    """Returns in {-20, 0, 100} whose goal rate rises like a logistic around ``midpoint``."""
    t = np.arange(1, episodes + 1)
    p_goal = 1.0 / (1.0 + np.exp(-(t - midpoint) / width))
    u = rng.random(episodes)
    out = np.where(u < p_goal, 100.0, np.where(u < p_goal + 0.5 * (1 - p_goal), -20.0, 0.0))
    return out


def synthetic_sweep(
    root: Path,
    *,
    envs: Sequence[str] = ("racetrack",),
    agents: Sequence[str] = ("dbql_dp", "dbql_m"),
    ns: Sequence[int] = (1, 2, 3),
    seeds: Sequence[int] = (1, 2, 3),
    episodes: int = 2000,
    checkpoint_every: int = 100,
    optimal: tuple[float, float] = (0.9, 88.0),
    seed: int = 0,
) -> list[Path]:
    """A multirun sweep in which larger n learns faster (per episode) but costs more time."""
    rng = np.random.default_rng(seed)
    jobs = []
    for env in envs:
        for agent in agents:
            for n in ns:
                for s in seeds:
                    mid = episodes * (0.5 - 0.08 * (n - 1))
                    r = learning_curve(episodes, mid, episodes / 15, rng)
                    wall = np.cumsum(np.full(episodes, 0.004 * n)) + rng.random(episodes) * 1e-4
                    wall = np.maximum.accumulate(wall)
                    ck = np.arange(checkpoint_every, episodes + 1, checkpoint_every)
                    g = optimal[0] / (1 + np.exp(-(ck - mid) / (episodes / 15)))
                    g = np.clip(g + rng.normal(0, 0.02, len(ck)), 0, optimal[0])
                    ret = -20 + 120 * g * optimal[1] / (100 * optimal[0]) * 0.96
                    rows = dsmc_rows(ck, g, ret, wall_times=wall[ck - 1], optimal=optimal)
                    jobs.append(
                        dict(
                            returns=r,
                            env=env,
                            agent=agent,
                            n=n,
                            seed=s,
                            wall_times=wall,
                            dsmc=rows,
                            timers=default_timers(n, agent),
                        )
                    )
    return write_multirun(Path(root), jobs)


@dataclasses.dataclass(frozen=True)
class SyntheticReport:
    sweep: Path  # a multirun: dbql_dp and dbql_m, n = 1, 2, 2 seeds, 600 episodes, a broken job
    report: Path  # its `dbql report` with every figure kind
    torch_imported: bool  # whether that `dbql report` process imported torch


def _make_synthetic_report(root: Path) -> None:
    sweep = root / "multirun" / "2026-12-14" / "10-00-00"
    synthetic_sweep(sweep, agents=("dbql_dp", "dbql_m"), ns=(1, 2), seeds=(1, 2), episodes=600)
    (sweep / "99" / ".hydra").mkdir(parents=True)  # a broken job: listed, not fatal
    code = (
        "import sys; from dbql_cli.cli import main; code = main(sys.argv[1:]); "
        "print('torch' in sys.modules); sys.exit(code)"
    )
    cmd = [sys.executable, "-c", code, "report", str(sweep), "-q"]
    res = subprocess.run(cmd, capture_output=True, text=True, cwd=REPO)
    assert res.returncode == 0, res.stdout + res.stderr
    torch = res.stdout.strip().splitlines()[-1]
    assert torch in ("True", "False"), res.stdout
    (root / "torch_imported.json").write_text(json.dumps(torch == "True"))


def synthetic_report() -> SyntheticReport:
    """The synthetic sweep and its report, made once per test session by whichever process
    asks first (session_cache.built_once: test_report_cli's and test_report_html's fixtures
    share it, on any xdist worker; they only read it). `dbql report` runs in a fresh
    interpreter (the cli's main()) that says whether it imported torch, and whose figures
    are drawn by forked workers even when the test process has loaded torch."""
    import session_cache

    root = session_cache.built_once("synthetic-report", _make_synthetic_report)
    sweep = root / "multirun" / "2026-12-14" / "10-00-00"
    return SyntheticReport(sweep, sweep / "report", json.loads((root / "torch_imported.json").read_text()))
