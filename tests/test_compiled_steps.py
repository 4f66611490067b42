"""The compiled decision loop (dbql_cli/compiled_steps.py) equals the Python loop bit for
bit: the same episodes.csv rows (all but the wall clock), the same weights, replay buffer,
Go-Explore archive and random streams, for every agent and technique it runs — and the
loop falls back to Python where it must: configurations without a kernel, classes that
override a rule without declaring it, instances whose rule is replaced."""

from __future__ import annotations

import time

import numpy as np
import pytest
from omegaconf import OmegaConf

from dbql_cli.agents import DQN
from dbql_cli.agents.base import LOOP_RULES
from dbql_cli.compiled_steps import _sample_outcome
from dbql_cli.compose import compose_config
from dbql_cli.envs.registry import load_model
from dbql_cli.exploration.egreedy import EGreedy
from dbql_cli.train import Stepper, Trainer

#: (overrides, episodes): each agent and technique the kernel runs, on small models
CELLS = {
    "dbql-egreedy": (["env=gridworld", "agent=dbql"], 60),
    "dbql_dp2-egreedy": (["env=cdrive2", "agent=dbql_dp", "n=2"], 60),
    "dbql_m2-egreedy": (["env=cdrive2", "agent=dbql_m", "n=2"], 60),
    "dqn-egreedy": (["env=cdrive2", "agent=dqn"], 80),
    "dqn-unmasked": (["env=cdrive2", "agent=dqn", "agent.mask=false", "env.invalid_action_reward=-3"], 60),
    "dbql-noisynet": (["env=gridworld", "agent=dbql", "exploration=noisynet"], 40),
    "dbql-icm": (["env=gridworld", "agent=dbql", "exploration=icm"], 40),
    "dqn-rnd": (["env=cdrive2", "agent=dqn", "exploration=rnd"], 40),
    "dbql-goexplore_icm": (
        ["env=gridworld", "agent=dbql", "exploration=goexplore_icm", "exploration.min_size=5"],
        60,
    ),
    "dbql-goexplore_rnd-random-start": (
        ["env=racetrack", "env.track=tiny", "env.start=any_road", "agent=dbql", "exploration=goexplore_rnd"],
        100,
    ),
}


def trainer(overrides: list[str], tmp_path, compiled: bool) -> Trainer:
    decay = [] if "exploration=noisynet" in overrides else ["exploration.decay=0.95"]  # ε soon low
    loop = [] if compiled else ["train.compiled_loop=false"]
    obj, cfg = compose_config([*overrides, *decay, *loop, "seed=3", "train.progress=none"])
    return Trainer(obj, tmp_path, env_dict=OmegaConf.to_container(cfg.env, resolve=True))


def train(t: Trainer, episodes: int) -> list[tuple]:
    """The episodes' rows without the wall clock (column 10)."""
    t.started = time.perf_counter()
    return [row[:9] + row[10:] for row in (t.run_episode() for _ in range(episodes))]


def streams(t: Trainer) -> list:
    return [t.streams.env.bit_generator.state, t.streams.explore.bit_generator.state,
            t.streams.replay.bit_generator.state]  # fmt: skip


@pytest.mark.parametrize("cell", sorted(CELLS))
def test_compiled_loop_equals_the_python_loop(cell, tmp_path):
    overrides, episodes = CELLS[cell]
    fast, slow = trainer(overrides, tmp_path / "fast", True), trainer(overrides, tmp_path / "slow", False)
    assert fast.compiled_steps is not None and slow.compiled_steps is None
    assert (
        fast.implementation["decision_loop"] == "numba" and slow.implementation["decision_loop"] == "python"
    )
    rows_fast, rows_slow = train(fast, episodes), train(slow, episodes)
    assert rows_fast == rows_slow
    assert fast.global_step > 10 * fast.agent.cfg.learn_every  # the runs learned
    # what actually decided (Go-Explore's returns stay in Python)
    kernel, python = fast.decisions
    assert kernel > 0 and (python == 0 or "goexplore" in cell)
    assert fast.implementations()["decision_loop"] == ("numba+python" if python else "numba")
    assert slow.implementations()["decision_loop"] == "python"
    assert streams(fast) == streams(slow)
    for which in ("online", "target"):
        pf, ps = fast.agent.learner.parameters(which), slow.agent.learner.parameters(which)
        assert all(np.array_equal(pf[k], ps[k]) for k in pf), which
    bf, bs = fast.agent.buffer, slow.agent.buffer
    assert (bf.pos, bf.size) == (bs.pos, bs.size)
    for name in bf.data:
        assert np.array_equal(bf.data[name], bs.data[name]), name
    ef, es = fast.exploration.state_dict(), slow.exploration.state_dict()
    assert repr(ef) == repr(es)  # pending batch, archive arrays, module weights, counts


