"""DSMC benchmark (issue 4): seconds per checkpoint for SMC and exact evaluation, against
SMC done the way one would with MoGym — stepping ``momba.gym``'s env one run at a time.

Per thesis model, with one fixed policy for both sides: the greedy policy of a
random-weights DQN-shaped network (the project's MLP, 2 × 64 ReLU, seed 0; masked argmax
of Q over the available actions). Being a function of the observation, it is the same
policy on MoGym's env and on dbql's (their observations are identical, spec §2).

- dbql SMC: :func:`dbql_cli.dsmc.smc.smc` with N = 18,445 runs (ε = 0.01, δ = 0.05, GRP),
  H = 100, after the greedy action of every decision state is computed in one batched
  forward pass on one torch thread (included in the time). Also shown without the never-terminating-state
  pre-pass, i.e. every run simulated until it ends or hits H.
- dbql exact: the same policy's Markov chain, H = 100 and unbounded (policy pass included).
- Baseline: the same N and H on MoGym's env, one run at a time, the network queried on
  each observation (one forward per decision). It takes minutes to hours per checkpoint,
  so it is *measured on a subsample of runs and extrapolated* to N (seconds per run × N);
  the section says how many runs were measured.

dbql timings are the best of a few repetitions (the machine is shared; best-of filters
other processes' interference); the baseline is one long measurement.
"""

from __future__ import annotations

import dataclasses
import math
import random
import time
import warnings
from typing import Any

import numpy as np

from bench.common import measure_models

MODELS = ("elevators", "firewire", "blocksworld", "cdrive", "racetrack_mogym")
HORIZON = 100
EPS, DELTA = 0.01, 0.05  # → 18,445 runs
REPEATS = {False: 3, True: 1}
BASELINE_SECONDS = {False: 20.0, True: 3.0}  # per model; at least MIN_BASELINE_RUNS runs
MIN_BASELINE_RUNS = 10
SEED = 0

# Targets of issue 4.
SMC_TARGET = 5.0  # seconds per checkpoint on SMC_MODELS
SMC_MODELS = ("elevators", "cdrive", "blocksworld", "racetrack_mogym")
EXACT_TARGET = 2.0  # seconds per checkpoint, exact at H = 100, on EXACT_MODEL
EXACT_MODEL = "firewire"


@dataclasses.dataclass
class Result:
    name: str
    states: int = 0
    n: int = 0
    policy_s: float = 0.0  # greedy actions of all decision states, one batched call
    smc_s: float = 0.0  # simulation only
    smc_all_s: float = 0.0  # simulation without the never-terminating pre-pass
    exact_h_s: float = 0.0
    exact_inf_s: float = 0.0
    grp_smc: float = 0.0
    grp_exact: float = 0.0
    grp_exact_inf: float = 0.0
    mean_length: float = 0.0  # decisions per run (dbql side, all runs simulated)
    base_runs: int = 0
    base_seconds: float = 0.0
    base_grp: float = 0.0
    base_length: float = 0.0
    error: str | None = None

    @property
    def smc_total(self) -> float:
        return self.policy_s + self.smc_s

    @property
    def smc_all_total(self) -> float:
        return self.policy_s + self.smc_all_s

    @property
    def base_extrapolated(self) -> float:
        return self.base_seconds / max(self.base_runs, 1) * self.n


def _network(model: Any):
    import numpy as np

    from dbql_cli.nn.networks import init_parameters, network_spec

    spec = network_spec("q", model.num_features, model.num_actions)
    return spec, init_parameters(spec, np.random.default_rng(SEED))


