"""docs/extending.md's worked examples, run as written.

Every block of the page marked ``<!-- example: NAME -->`` is used here: Python blocks are
executed as modules of the package they belong to (their relative imports resolve there),
YAML blocks are written into a temporary config directory on Hydra's search path, and the
results are registered for one test (monkeypatched registries, a ConfigStore entry) and
trained through :func:`dbql_cli.jobs.train_in_process` under ``train.backprop=numba`` and
``torch``. The Double DQN example must also be the package's module, and the registry
snippets lines of the package's files.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import re
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from conftest import model_file
from hydra.core.config_store import ConfigStore

from dbql_cli import cli
from dbql_cli import config as schema
from dbql_cli.agents import AGENT_CLASSES
from dbql_cli.agents.base import LOOP_RULES
from dbql_cli.agents.ddqn import DoubleDQN
from dbql_cli.compose import compose_config
from dbql_cli.envs import registry
from dbql_cli.envs.generators import GENERATORS
from dbql_cli.envs.optimal import optimal_value
from dbql_cli.errors import DbqlError
from dbql_cli.exploration import EXPLORATION_CLASSES
from dbql_cli.jobs import train_in_process
from dbql_cli.nn.learner import Regression

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "docs" / "extending.md"
BLOCK = re.compile(r"<!-- example: (\S+) -->\n```(\w+)\n(.*?)```", re.S)
BACKPROPS = ("numba", "torch")


def examples() -> dict[str, str]:
    found: dict[str, str] = {}
    for name, _lang, body in BLOCK.findall(DOC.read_text(encoding="utf-8")):
        assert name not in found, f"docs/extending.md has two examples named {name!r}"
        found[name] = body
    return found


def example(name: str) -> str:
    blocks = examples()
    if name not in blocks:
        pytest.fail(f"docs/extending.md has no example {name!r}; it has: {', '.join(blocks)}")
    return blocks[name]


def run_example(name: str, package: str, namespace: dict[str, Any] | None = None) -> dict[str, Any]:
    """Execute a Python example as a module of ``package`` (or in ``namespace``)."""
    ns = namespace if namespace is not None else {}
    ns.setdefault("__name__", f"{package}._doc_{name.replace('-', '_')}")
    ns.setdefault("__package__", package)
    exec(compile(example(name), f"docs/extending.md[{name}]", "exec", dont_inherit=True), ns)
    return ns


def write_yaml(conf: Path, group: str, name: str, example_name: str) -> None:
    path = conf / group / f"{name}.yaml"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(example(example_name), encoding="utf-8")


def searchpath(conf: Path) -> str:
    return f"hydra.searchpath=['file://{conf}']"


def episodes(run_dir: Path) -> list[tuple[str, str, str]]:
    with open(run_dir / "episodes.csv", newline="") as f:
        return [(row["return"], row["length"], row["goal"]) for row in csv.DictReader(f)]


def doc_implementation(backprop: str) -> dict[str, str]:
    """The ``implementation`` entry of summary.json that the page states for ddqn."""
    text = DOC.read_text(encoding="utf-8")
    pattern = r'"implementation": (\{[^}]*\})' if backprop == "numba" else r"Under `torch`: `(\{[^}]*\})"
    match = re.search(pattern, text.replace("\n", " "))
    assert match, f"docs/extending.md states no implementation for {backprop}"
    return json.loads(match.group(1))


# -- an agent: Double DQN ---------------------------------------------------------------------


def test_ddqn_example_is_the_package_code():
    assert example("ddqn") == (REPO / "dbql_cli" / "agents" / "ddqn.py").read_text(encoding="utf-8")
    assert example("ddqn-yaml") == (REPO / "conf" / "agent" / "ddqn.yaml").read_text(encoding="utf-8")
    config_py = (REPO / "dbql_cli" / "config.py").read_text(encoding="utf-8")
    assert example("ddqn-config") in config_py
    for snippet, path in (("ddqn-registry", "agents/__init__.py"), ("ddqn-config-registry", "config.py")):
        lines = set((REPO / "dbql_cli" / path).read_text(encoding="utf-8").splitlines())
        missing = [x for x in example(snippet).splitlines() if x.strip() != "..." and x not in lines]
        assert not missing, f"{snippet}: not lines of dbql_cli/{path}: {missing}"
    with pytest.raises(DbqlError, match=r"invalid value n=2 for agent=ddqn; allowed: 1"):
        compose_config(["env=cdrive2", "agent=ddqn", "n=2"])


@pytest.mark.parametrize("backprop", BACKPROPS)
def test_ddqn_example_target(backprop):
    """The example's target is r + γ·Q_θ'(s', argmax_a Q_θ(s', a)) (masked or not; r after
    termination or in a state without actions), not DQN's max."""
    cls = run_example("ddqn", "dbql_cli.agents")["DoubleDQN"]
    model = registry.load_model("cdrive2")
    rng = np.random.default_rng(3)
    states = rng.integers(model.num_states, size=200)
    rewards, done = rng.normal(size=states.size), rng.random(states.size) < 0.2
    for masked in (True, False):
        agent = cls(schema.DDQNConfig(mask=masked), model, 1, np.random.default_rng(1), backprop=backprop)
        for _ in range(5):  # online ≠ target
            agent.learner.fit([Regression(states[:25], rng.normal(size=25) * 50, states[:25] % 3)])
        x = agent.features_of(states)
        q_online = agent.learner.outputs(x, "online").astype(np.float64)
        q_target = agent.learner.outputs(x, "target").astype(np.float64)
        masks = model.masks(states) if masked else np.ones_like(model.masks(states))
        expected = rewards.copy()
        for i in range(states.size):
            if not done[i] and masks[i].any():
                best = max(np.flatnonzero(masks[i]), key=lambda a, i=i: (q_online[i, a], -a))
                expected[i] += agent.gamma * q_target[i, best]
        got = agent.target_values(rewards, states, done)
        np.testing.assert_allclose(got, expected, rtol=1e-6, atol=1e-6)
        dqn_target = super(cls, agent).target_values(rewards, states, done)
        assert np.abs(got - dqn_target).max() > 1e-3  # the test tells Double DQN from DQN
        assert agent.implementations()["target"] == "reference"


