"""Real runs → `dbql dsmc` → `dbql report`: every figure, table and page is there, and the
learning, DSMC and improvement tables agree with a reading of the raw rows (dsmc.csv,
episodes.csv) in plain pandas (issue 11).

dqn and dbql, and dbql_dp n = 1, 2, × 3 seeds on gridworld, 100 episodes, a checkpoint
every 25 episodes; exact and statistical DSMC. (Both commands exist: a missing one fails these tests, it does not skip them.)
"""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import session_cache
from PIL import Image

from dbql_cli.cli import main
from dbql_cli.jobs import train_in_process
from dbql_cli.nn.kernels import kernel_cpu

# make test's --dist loadgroup: these tests run on the worker that builds what they read (built_once)
pytestmark = pytest.mark.xdist_group("report-e2e")

#: (agent, n) of the runs, 3 seeds each.
CONFIGS = [("dqn", 1), ("dbql", 1), ("dbql_dp", 1), ("dbql_dp", 2)]


def _train_evaluate_and_report(root: Path) -> None:
    common = ["env=gridworld", "train.episodes=100", "train.checkpoint_every_episodes=25"]
    for agent, n in CONFIGS:
        for seed in (1, 2, 3):
            run = root / "runs" / f"{agent}-n{n}-seed{seed}"
            train_in_process([f"agent={agent}", f"n={n}", f"seed={seed}", *common], run)
    out = io.StringIO()
    # -j 1: in a process that has loaded torch, dsmc's workers would be spawned (seconds each)
    dsmc = ["dsmc", str(root / "runs"), "--no-progress", "--eps-grp", "0.05", "--eps-return", "5"]
    assert main([*dsmc, "-j", "1"]) == 0
    with contextlib.redirect_stdout(out):
        # --no-pdf: the synthetic report of test_report_cli.py checks the PDFs (a third of the time)
        assert main(["report", str(root / "runs"), "--no-pdf"]) == 0
    assert "12 runs, 0 skipped" in out.getvalue()


@pytest.fixture(scope="module")
def root() -> Path:
    """The 12 runs trained by jobs.train_in_process (what each job of `dbql run -m` does,
    without Hydra composing every job three times; the multirun itself and its report are
    tested by test_experiments.py), then `dbql dsmc` and `dbql report`, all in this process
    (the `dbql` process itself is tested by test_cli_exit.py, test_launchers.py and the
    SIGKILL tests of test_experiments.py). Made once per session (session_cache.built_once:
    this module's tests may run on both xdist workers; they only read these files)."""
    return session_cache.built_once("report-e2e", _train_evaluate_and_report)


@pytest.fixture(scope="module")
def report(root) -> Path:
    return root / "runs" / "report"


def test_every_figure_exists_and_is_a_valid_image(report):
    pngs = sorted((report / "figures").glob("*.png"))
    # training x2 axes, DSMC return and GRP x2 axes, dbql_dp by n (3 measures x 2 axes),
    # rliable IQM and performance profile, timers
    assert [p.stem for p in pngs] == sorted(
        [f"training-gridworld-{x}" for x in ("episodes", "time")]
        + [f"dsmc-{m}-gridworld-{x}" for m in ("return", "grp") for x in ("episodes", "time")]
        + [
            f"nstep-gridworld-dbql_dp-egreedy-{m}-{x}"
            for m in ("train", "return", "grp")
            for x in ("episodes", "time")
        ]
        + ["iqm-gridworld", "profile-gridworld", "timers-gridworld", "diagnostics-gridworld"]
    )
    for png in pngs:
        with Image.open(png) as im:
            im.verify()
    assert not list((report / "figures").glob("*.pdf"))  # --no-pdf


