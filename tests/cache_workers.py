"""Child processes of test_cache_concurrency.py: a light module (no torch), since every
spawned child imports the module of its target."""

from __future__ import annotations

import os
import time

import numpy as np

from dbql_cli.envs import cache
from dbql_cli.envs.model import CompiledModel

KEY = "k" * 32


def tiny_model() -> CompiledModel:
    """One decision with one action to a goal."""
    return CompiledModel(
        features=np.array([[0.0], [1.0]], dtype=np.float32),
        terminal=np.array([False, True]),
        goal=np.array([False, True]),
        entry_reward=np.array([0.0, 100.0], dtype=np.float32),
        state_ptr=np.array([0, 1, 1], dtype=np.int64),
        pair_action=np.array([0], dtype=np.int32),
        pair_ptr=np.array([0, 1], dtype=np.int64),
        out_next=np.array([1], dtype=np.int32),
        out_prob=np.array([1.0]),
        init_states=np.array([0], dtype=np.int32),
        init_probs=np.array([1.0]),
        feature_low=np.array([0.0], dtype=np.float32),
        feature_high=np.array([1.0], dtype=np.float32),
        num_actions=1,
        feature_names=["s"],
        action_names=["a"],
    )


def slow_build(log: str) -> CompiledModel:
    with open(log, "a") as f:  # one line per compilation, from whichever process ran it
        f.write(f"{os.getpid()}\n")
    time.sleep(0.5)  # long enough for the other processes to arrive meanwhile
    return tiny_model()


def load_or_build(barrier, queue, log: str) -> None:
    barrier.wait()
    model, loaded = cache.load_or_build(KEY, lambda: slow_build(log))
    queue.put((loaded, model.num_states))


def build_env(barrier, queue) -> None:
    from dbql_cli.envs import registry

    cfg = registry.env_config("cdrive2")
    barrier.wait()
    built = registry.build(cfg)
    queue.put((built.from_cache, built.model.num_states))