@pytest.mark.parametrize("backprop", BACKPROPS)
def test_ddqn_example_trains(backprop, monkeypatch, tmp_path):
    monkeypatch.setitem(AGENT_CLASSES, "ddqn", run_example("ddqn", "dbql_cli.agents")["DoubleDQN"])
    overrides = ["env=cdrive2", "agent=ddqn", "train.episodes=10", f"train.backprop={backprop}"]
    summary = train_in_process(overrides, tmp_path / "run")
    assert summary["status"] == "complete" and summary["episodes"] == 10
    assert summary["implementation"] == doc_implementation(backprop)
    timers = json.loads((tmp_path / "run" / "timers.json").read_text())
    assert timers["counts"]["learning_step"] > 0
    if backprop == "numba":  # "a seed gives the same episodes in both [loops]"
        train_in_process([*overrides, "train.compiled_loop=false"], tmp_path / "python")
        assert episodes(tmp_path / "python") == episodes(tmp_path / "run")


def test_warm_ddqn_example_runs_the_python_loop(monkeypatch, tmp_path):
    cls = run_example("warm-ddqn", "dbql_cli.agents")["WarmDDQN"]
    assert DoubleDQN.compiled_rules == LOOP_RULES and cls.compiled_rules == ()
    monkeypatch.setitem(AGENT_CLASSES, "ddqn", cls)
    summary = train_in_process(["env=cdrive2", "agent=ddqn", "train.steps=300"], tmp_path / "run")
    assert summary["implementation"]["decision_loop"] == "python"
    counts = json.loads((tmp_path / "run" / "timers.json").read_text())["counts"]
    # learn_every = 20, batch_size = 25: a learning step at every 20th step from the 250th
    expected = sum(1 for t in range(250, summary["global_step"] + 1) if t % 20 == 0)
    assert expected > 0 and counts.get("learning_step", 0) == expected