def test_episodes_csv_holds_the_learning_diagnostics(root):
    """The columns the diagnostics figure plots (report/order.py) are the ones training writes;
    dbql's buffer holds a state per decision, and an episode with a learning step has them all."""
    from dbql_cli.agents.base import DIAGNOSTICS
    from dbql_cli.report.order import DIAGNOSTIC_PANELS

    assert tuple(DIAGNOSTIC_PANELS) == DIAGNOSTICS
    f = pd.read_csv(root / "runs" / "dbql-n1-seed1" / "episodes.csv")
    assert list(f.columns[-len(DIAGNOSTICS) :]) == list(DIAGNOSTICS)
    assert (f["buffer_fill"] == f["global_step"]).all()
    learned = f["loss"].notna()
    assert learned.sum() > 50 and f.loc[learned, list(DIAGNOSTICS)].notna().all().all()
    assert (f.loc[learned, "target_intrinsic"] == 0).all() and (f.loc[learned, "grad_norm"] > 0).all()


def test_tables_parse_and_hold_every_configuration(report):
    t = report / "tables"
    learning = pd.read_csv(t / "learning.csv")
    assert sorted(learning["agent"]) == ["dbql", "dbql_dp", "dbql_dp", "dqn"] and set(learning["seeds"]) == {
        3
    }
    dsmc = pd.read_csv(t / "dsmc.csv")
    assert set(dsmc["horizon"].astype(str)) == {"100"}  # the run's step limit T, shown with every number
    assert (dsmc["method"] == "exact").all() and (dsmc["checkpoints"] == 4).all()
    assert (dsmc["optimal_grp"] > 0).all() and (dsmc["random_grp"] >= 0).all()
    assert ((dsmc["final_grp"] >= 0) & (dsmc["final_grp"] <= 1)).all()
    runs = pd.read_csv(t / "runs.csv")
    assert len(runs) == 12 and (runs["dsmc_checkpoints"] == 4).all()
    assert (runs["cpu"] == kernel_cpu()).all()  # summary.json's, per run
    for name in ("learning", "dsmc", "timers"):
        md = (t / f"{name}.md").read_text()
        rows = [ln for ln in md.splitlines() if ln.startswith("|")]
        assert len(rows) == 2 + 4 and len({ln.count("|") for ln in rows}) == 1
        tex = (t / f"{name}.tex").read_text()
        assert "\\begin{tabular}" in tex and tex.count("\\\\") == 1 + 4


def test_report_html_references_everything(report):
    page = (report / "report.html").read_text()
    for png in (report / "figures").glob("*.png"):
        assert f'data-file="figures/{png.name}"' in page and f'href="figures/{png.name}"' in page
    assert ".pdf" not in page and ".pdf" not in (report / "report.md").read_text()  # --no-pdf
    assert "--no-pdf" in page  # the command that reproduces the report
    assert len(re.findall(r'<img src="data:image/png;base64,', page)) == 16
    for table in (report / "tables").iterdir():
        assert f"tables/{table.name}" in page
    assert "H = 100 decisions" in page and "dbql report " in page
    assert "uniform random policy within H" in page


# ---------------------------------------------------------------------------- by hand (issue 11)


def _by_hand(root: Path) -> dict[tuple[str, int], dict[str, pd.DataFrame]]:
    """Per (agent, n): every seed's episodes.csv and dsmc.csv, read with plain pandas."""
    import yaml

    out: dict[tuple[str, int], dict[str, list]] = {}
    for cfg in sorted(root.glob("runs/*/config.yaml")):
        run = cfg.parent
        c = yaml.safe_load((run / "config.yaml").read_text())
        key = (c["agent"]["name"], int(c["n"]))
        entry = out.setdefault(key, {"episodes": [], "dsmc": []})
        entry["episodes"].append(pd.read_csv(run / "episodes.csv").assign(seed=c["seed"]))
        entry["dsmc"].append(pd.read_csv(run / "dsmc.csv", dtype={"horizon": str}).assign(seed=c["seed"]))
    return {k: {n: pd.concat(v) for n, v in e.items()} for k, e in out.items()}


def _final_stretch_above(x, y, floor, tail=0.10) -> bool:
    above = y > floor
    if not above[-1]:
        return False
    start = len(y) - int(np.argmin(above[::-1])) if not above.all() else 0
    return x[-1] == x[0] or (x[-1] - x[start]) >= tail * (x[-1] - x[0])