def _dbql_side(name: str, quick: bool, r: Result) -> Any:
    from dbql_cli.dsmc.bounds import Precision
    from dbql_cli.dsmc.exact import exact
    from dbql_cli.dsmc.runner import checkpoint_actions
    from dbql_cli.dsmc.smc import smc
    from dbql_cli.envs import registry
    from dbql_cli.nn.checkpoint import make_checkpoint

    cfg = registry.env_config(name)
    model = registry.build(cfg).model
    spec, net = _network(model)
    ckpt = make_checkpoint(
        episode=0, global_step=0, wall_time=0.0, agent="dqn", network=spec, gamma=0.99, state=net,
        feature_names=model.feature_names, env=dataclasses.asdict(cfg),
    )  # fmt: skip
    r.states = model.num_states
    p = Precision(eps_grp=EPS, eps_return=None, delta=DELTA)
    best = {k: math.inf for k in ("policy", "smc", "smc_all", "exact_h", "exact_inf")}
    for rep in range(REPEATS[quick]):
        t = time.perf_counter()
        actions = checkpoint_actions(ckpt, model)  # what `dbql dsmc` runs per checkpoint
        best["policy"] = min(best["policy"], time.perf_counter() - t)
        res = smc(model, actions, HORIZON, p, seed=[SEED, rep])
        best["smc"] = min(best["smc"], res.seconds)
        t = time.perf_counter()
        full = smc(model, actions, HORIZON, p, seed=[SEED, rep], detect_stuck=False)
        best["smc_all"] = min(best["smc_all"], time.perf_counter() - t)
        e_h = exact(model, actions, HORIZON)
        best["exact_h"] = min(best["exact_h"], e_h.seconds)
        e_inf = exact(model, actions, None)
        best["exact_inf"] = min(best["exact_inf"], e_inf.seconds)
    r.policy_s, r.smc_s, r.smc_all_s = best["policy"], best["smc"], best["smc_all"]
    r.exact_h_s, r.exact_inf_s = best["exact_h"], best["exact_inf"]
    r.n, r.grp_smc, r.grp_exact, r.grp_exact_inf = res.estimate.n, res.estimate.grp, e_h.grp, e_inf.grp
    r.mean_length = _mean_length(model, actions, r.n)
    assert full.estimate.n == r.n
    from dbql_cli.nn.modules import network_from_state, state_dict_tensors

    return cfg, network_from_state(spec, state_dict_tensors(net))  # the baseline acts with torch


def _mean_length(model: Any, actions: np.ndarray, n: int) -> float:
    from dbql_cli.envs.vector import BatchEnv

    env = BatchEnv(model, n, HORIZON, seed=SEED)
    env.reset()
    while not env.done.all():
        env.step(actions[env.states])
    return float(env.steps.mean())