# -- an exploration technique: Boltzmann --------------------------------------------------------


def boltzmann_classes() -> tuple[type, type]:
    technique = run_example("boltzmann", "dbql_cli.exploration")["Boltzmann"]
    ns = run_example("boltzmann-config", "dbql_cli", dict(vars(schema)))  # as if in config.py
    return technique, ns["BoltzmannConfig"]


@pytest.fixture
def boltzmann(monkeypatch, tmp_path):
    """The example registered as ``exploration=boltzmann`` for one test; yields the
    hydra.searchpath override of its config directory."""
    technique, config = boltzmann_classes()
    monkeypatch.setitem(EXPLORATION_CLASSES, "boltzmann", technique)
    monkeypatch.setitem(schema.EXPLORATIONS, "boltzmann", config)
    schema.register()  # what config.py does at import with every EXPLORATIONS entry
    write_yaml(tmp_path / "conf", "exploration", "boltzmann", "boltzmann-yaml")
    yield searchpath(tmp_path / "conf")
    del ConfigStore.instance().repo["schema"]["exploration"]["boltzmann.yaml"]


class FakeQAgent:
    kind, name = "q", "fake"
    q = np.array([1.0, 3.0, 0.0, 2.0, -1.0])
    mask = np.array([True, True, False, True, True])

    def q_values(self, states: np.ndarray, which: str = "online") -> np.ndarray:
        return np.tile(self.q, (len(states), 1))

    def action_mask(self, state: int) -> np.ndarray:
        return self.mask


def test_boltzmann_example_draws_the_softmax():
    technique, config = boltzmann_classes()
    cfg = config(start=2.0, end=0.5, decay=0.5)
    explore = technique(cfg, None, np.random.default_rng(0))
    agent = FakeQAgent()
    draws = np.array([explore.select_action(agent, 0) for _ in range(5_000)])
    logits = np.where(agent.mask, agent.q / 2.0, -np.inf)
    p = np.exp(logits - logits.max())
    frequencies = np.bincount(draws, minlength=agent.q.size) / draws.size
    assert frequencies[~agent.mask].sum() == 0
    np.testing.assert_allclose(frequencies, p / p.sum(), atol=0.03)
    for expected in (1.0, 0.5, 0.5):
        explore.end_episode()
        assert explore.temperature == expected
    again = technique(cfg, None, np.random.default_rng(0))
    again.load_state_dict(explore.state_dict())
    assert again.temperature == 0.5 and again.stats() == {"final_temperature": 0.5}
    agent.kind, agent.name = "value", "dbql"
    with pytest.raises(DbqlError, match=r"not agent=dbql; allowed: agent=dqn, ddqn"):
        explore.select_action(agent, 0)
    for bad in ({"start": 0.0}, {"decay": 1.5}):
        with pytest.raises(schema.ConfigError, match="allowed"):
            config(**bad)


@pytest.mark.parametrize("backprop", BACKPROPS)
def test_boltzmann_example_trains(backprop, boltzmann, tmp_path):
    overrides = ["env=cdrive2", "agent=dqn", "exploration=boltzmann", f"train.backprop={backprop}", boltzmann]
    summary = train_in_process([*overrides, "train.episodes=10"], tmp_path / "run")
    assert summary["status"] == "complete"
    assert summary["final_temperature"] == pytest.approx(10.0 * 0.99**10)  # the YAML's start, decay
    if backprop == "numba":  # resume: the saved temperature (state_dict) and streams continue
        train_in_process([*overrides, "train.episodes=5"], tmp_path / "resumed")
        again = train_in_process([*overrides, "train.episodes=10", "train.resume=true"], tmp_path / "resumed")
        assert again["final_temperature"] == summary["final_temperature"]
        assert episodes(tmp_path / "resumed") == episodes(tmp_path / "run")


def test_boltzmann_example_decides_in_python():
    technique, config = boltzmann_classes()
    assert technique.compiled_rules == ()
    assert technique(config(), None, np.random.default_rng(0)).compiled_plan() is None


