"""rliable statistics over seeds (issue 11, item 3) on synthetic runs with known answers."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from report_fixtures import dsmc_rows, write_run
from rliable import metrics

from dbql_cli.report import analysis, load, seedstats
from dbql_cli.report.build import make_report

FAST = analysis.Params(bootstrap_reps=300)


def test_iqm_of_a_known_set_by_hand():
    # 8 runs: the middle 50 % are 3, 4, 5, 6 -> IQM 4.5 (the mean, 12.6, is pulled up by 80)
    scores = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 80.0])
    assert seedstats.iqm(scores[:, None]) == pytest.approx(4.5)
    # 3 runs: trim_mean cuts floor(0.25 * 3) = 0 per end -> the mean (the report says so)
    assert seedstats.iqm(np.array([[0.0], [0.5], [1.0]])) == pytest.approx(0.5)


def test_identical_scores_give_a_zero_width_interval():
    point, lo, hi = seedstats.stratified_bootstrap(seedstats.iqm, np.full((3, 1), 0.7), 500, 0)
    assert point == lo == hi == pytest.approx(0.7)


def test_bootstrap_interval_is_reproducible_and_stratified():
    scores = np.array([[0.0], [0.5], [1.0]])
    first = seedstats.stratified_bootstrap(seedstats.iqm, scores, 1000, seed=3)
    assert first == seedstats.stratified_bootstrap(seedstats.iqm, scores, 1000, seed=3)
    # Stratified: runs are resampled within each task, never across tasks.
    two = np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 10.0]])
    assert seedstats.stratified_bootstrap(seedstats.iqm, two, 200, 0) == (5.0, 5.0, 5.0)


def test_probability_of_improvement_known_values():
    x = np.array([[1.0], [1.0], [1.0]])
    y = np.array([[0.0], [0.0], [0.0]])
    assert seedstats.poi_bootstrap(x, y, 200, 0) == (1.0, 1.0, 1.0)
    assert seedstats.poi_bootstrap(y, y, 200, 0) == (0.5, 0.5, 0.5)
    mixed = np.array([[0.0], [1.0], [2.0]])
    point, lo, hi = seedstats.poi_bootstrap(mixed, np.array([[1.0], [1.0], [1.0]]), 500, 0)
    assert point == pytest.approx(0.5) and lo < 0.5 < hi
    # the batched bootstrap statistic equals rliable's on every resample
    rng = np.random.default_rng(0)
    a, b = rng.random((5, 4, 2)), rng.random((5, 3, 2))
    many = seedstats._poi_many(a, b)
    for r in range(5):
        assert many[r] == pytest.approx(metrics.probability_of_improvement(a[r], b[r]))


def test_profile_counts_runs_above_tau():
    y, lo, hi = seedstats.profile(np.array([0.2, 0.6, 1.0]), np.array([0.0, 0.5, 0.9, 1.0]), 100, 0)
    assert y.tolist() == pytest.approx([1.0, 2 / 3, 1 / 3, 0.0])
    assert np.all(lo <= y) and np.all(y <= hi)


def _runs(tmp_path):
    """Two configurations, 3 seeds, known final GRPs: dbql 1, 1, 1 and dqn 0.2, 0.5, 0.8."""
    ck = np.arange(100, 1001, 100)
    for agent, finals in (("dqn", (0.2, 0.5, 0.8)), ("dbql", (1.0, 1.0, 1.0))):
        for s, f in enumerate(finals, start=1):
            g = np.linspace(0.0, f, len(ck))
            rows = dsmc_rows(ck, g, 100 * g, optimal=(1.0, 100.0), random=(0.1, 10.0))
            write_run(tmp_path / f"{agent}{s}", np.zeros(1000), agent=agent, seed=s, dsmc=rows)


def test_seedstats_on_runs_with_known_iqm(tmp_path):
    _runs(tmp_path)
    a = analysis.analyse(load.load([tmp_path]), FAST)
    st = a.seedstats
    final = st.iqm[st.iqm["budget"] == "final"].set_index("agent")
    assert final.loc["dbql", "iqm"] == 1.0
    assert (final.loc["dbql", "iqm_low"], final.loc["dbql", "iqm_high"]) == (1.0, 1.0)
    assert final.loc["dqn", "iqm"] == pytest.approx(0.5)
    assert final.loc["dqn", "iqm_low"] < 0.5 < final.loc["dqn", "iqm_high"]
    assert final.loc["dqn", "iqm_low"] >= 0.2 - 1e-12 and final.loc["dqn", "iqm_high"] <= 0.8 + 1e-12
    # budget 50 % of 1,000 episodes: the checkpoint at 500, GRP = final * 4/9
    half = st.iqm[st.iqm["budget"].str.startswith("50%")].set_index("agent")
    assert half.loc["dbql", "iqm"] == pytest.approx(4 / 9)
    # legend order: dqn first, so P(dqn > dbql) = 0 with a zero-width interval
    poi = st.poi.iloc[0]
    assert (poi["x"], poi["y"]) == ("dqn · egreedy · n=1", "dbql · egreedy · n=1")
    assert (poi["p_x_better"], poi["p_low"], poi["p_high"]) == (0.0, 0.0, 0.0)
    overall = st.overall.set_index("variant")
    assert overall.loc["dqn · egreedy · n=1", "iqm_normalised"] == pytest.approx(0.5)


def test_report_has_rliable_tables_and_figures_in_html(tmp_path):
    _runs(tmp_path / "runs")
    # the seedstats figures only: the DSMC figures are not what this test reads
    res = make_report([tmp_path / "runs"], tmp_path / "out", params=FAST, kinds=("seedstats",))
    names = {t.name for t in res.tables}
    assert {"seedstats_iqm", "seedstats_overall", "seedstats_poi"} <= names
    stems = {f.stem for f in res.figures}
    assert {"iqm-gridworld", "profile-gridworld"} <= stems
    page = res.html.read_text()
    assert 'id="table-seedstats_iqm"' in page and 'id="profile-gridworld"' in page
    assert "1.000 [1.000, 1.000]" in page  # dbql's IQM and its zero-width interval
    assert "With 3 seeds these intervals are wide" in page
    # the definitions table states and justifies the display-only LOESS
    assert "frac = 0.25, it = 0" in page and "No number of the report is read from this line" in page
    md = (tmp_path / "out" / "tables" / "seedstats_poi.md").read_text()
    assert "0.000 [0.000, 0.000]" in md


def test_float_noise_of_exact_evaluation_is_a_tie(tmp_path):
    ck = np.arange(100, 501, 100)
    for agent, last in (("dqn", 1.0 - 1e-15), ("dbql", 1.0)):
        for s in (1, 2, 3):
            g = np.r_[np.zeros(4), last]
            write_run(
                tmp_path / f"{agent}{s}", np.zeros(500), agent=agent, seed=s, dsmc=dsmc_rows(ck, g, 100 * g)
            )
    poi = analysis.analyse(load.load([tmp_path]), FAST).seedstats.poi.iloc[0]
    assert (poi["p_x_better"], poi["p_low"], poi["p_high"]) == (0.5, 0.5, 0.5)


# -- independent oracles (issue 20 item 4) ------------------------------------------------


def _plain_iqm(values: np.ndarray) -> float:
    """The interquartile mean by hand: sort, drop the lowest and highest quarter (floor
    of n/4 values at each end, as rliable's trim_mean), average the rest."""
    flat = np.sort(np.asarray(values, dtype=float).reshape(-1))
    cut = len(flat) // 4
    return float(flat[cut : len(flat) - cut].mean())


def test_iqm_at_eight_or_more_runs_differs_from_the_mean_by_hand():
    # 8 runs × 2 tasks = 16 scores; floor(16/4) = 4 cut at each end leaves 3, 3, 3, 4, 4, 4,
    # 5, 5 -> 31/8, while the mean is 219/16 (pulled up by 80 and 90)
    scores = np.array(
        [[1.0, 2.0], [3.0, 4.0], [5.0, 6.0], [80.0, 1.0], [2.0, 3.0], [4.0, 5.0], [6.0, 90.0], [3.0, 4.0]]
    )
    flat = np.sort(scores.ravel())
    assert flat[4:12].tolist() == [3.0, 3.0, 3.0, 4.0, 4.0, 4.0, 5.0, 5.0]
    assert seedstats.iqm(scores) == pytest.approx(31 / 8) == pytest.approx(_plain_iqm(scores))
    assert abs(seedstats.iqm(scores) - scores.mean()) > 5
    # 9 runs: floor(9/4) = 2 cut at each end
    nine = np.array([[0.0], [0.0], [1.0], [2.0], [3.0], [4.0], [5.0], [100.0], [100.0]])
    assert seedstats.iqm(nine) == pytest.approx(3.0)


@pytest.mark.parametrize(("runs", "tasks"), [(8, 1), (10, 3)])
def test_stratified_bootstrap_equals_a_plain_loop_over_the_same_resamples(runs, tasks):
    """The vectorised bootstrap against a loop that resamples each task's runs one by one
    (the same generator draws: ``integers(0, runs, size=(reps, runs, tasks))``) and takes
    the hand IQM and NumPy's percentiles."""
    scores = np.random.default_rng(runs).gamma(2.0, size=(runs, tasks))  # skewed: IQM != mean
    reps, seed = 400, 11
    idx = np.random.default_rng(seed).integers(0, runs, size=(reps, runs, tasks))
    stats = []
    for r in range(reps):
        sample = np.empty((runs, tasks))
        for t in range(tasks):
            for i in range(runs):
                sample[i, t] = scores[idx[r, i, t], t]
        stats.append(_plain_iqm(sample))
    lo, hi = np.percentile(stats, [2.5, 97.5])
    point, got_lo, got_hi = seedstats.stratified_bootstrap(seedstats.iqm, scores, reps, seed)
    assert point == pytest.approx(_plain_iqm(scores)) and point != pytest.approx(scores.mean())
    assert (got_lo, got_hi) == (pytest.approx(lo), pytest.approx(hi))


def test_stratified_bootstrap_intervals_cover_a_known_iqm():
    """Coverage on synthetic data with a known parameter: 10 runs of N(μ, 1) (symmetric, so
    the population IQM is μ); the 95 % percentile interval should hold μ in most of 300
    independent experiments (a 50 % interval, or one around the wrong statistic, would not)."""
    rng = np.random.default_rng(5)
    mu, hits = 3.0, 0
    for k in range(300):
        _, lo, hi = seedstats.stratified_bootstrap(seedstats.iqm, rng.normal(mu, 1.0, size=(10, 1)), 300, k)
        hits += lo <= mu <= hi
    assert 0.85 <= hits / 300 <= 0.99


def test_probability_of_improvement_by_a_hand_count():
    # x = 0, 1, 2, 3 against y = 1, 1, 2: of the 12 pairs x beats y in 5 (2>1, 2>1, 3>1,
    # 3>1, 3>2) and ties in 3 (1=1, 1=1, 2=2): P = (5 + 3/2) / 12
    x, y = np.array([0.0, 1.0, 2.0, 3.0]), np.array([1.0, 1.0, 2.0])
    point, lo, hi = seedstats.poi_bootstrap(x, y, 300, 0)
    assert point == pytest.approx(6.5 / 12) and lo <= point <= hi
    assert seedstats.poi_bootstrap(y, x, 300, 0)[0] == pytest.approx(1 - 6.5 / 12)
    # two tasks: the mean of the per-task counts
    x2, y2 = np.c_[x, [5.0, 5.0, 5.0, 5.0]], np.c_[y, [6.0, 6.0, 6.0]]
    assert seedstats.poi_bootstrap(x2, y2, 100, 0)[0] == pytest.approx((6.5 / 12 + 0.0) / 2)


def test_the_report_shows_the_iqm_of_eight_seeds_not_their_mean(tmp_path):
    ck = np.arange(100, 1001, 100)
    finals = (0.0, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 1.0)  # IQM 0.35 (0.2 .. 0.5), mean 0.3875
    for s, f in enumerate(finals, start=1):
        g = np.linspace(0.0, f, len(ck))
        rows = dsmc_rows(ck, g, 100 * g, optimal=(1.0, 100.0), random=(0.1, 10.0))
        write_run(tmp_path / "runs" / f"dqn{s}", np.zeros(1000), agent="dqn", seed=s, dsmc=rows)
    # no figures: the table and the page's copy of it are what this test reads
    res = make_report([tmp_path / "runs"], tmp_path / "out", params=FAST, kinds=())
    iqm = pd.read_csv(tmp_path / "out" / "tables" / "seedstats_iqm.csv")
    final = iqm[iqm["budget"] == "final"].iloc[0]
    assert final["iqm"] == pytest.approx(0.35) and final["iqm"] != pytest.approx(np.mean(finals))
    assert final["iqm_low"] < 0.35 < final["iqm_high"]
    assert "0.350 [" in res.html.read_text()
