"""Exact evaluation vs SMC on many checkpoints; the optimal reference and policy."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.stats import binom
from test_dsmc_fixtures import env_and_model, random_checkpoint, torch_threads, training_checkpoints

from dbql_cli.dsmc.bounds import Precision
from dbql_cli.dsmc.exact import exact, policy_actions
from dbql_cli.dsmc.policy import greedy_policy
from dbql_cli.dsmc.reference import optimal_policy, optimal_reference
from dbql_cli.dsmc.smc import smc
from dbql_cli.envs.optimal import optimal_value

# Horizons: the step limit T = 100 and unbounded; on gridworld 16 instead of T, just above its
# shortest path (14 moves), where a good policy's GRP is strictly between 0 and 1.
CASES = {"gridworld": (16, None), "cdrive2": (100, None), "elevators": (100, None)}


def _checkpoints(name: str) -> list[dict]:
    # Training-like snapshots of two seeds plus two untrained networks (value and Q).
    return [
        *training_checkpoints(name, 0),
        *training_checkpoints(name, 1),
        random_checkpoint(name, "value", seed=7),
        random_checkpoint(name, "q", seed=8),
    ]


def test_exact_and_smc_agree_within_eps_on_many_checkpoints():
    p = Precision()  # ε_GRP = 0.01, ε_return = 1, δ = 0.05
    seen, grps, outside = 0, [], 0
    with torch_threads(1):
        for name, horizons in CASES.items():
            _, model = env_and_model(name)
            for i, ckpt in enumerate(_checkpoints(name)):
                actions = policy_actions(model, greedy_policy(ckpt, model))
                for h in horizons:
                    ex = exact(model, actions, h)
                    res = smc(model, actions, h, p, seed=[i, h or 0])
                    est = res.estimate
                    where = f"{name} checkpoint {i} horizon {h}"
                    # Returns in [-20, 100]: 26,560 runs; without bad states in [0, 100]: 18,445.
                    has_bad = bool((model.terminal & ~model.goal).any())
                    assert est.n == (26_560 if has_bad else 18_445), where
                    assert abs(est.grp - ex.grp) <= p.eps_grp, where
                    assert abs(est.ret - ex.ret) <= p.eps_return, where
                    # A 95% interval misses now and then (that is what δ means); count misses.
                    outside += not (est.grp_low - 1e-12 <= ex.grp <= est.grp_high + 1e-12)
                    outside += not (est.ret_low - 1e-9 <= ex.ret <= est.ret_high + 1e-9)
                    if h is None:
                        assert est.cut_off == 0, where  # runs that never end are detected, not capped
                    grps.append(ex.grp)
                seen += 1
    assert seen >= 20
    assert outside <= 0.1 * 2 * len(grps)  # expected ≤ 5% (Clopper–Pearson is conservative)
    # The checkpoints are not all trivial: good, bad and in-between policies.
    grps = np.asarray(grps)
    assert (grps < 0.05).any() and (grps > 0.95).any() and ((grps > 0.05) & (grps < 0.95)).any()


@pytest.mark.parametrize("name", ["gridworld", "cdrive2", "cdrive3", "elevators"])
def test_optimal_policy_evaluated_exactly_gives_the_optimal_value(name):
    _, model = env_and_model(name)
    for objective in ("goal", "return"):
        actions = optimal_policy(model, objective)
        r = exact(model, actions, None)
        got = r.grp if objective == "goal" else r.ret
        assert got == pytest.approx(optimal_value(model, objective, None), rel=1e-9, abs=1e-9)


def test_optimal_reference_reproduces_the_qvbs_values_and_the_gridworld_formula(tmp_path, monkeypatch):
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path))  # a fresh reference cache
    for name, want in [("cdrive2", 0.8645657798255073), ("cdrive3", 0.8385276582153681), ("elevators", 1.0)]:
        _, model = env_and_model(name)
        assert optimal_reference(model, None)["grp"] == pytest.approx(want, rel=1e-9)
    # Gridworld: the best P(goal within T) is P[Binomial(T, 0.9) ≥ 14] (its docstring).
    _, grid = env_and_model("gridworld")
    for h in (14, 16, 30):
        assert optimal_reference(grid, h)["grp"] == pytest.approx(binom.sf(13, h, 0.9), rel=1e-9)


def test_optimal_reference_is_cached_per_model_and_horizon(tmp_path, monkeypatch):
    from dbql_cli.dsmc import reference

    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path))
    _, model = env_and_model("cdrive2")
    first = optimal_reference(model, 100)
    assert list((tmp_path / "reference").glob("*.json"))

    def boom(*args, **kwargs):
        raise AssertionError("value iteration ran again")

    monkeypatch.setattr(reference, "optimal_values", boom)
    assert optimal_reference(model, 100) == first
    with pytest.raises(AssertionError):
        optimal_reference(model, 50)  # another horizon is not in the cache


def test_never_ending_runs_are_cut_off_when_bounded_and_known_when_unbounded():
    _, model = env_and_model("elevators")
    ckpt = random_checkpoint("elevators", "value", seed=7)
    actions = policy_actions(model, greedy_policy(ckpt, model))
    assert exact(model, actions, None).grp == 0.0  # this untrained policy loops forever
    p = Precision(eps_return=None)
    bounded = smc(model, actions, 100, p).estimate
    unbounded = smc(model, actions, None, p).estimate
    assert bounded.cut_off == bounded.n and bounded.grp == 0.0
    assert unbounded.cut_off == 0 and unbounded.grp_high < 0.001