def test_boltzmann_summary_names_the_python_loop(boltzmann, tmp_path):
    overrides = ["env=cdrive2", "agent=dqn", "exploration=boltzmann", "train.episodes=2", boltzmann]
    summary = train_in_process(overrides, tmp_path / "run")
    assert summary["implementation"]["decision_loop"] == "python"


def test_boltzmann_example_errors(boltzmann, tmp_path):
    with pytest.raises(
        DbqlError, match=re.escape("invalid value exploration.start=0.0; allowed: a number > 0")
    ):
        compose_config(["exploration=boltzmann", "exploration.start=0", boltzmann])
    with pytest.raises(DbqlError, match=r"needs Q-values, not agent=dbql; allowed: agent=dqn, ddqn"):
        train_in_process(["env=cdrive2", "agent=dbql", "exploration=boltzmann", boltzmann], tmp_path / "run")


# -- a model: a JANI file, a generator ---------------------------------------------------------


def test_jani_file_example(monkeypatch, tmp_path, capsys):
    models, conf = tmp_path / "models", tmp_path / "conf"
    models.mkdir()
    shutil.copy(model_file("cdrive.2.jani"), models / "mymodel.jani")
    monkeypatch.setenv("DBQL_MODEL_PATH", os.pathsep.join([str(models), os.environ["DBQL_MODEL_PATH"]]))
    write_yaml(conf, "env", "mymodel", "mymodel-yaml")
    reference = registry.load_model("cdrive2").info()
    # dbql models info mymodel.jani (before the yaml), and mymodel (the yaml in conf/env)
    assert registry.load_model("mymodel.jani").info() == reference
    monkeypatch.setattr(registry, "ENV_CONF_DIR", conf / "env")
    assert cli.main(["models", "info", "mymodel", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["env"] == "mymodel" and info["decision_states"] == reference["decision_states"]
    obj, _ = compose_config(["env=mymodel", searchpath(conf)])
    assert (obj.env.name, obj.env.file, obj.env.max_steps) == ("mymodel", "mymodel.jani", 100)
    summary = train_in_process(
        ["env=mymodel", "agent=dqn", "train.episodes=5", searchpath(conf)], tmp_path / "run"
    )
    assert summary["status"] == "complete" and summary["episodes"] == 5


def test_generator_example(monkeypatch, tmp_path):
    generate = run_example("walk", "dbql_cli.envs.generators")["generate"]
    monkeypatch.setitem(GENERATORS, "walk", generate)
    conf = tmp_path / "conf"
    write_yaml(conf, "env", "walk", "walk-yaml")
    for noise in (0.1, 0.2):
        obj, _ = compose_config(["env=walk", f"env.noise={noise}", searchpath(conf)])
        model = registry.build(obj.env).model
        info = model.info()
        assert (info["decision_states"], info["actions"], info["goal_states"]) == (8, 2, 1)
        for horizon in (4, 5, 8, 50):  # the best policy goes right: P[Binomial(H, 1 − noise) ≥ 5]
            p = sum(
                math.comb(horizon, k) * (1 - noise) ** k * noise ** (horizon - k)
                for k in range(5, horizon + 1)
            )
            assert optimal_value(model, "goal", horizon) == pytest.approx(p, abs=1e-12)
        assert optimal_value(model, "goal", None) == pytest.approx(1.0)
    assert dataclasses.asdict(obj.env)["actions"] == "label"
    obj, _ = compose_config(["env=walk", "env.actions=edge", searchpath(conf)])
    assert registry.build(obj.env).model.num_actions == 3  # "by edge: 3"
    with pytest.raises(DbqlError, match=r"allowed: a number in \(0, 1\)"):
        generate({"noise": 1.5})
    with pytest.raises(DbqlError, match=r"unknown walk option\(s\) track; allowed: noise"):
        generate({"track": "x.track"})
    summary = train_in_process(
        ["env=walk", "agent=dbql", "env.noise=0.2", "train.episodes=10", searchpath(conf)], tmp_path / "run"
    )
    assert summary["status"] == "complete" and summary["episodes"] == 10
