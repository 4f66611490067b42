"""The uniform random policy as the floor of every DSMC number (issue 11, item 2).

`dbql dsmc` writes one ``method=random`` row per horizon: the exact GRP and expected
return of the policy that picks uniformly among the available actions, computed on the
compiled model's Markov chain. The report draws it as a floor and adds "better than
random" beside the thesis's "learned?".
"""

from __future__ import annotations

import numpy as np
import pytest
from report_fixtures import dsmc_rows, write_run

from dbql_cli.dsmc.reference import random_reference
from dbql_cli.envs import registry
from dbql_cli.errors import DbqlError
from dbql_cli.report import analysis, load


def _model(name: str):
    try:
        return registry.load_model(name)
    except DbqlError as exc:  # only a missing benchmark file may skip
        if "not found" in str(exc):
            pytest.skip(str(exc))
        raise


def _simulate_random(model, horizon: int, episodes: int, seed: int) -> tuple[float, float]:
    """Monte Carlo of the uniform random policy over the available actions."""
    rng = np.random.default_rng(seed)
    s = model.sample_initial(rng, episodes)
    goal = np.zeros(episodes, dtype=bool)
    ret = np.zeros(episodes)
    for _ in range(horizon):
        live = np.flatnonzero(~model.terminal[s])
        if not live.size:
            break
        mask = model.action_mask[s[live]]
        a = np.argmax(rng.random(mask.shape) * mask, axis=1)  # uniform among available actions
        nxt, r = model.step(s[live], a, rng)
        s[live] = nxt
        ret[live] += r
        goal[live] |= model.goal[nxt]
    return float(goal.mean()), float(ret.mean())


@pytest.mark.parametrize("name,horizon", [("gridworld", 100), ("gridworld", 10), ("cdrive2", 100)])
def test_random_reference_matches_a_simulation_of_the_random_policy(name, horizon):
    model = _model(name)
    ref = random_reference(model, horizon, use_cache=False)
    grp, ret = _simulate_random(model, horizon, 40_000, seed=3)
    # 40,000 runs: standard error of a probability <= 0.0025, of a return in [-20, 100] <= 0.3
    assert ref["grp"] == pytest.approx(grp, abs=0.012)
    assert ref["return"] == pytest.approx(ret, abs=1.5)


def test_unbounded_random_reference_is_the_limit_of_the_bounded_ones():
    model = _model("cdrive2")
    inf = random_reference(model, None, use_cache=False)
    long = random_reference(model, 20_000, use_cache=False)
    assert inf["grp"] == pytest.approx(long["grp"], abs=1e-6)
    assert inf["return"] == pytest.approx(long["return"], abs=1e-4)
    assert random_reference(model, 1, use_cache=False)["grp"] <= long["grp"]


def test_better_than_random_differs_from_learned_where_random_already_scores(tmp_path):
    """Elevators-like: the random policy already reaches the goal with 0.3. A DQN that stays
    at 0.3 "learned" (thesis: above 0) but is not better than random; DBQL reaches 1."""
    ck = np.arange(1000, 10001, 1000)
    for s in (1, 2, 3):
        flat = np.full(10, 0.3)
        rise = np.minimum(1.0, ck / 5000)
        for agent, g in (("dqn", flat), ("dbql", rise)):
            rows = dsmc_rows(ck, g, 100 * g, optimal=(1.0, 100.0), random=(0.3, 30.0))
            # training returns: 30 per episode, like the random policy's 30 within T = 100
            write_run(tmp_path / f"{agent}{s}", np.full(10000, 30.0), agent=agent, seed=s, dsmc=rows)
    a = analysis.analyse(load.load([tmp_path]))
    assert a.random["gridworld"] == {"grp": 0.3, "return": 30.0}
    lt = a.learning.set_index("agent")
    assert bool(lt.loc["dqn", "dsmc_grp_learned"]) and bool(lt.loc["dqn", "learned"])
    assert not bool(lt.loc["dqn", "dsmc_grp_better_than_random"])
    assert not bool(lt.loc["dqn", "better_than_random"])  # training SMA 30 vs random's 30 + tie
    assert bool(lt.loc["dbql", "dsmc_grp_better_than_random"])
    assert lt.loc["dbql", "dsmc_grp_better_than_random_from_episode"] == 2000  # 0.4 > 0.3 + 0.01
    d = a.dsmc_table.set_index("agent")
    assert d.loc["dqn", "random_grp"] == 0.3
    assert not bool(d.loc["dqn", "final_grp_better_than_random"])
    assert d.loc["dqn", "final_grp_normalised"] == pytest.approx(0.0)
    assert d.loc["dbql", "final_grp_normalised"] == pytest.approx(1.0)
    assert d.loc["dbql", "final_grp_ratio"] == pytest.approx(1.0)


def test_random_rows_are_not_a_policy_and_not_the_optimum(tmp_path):
    ck = [100, 200]
    write_run(
        tmp_path / "a",
        np.zeros(200),
        dsmc=dsmc_rows(ck, [0.5, 0.6], [0, 1], optimal=(0.9, 80), random=(0.1, 2)),
    )
    a = analysis.analyse(load.load([tmp_path]))
    assert a.optimal["gridworld"]["grp"] == 0.9
    assert a.dsmc_table["checkpoints"][0] == 2 and a.dsmc_table["final_grp"][0] == pytest.approx(0.6)
