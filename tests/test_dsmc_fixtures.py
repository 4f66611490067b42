"""Helpers of the dsmc tests: run directories, checkpoints per the contract, tiny models.

Checkpoints are written with the agents' own ``make_checkpoint``/``save_checkpoint``, so
the dsmc tests exercise the contract of docs/run-directory.md end to end. "Training-like"
checkpoints come from fitting the value network to discounted optimal values for a few
hundred Adam steps of the agents' learner: early snapshots are poor policies, late ones
good, which gives the agreement tests GRPs across [0, 1] instead of the 0 of nearly every
random network.
"""

from __future__ import annotations

import csv
import dataclasses
import functools
from pathlib import Path

import numpy as np
import yaml

from dbql_cli.dsmc.runner import torch_threads  # noqa: F401  (the dsmc tests import it from here)
from dbql_cli.envs.model import CompiledModel
from dbql_cli.envs.optimal import entry_values, pair_values
from dbql_cli.envs.registry import build, env_config
from dbql_cli.nn.checkpoint import make_checkpoint, save_checkpoint
from dbql_cli.nn.learner import Regression, make_learner
from dbql_cli.nn.networks import init_parameters, network_spec


@functools.cache
def env_and_model(name: str, **overrides):
    cfg = env_config(name, **overrides)
    return cfg, build(cfg).model


def discounted_optimal(model: CompiledModel, gamma: float = 0.9, iterations: int = 300) -> np.ndarray:
    """max_a Σ p·[r/100 + γ·V(s')]: informative targets (distance to the goal), unlike
    the undiscounted optimum, which is 1 almost everywhere on gridworld and elevators."""
    r = entry_values(model, "return") / 100.0
    v = np.zeros(model.num_states)
    for _ in range(iterations):
        q = pair_values(model, r, gamma * v)
        v = np.zeros(model.num_states)
        has = model.state_ptr[:-1] < model.state_ptr[1:]
        v[has] = np.maximum.reduceat(q, model.state_ptr[:-1][has])
    return v


def random_checkpoint(name: str, kind: str = "value", seed: int = 0, episode: int = 0, **overrides) -> dict:
    """An untrained network (random weights) as a checkpoint dict."""
    cfg, model = env_and_model(name, **overrides)
    spec = network_spec(kind, model.num_features, 1 if kind == "value" else model.num_actions)
    params = init_parameters(spec, np.random.default_rng(seed))
    return _checkpoint(cfg, model, spec, params, episode, kind)


def _checkpoint(cfg, model, spec, params, episode: int, kind: str) -> dict:
    return make_checkpoint(
        episode=episode,
        global_step=10 * episode,
        wall_time=0.01 * episode,
        agent="dbql" if kind == "value" else "dqn",
        network=spec,
        gamma=0.9,
        state=params,
        feature_names=model.feature_names,
        env=dataclasses.asdict(cfg),
    )


@functools.cache
def training_checkpoints(
    name: str, seed: int, steps: tuple[int, ...] = (25, 100, 200, 400)
) -> tuple[dict, ...]:
    """Snapshots of a value network being fitted to :func:`discounted_optimal`."""
    cfg, model = env_and_model(name)
    spec = network_spec("value", model.num_features, 1)
    learner = make_learner(spec, model.observe, lr=0.01, rng=np.random.default_rng(seed))
    every_state = [Regression(np.arange(model.num_states), discounted_optimal(model))]
    out = []
    for step in range(1, max(steps) + 1):
        learner.fit(every_state)
        if step in steps:
            out.append(_checkpoint(cfg, model, spec, learner.parameters("online"), step, "value"))
    return tuple(out)


def make_run(
    root: Path, name: str, checkpoints: list[dict] | tuple[dict, ...], *, dsmc: dict | None = None
) -> Path:
    """A run directory per docs/run-directory.md (config.yaml, episodes.csv, checkpoints/)."""
    cfg, _ = env_and_model(name)
    root.mkdir(parents=True, exist_ok=True)
    config = {"env": dataclasses.asdict(cfg), "agent": {"name": "dbql"}, "n": 1, "seed": 1}
    if dsmc is not None:
        config["dsmc"] = dsmc
    (root / "config.yaml").write_text(yaml.safe_dump(config), encoding="utf-8")
    with (root / "episodes.csv").open("w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["episode", "global_step", "return", "length", "goal", "terminated", "truncated",
                    "epsilon", "intrinsic_reward", "wall_time"])  # fmt: skip
        for c in checkpoints:
            w.writerow([c["episode"], c["global_step"], 0, 1, 0, 1, 0, 1.0, 0, c["wall_time"]])
    for c in checkpoints:
        save_checkpoint(root / "checkpoints" / f"ckpt_{c['episode']:07d}.pt", c)
    return root


def read_csv(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as f:
        return list(csv.DictReader(f))


def coin_model(p: float) -> CompiledModel:
    """One decision with one action: goal (+100) with probability p, else bad (−20)."""
    return CompiledModel(
        features=np.array([[0.0], [1.0], [2.0]], dtype=np.float32),
        terminal=np.array([False, True, True]),
        goal=np.array([False, True, False]),
        entry_reward=np.array([0.0, 100.0, -20.0], dtype=np.float32),
        state_ptr=np.array([0, 1, 1, 1], dtype=np.int64),
        pair_action=np.array([0], dtype=np.int32),
        pair_ptr=np.array([0, 2], dtype=np.int64),
        out_next=np.array([1, 2], dtype=np.int32),
        out_prob=np.array([p, 1.0 - p]),
        init_states=np.array([0], dtype=np.int32),
        init_probs=np.array([1.0]),
        feature_low=np.array([0.0], dtype=np.float32),
        feature_high=np.array([2.0], dtype=np.float32),
        num_actions=1,
        feature_names=["s"],
        action_names=["a"],
    )


def test_fixtures_make_a_valid_run(tmp_path):
    from dbql_cli.dsmc.runner import checkpoints, discover_runs
    from dbql_cli.nn.checkpoint import load_checkpoint

    run = make_run(tmp_path / "r", "cdrive2", [random_checkpoint("cdrive2", episode=3)])
    assert discover_runs([tmp_path]) == [run.resolve()]
    (ckpt,) = checkpoints(run)
    assert ckpt.name == "ckpt_0000003.pt" and load_checkpoint(ckpt)["episode"] == 3
