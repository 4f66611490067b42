"""learned?, thresholds and strict/partial/none improvement (dbql_cli.report.analysis)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from report_fixtures import dsmc_rows, write_run

from dbql_cli.report import analysis, load, tables
from dbql_cli.report.analysis import compare, first_reach, is_learned, learned_from


def step(episodes: int, at: int, before: float = -20.0, after: float = 100.0) -> np.ndarray:
    """Deterministic returns: ``before`` up to episode ``at``, ``after`` from then on."""
    r = np.full(episodes, before)
    r[at:] = after
    return r


# ---------------------------------------------------------------------------- learned?


def test_learned_from_is_the_start_of_the_final_stretch_above_zero():
    x = np.arange(1, 11, dtype=float)
    y = np.array([-1, 2, -3, 1, 2, 3, 4, 5, 6, 7], dtype=float)
    assert learned_from(x, y) == 4.0
    assert is_learned(x, y)
    assert learned_from(x, -y) is None
    assert not is_learned(x, -y)


def test_zero_is_not_above_zero():
    x = np.arange(5, dtype=float)
    assert learned_from(x, np.zeros(5)) is None


def test_one_lucky_last_point_is_not_learning():
    x = np.arange(1, 101, dtype=float)
    y = np.full(100, -5.0)
    y[-3:] = 1.0  # above 0 on the last 3 % only
    assert learned_from(x, y) == 98.0
    assert not is_learned(x, y)  # needs the last 10 %
    y[-11:] = 1.0
    assert is_learned(x, y)


def test_single_point_curves():
    assert is_learned(np.array([500.0]), np.array([0.3]))
    assert not is_learned(np.array([500.0]), np.array([-0.3]))
    assert not is_learned(np.array([]), np.array([]))


def test_first_reach():
    x = np.arange(1, 6, dtype=float)
    assert first_reach(x, np.array([0, 5, 10, 5, 20.0]), 10) == 3.0
    assert first_reach(x, np.zeros(5), 1) is None


# ---------------------------------------------------------------------------- strict / partial / none


def _curve(f, lo=0.0, hi=100.0, k=201):
    x = np.linspace(lo, hi, k)
    return x, f(x)


def test_strictly_higher_until_the_curves_converge_is_strict():
    b = _curve(lambda x: np.minimum(x, 60.0))  # n = 1 reaches 60 at x = 60
    a = _curve(lambda x: np.minimum(2 * x, 60.0))  # n = 2 at x = 30, then equal
    c = compare(a, b, tie=1.0)
    assert c.verdict == "strict"
    assert c.at_end == "equal"
    assert c.converged_at == pytest.approx(59.0, abs=0.1)  # |60 - x| within the tie of 1
    assert c.worse == 0.0


def test_higher_everywhere_without_converging_is_strict():
    b = _curve(lambda x: x / 2)
    a = _curve(lambda x: x / 2 + 5)
    c = compare(a, b, tie=1.0)
    assert (c.verdict, c.at_end, c.converged_at) == ("strict", "better", None)
    assert c.better == 1.0


def test_leading_equality_before_anyone_learns_does_not_break_strict():
    b = _curve(lambda x: np.clip(x - 50, 0, 30))
    a = _curve(lambda x: np.clip(2 * (x - 40), 0, 30))  # equal (0) up to x = 40
    assert compare(a, b, tie=1.0).verdict == "strict"


def test_better_early_worse_later_is_partial():
    # thesis Fig. 6.1(b): improved on the first part of training, not in total
    b = _curve(lambda x: x)
    a = _curve(lambda x: np.minimum(2 * x, 60.0))
    c = compare(a, b, tie=1.0)
    assert c.verdict == "partial"
    assert c.at_end == "worse"
    assert c.better > 0.3 and c.worse > 0.3


def test_better_only_on_a_tiny_section_is_none():
    b = _curve(lambda x: np.zeros_like(x), k=1001)
    a = _curve(lambda x: np.where((x > 50) & (x < 52), 10.0, -5.0), k=1001)  # 2 % of the range
    assert compare(a, b, tie=1.0).verdict == "none"


def test_worse_or_equal_everywhere_is_none():
    b = _curve(lambda x: x)
    assert compare(_curve(lambda x: x - 10), b, tie=1.0).verdict == "none"
    c = compare(_curve(lambda x: x + 0.5), b, tie=1.0)  # within the tie tolerance
    assert (c.verdict, c.at_end) == ("none", "equal")


def test_a_short_blip_does_not_decide():
    b = _curve(lambda x: np.zeros_like(x), k=1001)
    a = _curve(lambda x: np.where(x < 0.5, -10.0, 10.0), k=1001)  # worse on 0.5 % only
    assert compare(a, b, tie=1.0).verdict == "strict"
    gap = _curve(lambda x: np.where(np.abs(x - 50) < 0.4, 0.0, 10.0), k=1001)  # equal on 0.8 %
    assert compare(gap, b, tie=1.0).verdict == "strict"


def test_noise_band_makes_small_differences_equal():
    b = _curve(lambda x: np.zeros_like(x))
    a = _curve(lambda x: np.full_like(x, 3.0))
    assert compare(a, b, tie=1.0).verdict == "strict"
    se = np.full(201, 2.0)  # 2 SE of the difference = 2 * sqrt(8) = 5.7 > 3
    assert compare(a, b, tie=1.0, se_a=se, se_b=se).verdict == "none"


def test_compare_on_different_ranges_uses_the_common_range():
    b = _curve(lambda x: np.zeros_like(x), 0, 100)
    a = _curve(lambda x: np.full_like(x, 5.0), 0, 40)  # a timeout run that got less far
    c = compare(a, b, tie=1.0)
    assert (c.x_from, c.x_to, c.verdict) == (0.0, 40.0, "strict")


def test_compare_single_point_and_missing_curves():
    one = (np.array([500.0]), np.array([0.5]))
    other = (np.array([500.0]), np.array([0.2]))
    assert compare(one, other, tie=0.01).verdict == "strict"
    assert compare(other, one, tie=0.01).verdict == "none"
    assert compare((np.array([]), np.array([])), one, tie=0.01).verdict == "n/a"
    assert compare(
        (np.array([1.0, 2.0]), np.array([0, 0.0])), (np.array([5.0]), np.array([0.0])), 0.01
    ).verdict == ("n/a")


# ---------------------------------------------------------------------------- on run directories


def test_learned_classification_and_threshold_on_known_returns(tmp_path):
    write_run(tmp_path / "a", step(1000, 500), seed=1)  # learns at episode 501
    write_run(tmp_path / "b", step(1000, 500), seed=2)
    write_run(tmp_path / "c", np.full(1000, -20.0), agent="dqn", seed=1)  # never
    a = analysis.analyse(load.load([tmp_path]))
    lt = a.learning.set_index("agent")
    # SMA of 100 > 0 once more than 2000/120 = 16.7 of the last 100 returns are 100: episode 517
    assert lt.loc["dbql", "learned_from_episode"] == 517
    assert bool(lt.loc["dbql", "learned"]) and lt.loc["dbql", "seeds_learned"] == 2
    assert not bool(lt.loc["dqn", "learned"]) and pd.isna(lt.loc["dqn", "learned_from_episode"])
    # threshold: 90 % of the best seed-mean SMA on the env (100) = 90, reached when 92 of the
    # last 100 returns are 100: episode 592; wall time 0.01 s per episode
    assert a.train_threshold["gridworld"] == pytest.approx(90.0)
    assert lt.loc["dbql", "episodes_to_threshold"] == 592
    assert lt.loc["dbql", "seconds_to_threshold"] == pytest.approx(5.92, abs=0.03)
    assert pd.isna(lt.loc["dqn", "episodes_to_threshold"])


def test_a_lucky_first_episode_is_not_the_best_sma_nor_reaching_the_threshold(tmp_path):
    # Episode 1 reaches the goal (SMA 100 over one return); then nothing until episode 501.
    returns = step(1000, 500)
    returns[0] = 100.0
    write_run(tmp_path / "a", returns)
    a = analysis.analyse(load.load([tmp_path]))
    lt = a.learning.set_index("agent")
    assert a.train_threshold["gridworld"] == pytest.approx(90.0)  # from the settled curve
    assert lt.loc["dbql", "best_sma"] == pytest.approx(100.0)
    assert lt.loc["dbql", "episodes_to_threshold"] == 592  # not 1
    assert lt.loc["dbql", "seconds_to_threshold"] == pytest.approx(5.92, abs=0.03)
    write_run(tmp_path / "b", np.r_[100.0, np.full(999, -20.0)], agent="dqn")
    lt = analysis.analyse(load.load([tmp_path])).learning.set_index("agent")
    assert lt.loc["dqn", "best_sma"] == pytest.approx(-18.8)  # episode 100: (100 - 99·20) / 100
    assert pd.isna(lt.loc["dqn", "episodes_to_threshold"])


def test_fewer_episodes_than_the_window(tmp_path):
    write_run(tmp_path / "r", [-20.0, 100.0, 100.0, 100.0])
    a = analysis.analyse(load.load([tmp_path]))
    x, y = a.train[a.configs["group"][0]].mean["episodes"]
    assert y.tolist() == pytest.approx([-20.0, 40.0, 60.0, 70.0])
    assert a.learning["learned_from_episode"][0] == 2


def test_seed_mean_by_episode_in_analysis(tmp_path):
    write_run(tmp_path / "s1", np.zeros(300), seed=1)
    write_run(tmp_path / "s2", np.full(200, 60.0), seed=2)  # shorter
    a = analysis.analyse(load.load([tmp_path]))
    x, y = a.train[a.configs["group"][0]].mean["episodes"]
    assert x[-1] == 200 and np.allclose(y, 30.0)


def _nstep_runs(tmp_path, n2_returns, n1_at=600, seeds=(1, 2)):
    for s in seeds:
        write_run(tmp_path / f"n1s{s}", step(2000, n1_at), agent="dbql_dp", n=1, seed=s)
        write_run(tmp_path / f"n2s{s}", n2_returns, agent="dbql_dp", n=2, seed=s)
    a = analysis.analyse(load.load([tmp_path]))
    return a.improvement.set_index(["measure", "timescale"])


def test_improvement_strict_on_training_returns(tmp_path):
    imp = _nstep_runs(tmp_path, step(2000, 300))  # learns 300 episodes earlier, same level
    row = imp.loc[("train_return", "episodes")]
    assert row["verdict"] == "strict" and row["at_end"] == "equal"
    # same wall time per episode here, so by time it is strict too
    assert imp.loc[("train_return", "time"), "verdict"] == "strict"
    # no dsmc.csv: DSMC comparisons are not possible
    assert imp.loc[("dsmc_grp", "episodes"), "verdict"] == "n/a"


def test_improvement_partial_on_training_returns(tmp_path):
    imp = _nstep_runs(tmp_path, step(2000, 300, after=50.0))  # earlier, but to a lower level
    row = imp.loc[("train_return", "episodes")]
    assert row["verdict"] == "partial" and row["at_end"] == "worse"


def test_improvement_none_on_training_returns(tmp_path):
    imp = _nstep_runs(tmp_path, step(2000, 900))  # later
    assert imp.loc[("train_return", "episodes"), "verdict"] == "none"


def test_improvement_by_time_differs_from_by_episode(tmp_path):
    # n = 2 learns in fewer episodes but each takes 4x the time: better per episode, worse per second
    for s in (1, 2):
        write_run(tmp_path / f"a{s}", step(2000, 600), n=1, seed=s, wall_times=0.01 * np.arange(1, 2001))
        write_run(tmp_path / f"b{s}", step(2000, 400), n=2, seed=s, wall_times=0.04 * np.arange(1, 2001))
    imp = analysis.analyse(load.load([tmp_path])).improvement.set_index(["measure", "timescale"])
    assert imp.loc[("train_return", "episodes"), "verdict"] == "strict"
    assert imp.loc[("train_return", "time"), "verdict"] == "none"


def test_no_n1_baseline_gives_no_comparison(tmp_path):
    write_run(tmp_path / "a", step(500, 100), n=2)
    write_run(tmp_path / "b", step(500, 100), n=3)
    assert analysis.analyse(load.load([tmp_path])).improvement.empty


def _dsmc_run(path, n, grp, seed=1, optimal=(0.9, 80.0), horizon=100):
    ck = np.arange(100, 100 * len(grp) + 1, 100)
    ret = [-20 + 120 * g for g in grp]
    rows = dsmc_rows(ck, grp, ret, optimal=optimal, horizon=horizon, method="smc", half_width=(0.01, 1.0))
    return write_run(path, step(100 * len(grp), 50), agent="dbql_dp", n=n, seed=seed, dsmc=rows)


def test_dsmc_improvement_final_best_and_optimal_ratio(tmp_path):
    n1 = [0.0, 0.1, 0.2, 0.4, 0.6, 0.8, 0.9, 0.9, 0.9, 0.9]
    n2 = [0.1, 0.3, 0.5, 0.7, 0.85, 0.9, 0.9, 0.9, 0.9, 0.9]
    _dsmc_run(tmp_path / "a", 1, n1)
    _dsmc_run(tmp_path / "b", 2, n2)
    a = analysis.analyse(load.load([tmp_path]))
    imp = a.improvement.set_index(["measure", "timescale"])
    assert imp.loc[("dsmc_grp", "episodes"), "verdict"] == "strict"
    assert imp.loc[("dsmc_return", "episodes"), "verdict"] == "strict"
    d = a.dsmc_table.set_index("n")
    assert d.loc[1, "final_grp"] == pytest.approx(0.9)
    assert (d.loc[1, "final_grp_low"], d.loc[1, "final_grp_high"]) == pytest.approx((0.89, 0.91))
    assert d.loc[1, "best_grp"] == pytest.approx(0.9) and d.loc[1, "best_grp_episode"] == 700
    assert d.loc[1, "final_grp_ratio"] == pytest.approx(1.0)
    assert d.loc[1, "optimal_return"] == 80.0 and d.loc[1, "horizon"] == "100"
    assert d.loc[1, "final_return_ratio"] == pytest.approx((-20 + 108) / 80)
    # GRP threshold: 90 % of the optimal 0.9
    assert a.grp_threshold["gridworld"][0] == pytest.approx(0.81)


def test_single_checkpoint_dsmc(tmp_path):
    _dsmc_run(tmp_path / "a", 1, [0.4])
    a = analysis.analyse(load.load([tmp_path]))
    cur = a.dsmc[a.configs["group"][0]]["grp"]
    assert cur.smooth["episodes"][1].tolist() == [0.4]
    assert bool(a.learning["dsmc_grp_learned"][0])
    assert a.dsmc_table["final_grp"][0] == a.dsmc_table["best_grp"][0] == pytest.approx(0.4)


def test_dsmc_learned_needs_a_final_stretch_above_zero(tmp_path):
    _dsmc_run(tmp_path / "a", 1, [0.0] * 10, optimal=None)
    a = analysis.analyse(load.load([tmp_path]))
    assert not bool(a.learning["dsmc_grp_learned"][0])
    assert a.grp_threshold["gridworld"] is None  # no optimal rows and nothing above 0
    assert pd.isna(a.dsmc_table["final_grp_ratio"][0])


def test_horizon_choice_and_loess_clipping(tmp_path):
    grp = [0.0, 0.0, 0.0, 0.5, 1.0, 1.0, 1.0]
    ck = np.arange(100, 701, 100)
    rows = dsmc_rows(ck, grp, [-20 + 120 * g for g in grp], horizon=100)
    rows += dsmc_rows(ck[:2], [0.5, 0.5], [40.0, 40.0], horizon="inf")
    write_run(tmp_path / "a", step(700, 10), dsmc=rows)
    a = analysis.analyse(load.load([tmp_path]))
    assert a.horizon["gridworld"] == "100" and a.horizons_present["gridworld"] == ["100", "inf"]
    y = a.dsmc[a.configs["group"][0]]["grp"].smooth["episodes"][1]
    assert y.min() >= 0.0 and y.max() <= 1.0
    b = analysis.analyse(load.load([tmp_path]), analysis.Params(horizon="inf"))
    assert b.dsmc_table["final_grp"][0] == pytest.approx(0.5)
    assert b.dsmc_table["horizon"][0] == "inf"


def test_exact_rows_are_preferred_over_smc(tmp_path):
    ck = [100, 200]
    rows = dsmc_rows(ck, [0.2, 0.3], [0.0, 1.0], method="smc") + dsmc_rows(ck, [0.25, 0.35], [2.0, 3.0])
    write_run(tmp_path / "a", step(200, 10), dsmc=rows)
    a = analysis.analyse(load.load([tmp_path]))
    assert a.dsmc_table["method"][0] == "exact"
    assert a.dsmc_table["final_grp"][0] == pytest.approx(0.35)


def test_timers_table(tmp_path):
    t = {
        "means": {"episode": 0.004, "acting": 0.001},
        "totals": {},
        "counts": {},
        "cache": {"hits": 1, "misses": 1, "hit_rate": 0.5},
    }
    ran = {"acting": "numba", "target": "reference", "learning_step": "numba", "decision_loop": "numba"}
    write_run(tmp_path / "a", step(100, 10), seed=1, timers=t, implementation=ran)
    t2 = {
        **t,
        "means": {"episode": 0.006, "acting": 0.001},
        "cache": {"hits": 7, "misses": 3, "hit_rate": 0.7},
    }
    write_run(tmp_path / "b", step(100, 10), seed=2, timers=t2, implementation=ran)
    write_run(tmp_path / "c", step(100, 10), agent="dqn", timers=t)  # an old run: not recorded
    a = analysis.analyse(load.load([tmp_path]))
    tt = a.timers.set_index("agent")
    assert tt.loc["dbql", "episode_ms"] == pytest.approx(5.0)
    assert tt.loc["dbql", "cache_hit_rate"] == pytest.approx(0.6)
    assert math.isnan(tt.loc["dbql", "matrix_build_ms"])
    # the seeds' implementation once (they agree), shown in the report's timers table
    assert (
        tt.loc["dbql", "implementation"]
        == "acting=numba target=reference learning_step=numba decision_loop=numba"
    )
    assert tt.loc["dqn", "implementation"] == "—"
    shown = tables.timers_table(a).display
    assert list(shown["implementation"]) == list(a.timers["implementation"])


# ---------------------------------------------------------------------------- issue 11: verdicts from the data


def _elevators_like(tmp_path, agent="dbql", n=1, seeds=None, optimal=(1.0, 100.0), random=None):
    """3 seeds, 20 checkpoints (every 1,000 episodes); seed s reaches GRP 1 at 4,000/5,000/6,000.

    Seed means: 0, 0, 0, 1/3, 2/3 at episodes 1,000-5,000, and 1 from 6,000 on (issue 11).
    """
    ck = np.arange(1000, 20001, 1000)
    seeds = seeds or {1: 4000, 2: 5000, 3: 6000}
    for s, at in seeds.items():
        g = (ck >= at).astype(float)
        rows = dsmc_rows(ck, g, [100.0 * v for v in g], optimal=optimal, random=random)
        write_run(tmp_path / f"{agent}{n}s{s}", step(20000, 3000), agent=agent, n=n, seed=s, dsmc=rows)
    return analysis.analyse(load.load([tmp_path]))


def test_grp_threshold_is_reached_where_the_seed_means_reach_it(tmp_path):
    a = _elevators_like(tmp_path)
    lt = a.learning.iloc[0]
    assert a.grp_threshold["gridworld"][0] == pytest.approx(0.9)
    # the mean reaches 0.9 at 6,000 (where every seed does), never at 1,000
    assert lt["dsmc_grp_episodes_to_threshold"] == 6000
    assert lt["dsmc_grp_episodes_to_threshold_all_seeds"] == 6000
    assert lt["dsmc_grp_seconds_to_threshold"] == pytest.approx(60.0)  # dsmc_rows: 0.01 s per episode


def test_a_low_threshold_is_crossed_by_the_mean_at_4000(tmp_path):
    # Optimal 0.3: threshold 0.27 < 1/3, so the mean crosses it at 4,000; all seeds at 6,000.
    a = _elevators_like(tmp_path, optimal=(0.3, 30.0))
    lt = a.learning.iloc[0]
    assert a.grp_threshold["gridworld"][0] == pytest.approx(0.27)
    assert lt["dsmc_grp_episodes_to_threshold"] == 4000
    assert lt["dsmc_grp_episodes_to_threshold_all_seeds"] == 6000


def test_dsmc_learned_from_the_data_not_from_loess(tmp_path):
    # One seed at GRP 1 at the last checkpoint only: the seed mean is 1/3 there, 0 before.
    ck = np.arange(1000, 20001, 1000)
    for s in (1, 2, 3):
        g = np.zeros(len(ck))
        if s == 1:
            g[-3:] = 1.0  # the last 3 of 20 checkpoints (> 10 % of the range: "learned")
        write_run(tmp_path / f"s{s}", step(20000, 3000), seed=s, dsmc=dsmc_rows(ck, g, 100 * g))
    a = analysis.analyse(load.load([tmp_path]))
    assert bool(a.learning["dsmc_grp_learned"][0])
    x, y = a.dsmc[a.configs["group"][0]]["grp"].mean["episodes"]
    assert y[-1] == pytest.approx(1 / 3)


def test_end_of_curve_rise_is_better_in_the_nstep_verdict_only_where_the_data_are(tmp_path):
    """Racetrack case: the n = 1 curve rises at its end (0.296); the n = 2 curve is flat at
    0.3 from the start. The data say n = 2 is better up to the end and equal at the end."""
    ck = np.arange(1000, 20001, 1000)
    n1 = np.r_[np.zeros(16), 0.02, 0.1, 0.2, 0.296]
    n2 = np.full(20, 0.3)
    for s in (1, 2, 3):
        for n, g in ((1, n1), (2, n2)):
            rows = dsmc_rows(ck, g, -20 + 120 * g, optimal=(1.0, 100.0))
            write_run(tmp_path / f"n{n}s{s}", step(20000, 3000), agent="dbql_dp", n=n, seed=s, dsmc=rows)
    a = analysis.analyse(load.load([tmp_path]))
    imp = a.improvement.set_index(["measure", "timescale"])
    row = imp.loc[("dsmc_grp", "episodes")]
    assert row["curve"] == "seed means of the checkpoints"
    assert row["at_end"] == "equal"  # 0.3 vs 0.296: within the tie 0.01
    assert row["verdict"] == "strict"
    assert imp.loc[("train_return", "episodes"), "curve"] == "seed-mean SMA (k = 100)"
    # The n = 1 configuration is "learned" on the data (its last 10 %: 0.2, 0.296 > 0)
    lt = a.learning.set_index("n")
    assert bool(lt.loc[1, "dsmc_grp_learned"])


def test_stability_share_of_the_last_k_checkpoints(tmp_path):
    ck = np.arange(1000, 20001, 1000)
    for s in (1, 2):
        g = np.ones(20)
        if s == 1:
            g[-2] = 0.0  # one bad checkpoint between good ones (issue 11: DQN on elevators)
        write_run(
            tmp_path / f"s{s}", step(20000, 3000), seed=s, dsmc=dsmc_rows(ck, g, 100 * g, optimal=(1, 100))
        )
    lt = analysis.analyse(load.load([tmp_path])).learning.iloc[0]
    assert lt["dsmc_grp_stable_share"] == pytest.approx((4 / 5 + 1) / 2)
    assert lt["dsmc_grp_stable_share_min_seed"] == pytest.approx(4 / 5)