def test_learning_and_dsmc_tables_agree_with_a_reading_of_the_raw_rows(root, report):
    hand = _by_hand(root)
    learning = pd.read_csv(report / "tables" / "learning.csv").set_index(["agent", "n"])
    dsmc_t = pd.read_csv(report / "tables" / "dsmc.csv").set_index(["agent", "n"])
    any_ds = next(iter(hand.values()))["dsmc"]
    ref = any_ds[any_ds["horizon"] == "100"].set_index("method")
    optimal, random_grp = float(ref.loc["optimal", "grp"].iloc[0]), float(ref.loc["random", "grp"].iloc[0])
    threshold = 0.9 * optimal
    for key, e in hand.items():
        ds = e["dsmc"]
        ds = ds[(ds["method"] == "exact") & (ds["horizon"] == "100")]
        by_ck = ds.groupby("episode")["grp"]
        mean, lowest = by_ck.mean(), by_ck.min()
        x, y = mean.index.to_numpy(float), mean.to_numpy(float)
        row, drow = learning.loc[key], dsmc_t.loc[key]
        assert drow["final_grp"] == pytest.approx(y[-1]) and drow["best_grp"] == pytest.approx(y.max())
        assert drow["random_grp"] == pytest.approx(random_grp)
        assert bool(drow["final_grp_better_than_random"]) == (y[-1] > random_grp + 0.01)
        assert bool(row["dsmc_grp_learned"]) == _final_stretch_above(x, y, 0.0)
        assert bool(row["dsmc_grp_better_than_random"]) == _final_stretch_above(x, y, random_grp + 0.01)
        reached = x[y >= threshold]
        want = reached[0] if len(reached) else np.nan
        assert row["dsmc_grp_episodes_to_threshold"] == pytest.approx(want, nan_ok=True)
        all_seeds = x[lowest.to_numpy(float) >= threshold]
        want = all_seeds[0] if len(all_seeds) else np.nan
        assert row["dsmc_grp_episodes_to_threshold_all_seeds"] == pytest.approx(want, nan_ok=True)
        last5 = (
            ds.sort_values("episode").groupby("seed")["grp"].apply(lambda g: (g.tail(5) >= threshold).mean())
        )
        assert row["dsmc_grp_stable_share"] == pytest.approx(last5.mean())
        # training: the SMA over the last 100 returns, mean over seeds
        ep = e["episodes"]
        sma = ep.groupby("seed")["return"].transform(lambda r: r.rolling(100, min_periods=1).mean())
        per_episode = sma.groupby(ep["episode"]).mean()
        assert row["final_sma"] == pytest.approx(per_episode.iloc[-1])
        assert row["best_sma"] == pytest.approx(per_episode[per_episode.index >= 100].max())
        assert bool(row["learned"]) == _final_stretch_above(
            per_episode.index.to_numpy(float), per_episode.to_numpy(float), 0.0
        )


def test_improvement_table_agrees_with_a_reading_of_the_raw_rows(root, report):
    hand = _by_hand(root)
    imp = pd.read_csv(report / "tables" / "improvement_detail.csv")
    row = imp[(imp["measure"] == "dsmc_grp") & (imp["timescale"] == "episodes")].iloc[0]
    assert row["curve"] == "seed means of the checkpoints"

    def means(n):
        ds = hand[("dbql_dp", n)]["dsmc"]
        return ds[(ds["method"] == "exact") & (ds["horizon"] == "100")].groupby("episode")["grp"].mean()

    diff = (means(2) - means(1)).to_numpy(float)
    state = np.where(diff > 0.01, "better", np.where(diff < -0.01, "worse", "equal"))
    assert row["at_end"] == state[-1]
    if (state == "better").all():
        assert row["verdict"] == "strict"
    if not (state == "better").any():
        assert row["verdict"] == "none" and row["better_share"] == 0.0
    if (state == "worse").any() and (state == "better").any():
        assert row["verdict"] in ("partial", "none")
