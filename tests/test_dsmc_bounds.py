"""Sample sizes, intervals and the sequential stopping rule (dbql_cli/dsmc/bounds.py)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from test_dsmc_fixtures import coin_model

from dbql_cli.dsmc.bounds import (
    Precision,
    SequentialSchedule,
    clopper_pearson,
    empirical_bernstein_interval,
    estimate,
    hoeffding_halfwidth,
    hoeffding_interval,
    narrow_enough,
    okamoto_n,
)
from dbql_cli.dsmc.smc import smc


def test_okamoto_sample_sizes_of_the_spec():
    assert okamoto_n(0.01, 0.05) == 18_445
    assert okamoto_n(1.0, 0.05, width=120.0) == 26_560
    assert Precision().fixed_n() == 26_560  # one set of runs serves both measures
    assert Precision(eps_return=None).fixed_n() == 18_445
    with pytest.raises(ValueError):
        okamoto_n(0.0, 0.05)
    with pytest.raises(ValueError):
        okamoto_n(0.01, 1.0)


def test_clopper_pearson_closed_forms():
    # k = 0 and k = n have closed forms: (δ/2)^(1/n).
    lo, hi = clopper_pearson(0, 10, 0.05)
    assert lo == 0.0 and hi == pytest.approx(1 - 0.025 ** (1 / 10))
    lo, hi = clopper_pearson(10, 10, 0.05)
    assert hi == 1.0 and lo == pytest.approx(0.025 ** (1 / 10))
    lo, hi = clopper_pearson(5, 10, 0.05)
    assert (lo, hi) == pytest.approx((0.187086, 0.812914), abs=1e-6)
    assert clopper_pearson(0, 0, 0.05) == (0.0, 1.0)


@pytest.mark.parametrize("n", [50, 1_000, 18_445])
def test_clopper_pearson_never_wider_than_hoeffding(n):
    # This is what makes the Okamoto N enough for a ±ε Clopper–Pearson interval.
    h = hoeffding_halfwidth(n, 0.05)
    for k in np.unique(np.linspace(0, n, 41).astype(int)):
        lo, hi = clopper_pearson(int(k), n, 0.05)
        p = k / n
        assert lo <= p <= hi
        assert p - lo <= h + 1e-12 and hi - p <= h + 1e-12


def test_hoeffding_and_bernstein_intervals():
    lo, hi = hoeffding_interval(99.5, 26_560, 0.05, -20.0, 100.0)
    assert hi == 100.0 and lo == pytest.approx(99.5 - 1.0, abs=1e-3)
    # Zero variance: empirical Bernstein is far narrower than Hoeffding at the same n.
    e_lo, e_hi = empirical_bernstein_interval(100.0, 0.0, 5_000, 0.05, -20.0, 100.0)
    h = hoeffding_halfwidth(5_000, 0.05, 120.0)
    assert e_hi == 100.0 and 100.0 - e_lo < h / 4
    assert empirical_bernstein_interval(3.0, 1.0, 1, 0.05, -20.0, 100.0) == (-20.0, 100.0)


@pytest.mark.parametrize("eps_return", [1.0, None])
def test_sequential_schedule_spends_delta_and_always_stops(eps_return):
    p = Precision(eps_return=eps_return)
    s = SequentialSchedule.for_precision(p)
    assert list(s.looks) == sorted(set(s.looks)) and s.looks[0] >= 500
    assert math.fsum(s.deltas) == pytest.approx(p.delta)
    assert s.deltas[-1] == pytest.approx(p.delta / 2)
    # At the last look even the worst case (p = 1/2, returns split ±) is narrow enough.
    n = s.max_runs
    worst = estimate(n // 2, n, (n // 2) * 100.0 - (n - n // 2) * 20.0, 0.0, 0, s.deltas[-1], p)
    assert narrow_enough(worst, p)
    assert n <= math.ceil(1.2 * p.fixed_n())


def test_sequential_smc_stops_early_only_when_it_may():
    p = Precision()
    easy = smc(coin_model(0.999), np.array([0, -1, -1]), 1, p, sequential=True, seed=1).estimate
    assert easy.n < p.fixed_n() / 4  # p near 1: narrow intervals early
    assert abs(easy.grp - 0.999) <= p.eps_grp and abs(easy.ret - (99.9 - 0.02)) <= p.eps_return
    hard = smc(coin_model(0.5), np.array([0, -1, -1]), 1, p, sequential=True, seed=1).estimate
    assert hard.n == SequentialSchedule.for_precision(p).max_runs
    assert narrow_enough(hard, p) and hard.grp_low <= 0.5 <= hard.grp_high


def test_sequential_rule_keeps_its_error_probability():
    # 300 independent sequential evaluations at ε = 0.02, δ = 0.2 (looks at 936, 1,872 and
    # 3,745 runs): the estimate may miss by more than ε in at most δ of them. This guards
    # against gross errors (a wrong δ split, stopping on too wide an interval); a subtle
    # unsoundness would need far more repetitions to show.
    p = Precision(eps_grp=0.02, eps_return=None, delta=0.2)
    assert len(SequentialSchedule.for_precision(p).looks) == 3
    for truth in (0.03, 0.5):
        model = coin_model(truth)
        misses, early = 0, 0
        for seed in range(300):
            e = smc(model, np.array([0, -1, -1]), 1, p, sequential=True, seed=seed).estimate
            misses += abs(e.grp - truth) > p.eps_grp
            early += e.n < SequentialSchedule.for_precision(p).max_runs
            assert narrow_enough(e, p)
        assert misses <= 0.2 * 300
        assert (early == 300) if truth == 0.03 else (early == 0)


def test_fixed_smc_interval_contains_truth_and_unknown_cut_offs_widen_it():
    p = Precision(eps_return=None)
    e = smc(coin_model(0.3), np.array([0, -1, -1]), 5, p, seed=3).estimate
    assert e.n == 18_445 and e.cut_off == 0
    assert e.grp_low <= 0.3 <= e.grp_high and e.ret_low <= 16.0 <= e.ret_high
    # Unbounded horizon, capped runs: their outcome is unknown, the interval covers both.
    cut = estimate(100, 1000, 100 * 100.0, 0.0, 500, 0.05, p, unknown_cut_off=True)
    assert cut.grp == 0.1 and cut.grp_high >= 0.6 and cut.grp_low < 0.1
    assert cut.ret_high >= 10.0 + 500 * 100.0 / 1000 - 1e-9