def test_an_episode_that_learns_and_updates_between_decisions_keeps_its_order(tmp_path):
    """learn_every ≠ update_every: learning steps and curiosity updates fall on different
    decisions, and each stop of the kernel hands over to the right one."""
    overrides = [
        "env=gridworld",
        "agent=dbql",
        "exploration=icm",
        "agent.learn_every=7",
        "exploration.update_every=5",
    ]
    fast, slow = trainer(overrides, tmp_path / "fast", True), trainer(overrides, tmp_path / "slow", False)
    assert train(fast, 30) == train(slow, 30)
    assert repr(fast.exploration.state_dict()) == repr(slow.exploration.state_dict())


@pytest.mark.parametrize(
    "overrides",
    [
        ["agent=dbql_s", "n=2"],  # n-step windows
        ["agent=dbql", "train.backprop=torch"],
        ["agent=dbql", "train.compiled_loop=false"],
    ],
)
def test_agents_the_kernel_does_not_run_keep_the_python_loop(overrides, tmp_path):
    assert trainer(["env=gridworld", *overrides], tmp_path, True).compiled_steps is None


def test_per_decision_noise_and_undeclared_rules_keep_the_python_loop(tmp_path):
    noisy = trainer(
        ["env=gridworld", "exploration=noisynet", "exploration.resample=decision"], tmp_path / "a", True
    )
    assert noisy.exploration.compiled_plan() is None
    t = trainer(["env=cdrive2", "agent=dqn"], tmp_path / "b", True)
    agent, technique = t.agent, t.exploration
    assert agent.compiled_acting() is not None and technique.compiled_plan() is not None

    class Greedier(DQN):  # overrides a loop rule without declaring it
        def greedy_action(self, state: int) -> int:
            return 0

    class Declared(DQN):  # overrides one and declares that the kernel reproduces it
        compiled_rules = LOOP_RULES

        def can_learn(self, global_step: int) -> bool:
            return super().can_learn(global_step)

    class Forgetful(DQN):
        def remember(self, *transition) -> None:
            pass

    assert (
        Greedier.compiled_rules == ()
        and Forgetful.compiled_rules == ()
        and Declared.compiled_rules == LOOP_RULES
    )
    for kind in (Greedier, Forgetful):
        agent.__class__ = kind
        assert agent.compiled_acting() is None, kind
    agent.__class__ = Declared
    assert agent.compiled_acting() is not None
    agent.__class__ = DQN
    agent.action_mask = lambda state: np.ones(agent.model.num_actions, dtype=bool)  # an instance's own rule
    assert agent.compiled_acting() is None
    technique.select_action = lambda agent, state: 0
    assert technique.compiled_plan() is None

    class Lazy(EGreedy):
        def random_action(self, state, agent=None):
            return 0

    assert Lazy.compiled_rules == ()

    class Slippery(Stepper):  # another environment step: the kernel would bypass it
        def step(self, state: int, action: int) -> tuple[int, float]:
            return super().step(state, action)

    assert Stepper.compiled and not Slippery.compiled
    # a Trainer whose agent cannot be reproduced runs the Python loop
    agent.__dict__.pop("action_mask")
    agent.__class__ = Greedier
    assert t.implementations()["decision_loop"] == "numba"  # built before the change ...
    rebuilt = trainer(["env=cdrive2", "agent=dqn"], tmp_path / "c", True)
    rebuilt.agent.__class__ = Greedier
    from dbql_cli.compiled_steps import CompiledSteps

    assert (
        CompiledSteps.build(
            rebuilt.model, rebuilt.streams.env, rebuilt.streams.explore, rebuilt.agent, -100.0, 100
        )
        is None
    )


def test_outcome_sampling_equals_bisect_on_the_model():
    model = load_model("cdrive2")
    cum, ptr = model.outcome_cum, model.pair_ptr
    rng = np.random.default_rng(0)
    multi = np.flatnonzero(np.diff(ptr) > 1)
    assert multi.size > 0
    for p in multi[:200]:
        for u in [0.0, *rng.random(20), np.nextafter(1.0, 0.0)]:
            expected = min(int(np.searchsorted(cum, p + u, side="right")), int(ptr[p + 1]) - 1)
            assert _sample_outcome(p, u, ptr, cum) == expected
