"""rliable statistics over seeds (issue 11, item 3) on synthetic runs with known answers."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.stats
from report_fixtures import dsmc_rows, write_run
from rliable import metrics

from dbql_cli.report import analysis, load, seedstats
from dbql_cli.report.build import make_report

FAST = analysis.Params(bootstrap_reps=300)


def test_iqm_of_a_known_set_by_hand():
    # 8 runs: the middle 50 % are 3, 4, 5, 6 -> IQM 4.5 (the mean, 12.6, is pulled up by 80)
    scores = np.array([1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 80.0])
    assert seedstats.iqm(scores[:, None]) == pytest.approx(4.5)
    assert seedstats.iqm(scores[:, None]) == pytest.approx(metrics.aggregate_iqm(scores[:, None]))
    # 3 runs: trim_mean cuts floor(0.25 * 3) = 0 per end -> the mean (the report says so)
    assert seedstats.iqm(np.array([[0.0], [0.5], [1.0]])) == pytest.approx(0.5)


def test_identical_scores_give_a_zero_width_interval():
    point, lo, hi = seedstats.stratified_bootstrap(seedstats.iqm, np.full((3, 1), 0.7), 500, 0)
    assert point == lo == hi == pytest.approx(0.7)


def test_bootstrap_interval_is_reproducible_and_matches_a_hand_computation():
    scores = np.array([[0.0], [0.5], [1.0]])
    first = seedstats.stratified_bootstrap(seedstats.iqm, scores, 1000, seed=3)
    assert first == seedstats.stratified_bootstrap(seedstats.iqm, scores, 1000, seed=3)
    # By hand: the bootstrap distribution of a mean of 3 draws from {0, .5, 1} puts 1/27 on
    # each end (0 and 1), so the 2.5 % / 97.5 % percentiles are 0 and 1 up to resampling noise
    # ... and the next values are 1/6 and 5/6 (probability 3/27 each).
    _, lo, hi = first
    assert lo in (0.0, pytest.approx(1 / 6)) and hi in (1.0, pytest.approx(5 / 6))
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
    res = make_report([tmp_path / "runs"], tmp_path / "out", params=FAST, kinds=("dsmc", "seedstats"))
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
    assert scipy.stats.trim_mean([0.2, 0.5, 0.8], 0.25) == pytest.approx(0.5)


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