def _baseline(cfg: Any, net: Any, quick: bool, r: Result) -> None:
    """SMC on momba.gym's env, one run at a time, for a time budget."""
    import torch
    from momba import jani
    from momba.engine import explore
    from momba.gym import create_generic_env
    from momba.gym.generic import Rewards

    from dbql_cli.envs import registry

    explore.disable_exploration_cache()  # else momba's cache grows without bound (spec §2)
    text, _ = registry.model_text(cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        network = jani.load_model(text)
        instances = [
            i for i in network.instances if cfg.automaton is None or i.automaton.name == cfg.automaton
        ]
        if len(instances) != 1:
            raise RuntimeError(f"cannot tell the controlled automaton of {cfg.name}")
        random.seed(SEED)  # MoGym draws from Python's global `random`
        env = create_generic_env(
            network, instances[0], cfg.property, parameters=dict(cfg.parameters) or None,
            rewards=Rewards(goal_reached=cfg.goal_reward, dead_end=cfg.bad_reward),
        )  # fmt: skip
        goals = steps = runs = 0
        budget = BASELINE_SECONDS[quick]
        torch.set_num_threads(1)  # as on dbql's side (one row per forward: threads only cost)
        start = time.perf_counter()
        with torch.no_grad():
            while runs < MIN_BASELINE_RUNS or time.perf_counter() - start < budget:
                obs = env.reset()
                for _ in range(HORIZON):
                    q = net(torch.as_tensor(obs, dtype=torch.float32)).numpy()
                    mask = np.asarray(env.available_actions, dtype=bool)
                    obs, reward, done, _ = env.step(int(np.argmax(np.where(mask, q, -np.inf))))
                    steps += 1
                    if done:
                        goals += reward == cfg.goal_reward
                        break
                runs += 1
                if runs >= r.n:
                    break
        r.base_seconds = time.perf_counter() - start
    r.base_runs, r.base_grp, r.base_length = runs, goals / runs, steps / runs


def measure(name: str, quick: bool) -> Result:
    r = Result(name)
    cfg, net = _dbql_side(name, quick, r)
    _baseline(cfg, net, quick, r)
    return r


# -- the Markdown section -------------------------------------------------------------------


def _s(x: float) -> str:
    return f"{x:.3f}" if x < 1 else f"{x:.2f}" if x < 10 else f"{x:,.0f}"


def _ratio(base: float, ours: float) -> str:
    if ours <= 0:
        return "—"
    x = base / ours
    return f"{x:,.0f}×" if x >= 10 else f"{x:.1f}×"


def _mark(ok: bool) -> str:
    return "✅" if ok else "❌"


def section(results: list[Result], quick: bool, seconds: float) -> str:
    ok = [r for r in results if r.error is None]
    n = ok[0].n if ok else 18_445
    lines = [
        "## DSMC: seconds per checkpoint (issue 4)",
        "",
        "Policy: the greedy policy of a random-weights DQN network (the project's MLP, 2 × 64 ReLU, "
        "seed 0; masked argmax of Q), the same on both sides because it acts on the observation. "
        f"SMC: N = {n:,} runs (GRP, ε = {EPS:g}, δ = {DELTA:g}), horizon H = {HORIZON}. dbql: greedy "
        "actions of every decision state in one batched forward pass (*policy*), then "
        "`dbql_cli.dsmc.smc.smc` on the batch env; *all runs* = without the pre-pass that stops runs in "
        "states from which they can never terminate. Exact: the policy's Markov chain, H = 100 and "
        "unbounded. Baseline: the same SMC on `momba.gym.create_generic_env` (exploration cache off), "
        "one run at a time, one network forward per decision — **measured on the number of runs shown "
        f"and extrapolated to {n:,}** (seconds per run × N). torch runs on one thread on both sides "
        f"(as in `dbql dsmc`). dbql times are the best of {REPEATS[quick]} repetitions. *GRP*: the "
        "baseline's differs on firewire because momba 0.6.12 samples outcomes with bias "
        "(`Distribution.pick` draws `randint(0, D)` inclusive: a fair coin lands first 2/3 of the time); "
        f"dbql's agrees with the exact value. Whole benchmark: {seconds:.0f} s.",
        "",
        "### SMC (seconds per checkpoint; ratio = baseline / dbql)",
        "",
        "| model | decision states | policy | SMC | ratio | ≤ 5 s | SMC, all runs | ratio | decisions/run "
        "| baseline runs measured | baseline s/run | baseline, extrapolated | GRP dbql / baseline / exact |",
        "|---|--:|--:|--:|--:|:-:|--:|--:|--:|--:|--:|--:|--:|",
    ]
    for r in ok:
        target = _mark(r.smc_total <= SMC_TARGET) if r.name in SMC_MODELS else "—"
        lines.append(
            f"| {r.name} | {r.states:,} | {_s(r.policy_s)} | {_s(r.smc_total)} "
            f"| {_ratio(r.base_extrapolated, r.smc_total)} | {target} | {_s(r.smc_all_total)} "
            f"| {_ratio(r.base_extrapolated, r.smc_all_total)} | {r.mean_length:.1f} | {r.base_runs:,} "
            f"| {r.base_seconds / max(r.base_runs, 1):.3f} | {_s(r.base_extrapolated)} "
            f"| {r.grp_smc:.4f} / {r.base_grp:.3f} / {r.grp_exact:.4f} |"
        )
    lines += [
        "",
        "### Exact evaluation (seconds per checkpoint, policy pass included)",
        "",
        "| model | H = 100 | ≤ 2 s | unbounded | ratio to the SMC baseline (H = 100) | GRP H = 100 / unbounded |",
        "|---|--:|:-:|--:|--:|--:|",
    ]
    for r in ok:
        target = _mark(r.policy_s + r.exact_h_s <= EXACT_TARGET) if r.name == EXACT_MODEL else "—"
        lines.append(
            f"| {r.name} | {_s(r.policy_s + r.exact_h_s)} | {target} | {_s(r.policy_s + r.exact_inf_s)} "
            f"| {_ratio(r.base_extrapolated, r.policy_s + r.exact_h_s)} | {r.grp_exact:.4f} / {r.grp_exact_inf:.4f} |"
        )
    for r in results:
        if r.error is not None:
            lines += ["", f"**{r.name}: not measured** — {r.error}"]
    by_name = {r.name: r for r in ok}
    targets = []
    for m in SMC_MODELS:
        if m in by_name:
            t = by_name[m].smc_total
            targets.append(
                f"- {_mark(t <= SMC_TARGET)} SMC ≤ {SMC_TARGET:g} s per checkpoint on {m}: {_s(t)} s"
            )
        else:
            targets.append(f"- ❌ SMC on {m}: not measured")
    if EXACT_MODEL in by_name:
        t = by_name[EXACT_MODEL].policy_s + by_name[EXACT_MODEL].exact_h_s
        targets.append(
            f"- {_mark(t <= EXACT_TARGET)} exact ≤ {EXACT_TARGET:g} s on {EXACT_MODEL} at H = 100: {_s(t)} s"
        )
    else:
        targets.append(f"- ❌ exact on {EXACT_MODEL}: not measured")
    lines += ["", "### Targets of issue 4", "", *targets]
    return "\n".join(lines) + "\n"


def run(quick: bool = False) -> str:
    started = time.perf_counter()
    results = measure_models(
        "dsmc",
        MODELS,
        lambda name: measure(name, quick),
        lambda name, error: Result(name, error=error),
        lambda r: "",
    )
    return section(results, quick, time.perf_counter() - started)
