"""Structured configs of ``dbql run`` (schemas of ``conf/``), validated at start-up: types by
OmegaConf while Hydra composes, ranges by :func:`check` in each ``__post_init__``, each
failure a one-line :class:`ConfigError` naming the key and its allowed values.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, OmegaConf

from .errors import DbqlError


class ConfigError(DbqlError, ValueError):
    """An invalid config value (one line: key, value, allowed values)."""


@dataclasses.dataclass(frozen=True)
class Rule:
    """A predicate on a field's value and the phrase that describes the allowed values."""

    ok: Any
    allowed: str


def at_least(lo: float, kind: str = "an integer") -> Rule:
    return Rule(lambda v: v >= lo, f"{kind} >= {lo:g}")


POSITIVE = Rule(lambda v: v > 0, "a number > 0")
UNIT = Rule(lambda v: 0.0 <= v <= 1.0, "a number in [0, 1]")
UNIT_OPEN = Rule(lambda v: 0.0 < v <= 1.0, "a number in (0, 1]")


def one_of(*values: str) -> Rule:
    return Rule(lambda v: v in values, ", ".join(values))


def field(default: Any = MISSING, rule: Rule | None = None, **kwargs: Any) -> Any:
    """A dataclass field with a range rule (``None`` values are always allowed for Optional)."""
    if isinstance(default, list):
        return dataclasses.field(default_factory=lambda: list(default), metadata={"rule": rule}, **kwargs)
    return dataclasses.field(default=default, metadata={"rule": rule}, **kwargs)


def check(obj: Any, prefix: str) -> None:
    """Raise :class:`ConfigError` for the first field of ``obj`` that breaks its rule."""
    for f in dataclasses.fields(obj):
        rule = f.metadata.get("rule")
        value = getattr(obj, f.name)
        if rule is None or value is None or (isinstance(value, str) and value.startswith("${")):
            continue  # None: an Optional left unset; "${…}": resolved later
        values = value if isinstance(value, list) else [value]
        if not all(rule.ok(v) for v in values):
            key = f"{prefix}.{f.name}" if prefix else f.name
            raise ConfigError(f"invalid value {key}={value!r}; allowed: {rule.allowed}")


def allowed_values(full_key: str) -> str | None:
    """The allowed-values phrase of a dotted key (for type errors found by OmegaConf)."""
    f = schema_field(full_key)
    if f is None:
        return None
    rule = f.metadata.get("rule")
    return rule.allowed if rule else _type_phrase(f.type)


TYPE_PHRASES = {
    "dict": "a mapping",
    "int": "an integer",
    "float": "a number",
    "bool": "true or false",
    "str": "a string",
}


def _type_phrase(annotation: Any) -> str:
    text = str(annotation)
    for key, phrase in TYPE_PHRASES.items():
        if re.search(rf"\b{key}\b", text):
            return phrase + (" or null" if "Optional" in text else "")
    return text


BACKENDS = ("auto", "compiled", "onthefly")
ACTION_MODES = ("edge", "label")
OBSERVATION_MODES = ("global", "local", "all")


@dataclasses.dataclass
class EnvConfig:
    """A JANI model + reach-avoid property + semantics options (spec §2); ranges checked by
    ``envs.registry.validate``."""

    name: str = MISSING  # the env's name (run directories, reports)
    file: str | None = None  # a JANI file: a name on the model search path, or a path
    generator: str | None = None  # instead of a file: "racetrack", "gridworld"
    track: str | None = None  # racetrack generator: ASCII track file
    # generators: probability that a move/acceleration fails
    noise: float | None = field(None, Rule(lambda v: 0.0 <= v < 1.0, "a number in [0, 1)"))
    start: str | None = None  # racetrack generator: "start_cells" or "any_road"
    url: str | None = None  # download source of `file` (checked by sha256)
    sha256: str | None = None  # SHA-256 of the downloaded `file`
    property: str | None = None  # None: the model's only property
    automaton: str | None = None  # controlled automaton; None: the only one
    # values of the model's undefined constants, e.g. {delay: 3, deadline: 800}
    parameters: dict[str, Any] = dataclasses.field(default_factory=dict)
    # one action per edge of the controlled automaton (MoGym's) or per label
    actions: str = field("edge", one_of(*ACTION_MODES))
    observations: str = field("global", one_of(*OBSERVATION_MODES))  # which variables are observed
    goal_reward: float = 100.0  # reward on reaching the goal
    bad_reward: float = -20.0  # reward on any other terminal state
    # of an unavailable action (dqn with agent.mask=false; momba.gym's default is -100)
    invalid_action_reward: float = -100.0
    max_steps: int = field(100, at_least(1))  # T: decisions per episode before truncation
    # compiled arrays or the momba engine on the fly; auto: compiled up to state_limit
    backend: str = field("auto", one_of(*BACKENDS))
    state_limit: int = field(5_000_000, at_least(1))  # auto: compile up to this many decision states
    gym_id: str | None = None  # registers gymnasium.make(gym_id) for this env


@dataclasses.dataclass
class AgentConfig:
    """Hyperparameters shared by all agents; defaults from the thesis §9.1 (``conf/agent/*.yaml``
    state only what differs from here)."""

    name: str = MISSING  # the agent (the agent group's option)
    gamma: float = field(0.99, UNIT)  # discount factor γ
    lr: float = field(0.005, POSITIVE)  # Adam's learning rate
    tau: float = field(0.005, UNIT_OPEN)  # soft update θ' ← τθ + (1−τ)θ'
    learn_every: int = field(20, at_least(1))  # C: environment steps between learning steps
    buffer_capacity: int = field(1_000_000, at_least(1))  # replay buffer size (transitions)
    batch_size: int = field(25, at_least(1))  # transitions per learning step
    learning_starts: int = field(0, at_least(0))  # steps before the first learning step
    hidden: list[int] = field([64, 64], at_least(1))  # widths of the network's hidden layers

    def __post_init__(self) -> None:
        check(self, "agent")


@dataclasses.dataclass
class DQNConfig(AgentConfig):
    """``mask=false``: MoGym's DQN over all |A| actions, not the available ones (docs/baselines.md)."""

    name: str = "dqn"
    mask: bool = True  # false: act and bootstrap over all |A| actions (MoGym's DQN)


@dataclasses.dataclass
class DDQNConfig(DQNConfig):
    """Double DQN: DQN's settings; the target scores the online network's argmax with the
    target network."""

    name: str = "ddqn"


@dataclasses.dataclass
class DBQLSConfig(AgentConfig):
    """Sample updates; with n > 1 also the Rainbow n-step buffer (NBuffer)."""

    name: str = "dbql_s"


@dataclasses.dataclass
class DBQLConfig(AgentConfig):
    """Expected 1-step updates (= dbql_dp with n = 1)."""

    name: str = "dbql"


@dataclasses.dataclass
class DBQLDPConfig(AgentConfig):
    """Exact n-step expected updates by dynamic programming (thesis Alg. 3, fixed)."""

    name: str = "dbql_dp"


@dataclasses.dataclass
class DBQLMConfig(AgentConfig):
    """The matrix agent (spec §3.6, thesis Alg. 4); ``weighted=false``: plain path returns
    (overestimates); ``cache_mb`` bounds the path cache."""

    name: str = "dbql_m"
    weighted: bool = True  # false: plain path returns (overestimates)
    # bound of the path cache in MB
    cache_mb: float = field(512.0, Rule(lambda v: v >= 0, "a number >= 0 (0: no cache)"))


AGENTS: dict[str, type[AgentConfig]] = {
    "dqn": DQNConfig,
    "ddqn": DDQNConfig,
    "dbql_s": DBQLSConfig,
    "dbql": DBQLConfig,
    "dbql_dp": DBQLDPConfig,
    "dbql_m": DBQLMConfig,
}
#: Agents that only have a 1-step form.
ONE_STEP_AGENTS = ("dqn", "ddqn", "dbql")
VALUE_AGENTS = ("dbql_s", "dbql", "dbql_dp", "dbql_m")  # V(s) networks (exploration.separate_values)


@dataclasses.dataclass
class ExplorationConfig:
    name: str = MISSING  # the technique (the exploration group's option)

    def __post_init__(self) -> None:
        check(self, "exploration")


@dataclasses.dataclass
class EGreedyConfig(ExplorationConfig):
    """ε-greedy, ε multiplied by ``decay`` after every episode down to ``end``."""

    name: str = "egreedy"
    start: float = field(1.0, UNIT)  # ε of the first episode
    end: float = field(0.1, UNIT)  # the lowest ε
    decay: float = field(0.999, UNIT)  # ε's factor per episode


#: when the online network's acting noise is resampled: at each learning step (the thesis,
#: l. 348: "held constant in between learning"; the NoisyNet paper's DQN and Rainbow) or
#: before every decision
NOISE_RESAMPLING = ("learning_step", "decision")


@dataclasses.dataclass
class NoisyNetConfig(ExplorationConfig):
    """Factorized Gaussian noisy layers (Fortunato et al. 2018); no ε. σ0 = 0.5 as in the
    paper (many implementations use 0.1)."""

    name: str = "noisynet"
    sigma0: float = field(0.5, POSITIVE)  # initial noise scale σ0 (σ = σ0/√fan-in)
    # when the acting noise is resampled: at each learning step or before every decision
    resample: str = field("learning_step", one_of(*NOISE_RESAMPLING))


@dataclasses.dataclass
class CuriosityConfig(EGreedyConfig):
    """ε-greedy acting plus a curiosity bonus in every TD target (ICM, RND). The module is
    trained with one Adam step on each ``update_every`` consecutive observed transitions."""

    lr: float = field(0.005, POSITIVE)  # the module's Adam learning rate
    hidden: int = field(64, at_least(1))  # width of the module's hidden layers
    feature_dim: int = field(32, at_least(1))  # ICM: size of φ(s); RND: output size
    update_every: int = field(20, at_least(1))  # transitions per update (one batch)
    normalize: bool = False  # divide rewards by their running standard deviation
    # true: an intrinsic value network beside the extrinsic one, each with its own targets;
    # training acts on their sum, checkpoints and evaluation on the extrinsic value (value agents)
    separate_values: bool = False


@dataclasses.dataclass
class ICMConfig(CuriosityConfig):
    """Intrinsic Curiosity Module (Pathak et al. 2017): r_i = η/2·‖φ̂(s') − φ(s')‖²."""

    name: str = "icm"
    eta: float = field(1.0, POSITIVE)  # reward scale η
    beta: float = field(0.25, UNIT)  # loss = β·L_forward + (1 − β)·L_inverse


@dataclasses.dataclass
class RNDConfig(CuriosityConfig):
    """Random Network Distillation (Burda et al. 2019): r_i = scale·‖ĝ(s') − g(s')‖²."""

    name: str = "rnd"
    scale: float = field(1.0, at_least(0, "a number"))  # reward scale


@dataclasses.dataclass
class GoExploreFields:
    """Stochastic Go-Explore's archive (thesis Alg. 5), on top of the icm/rnd settings."""

    capacity: int = field(100_000, at_least(1))  # archive entries (trie nodes)
    min_size: int = field(50, at_least(1))  # P: explore directly while the archive holds fewer
    # Probability of returning at an episode's start; null: the ε-greedy ε (thesis Alg. 5).
    return_epsilon: float | None = field(None, UNIT)
    return_weight: float = field(0.01, at_least(0, "a number"))  # priority += w·max(B, 0)
    replay_penalty: float = field(0.0, at_least(0, "a number"))  # priority −= penalty·replays
    # true (the thesis): entries ending in a terminal state are return targets, the return
    # term is the entry's own return; false: they are not, the term is the best return
    # reached through the entry (docs/goexplore.md measures both).
    return_to_terminal: bool = True


@dataclasses.dataclass
class GoExploreICMConfig(GoExploreFields, ICMConfig):
    """Stochastic Go-Explore with ICM: the ``icm`` technique + a trajectory archive."""

    name: str = "goexplore_icm"


@dataclasses.dataclass
class GoExploreRNDConfig(GoExploreFields, RNDConfig):
    """Stochastic Go-Explore with RND: the ``rnd`` technique + a trajectory archive."""

    name: str = "goexplore_rnd"


EXPLORATIONS: dict[str, type[ExplorationConfig]] = {
    "egreedy": EGreedyConfig,
    "noisynet": NoisyNetConfig,
    "icm": ICMConfig,
    "rnd": RNDConfig,
    "goexplore_icm": GoExploreICMConfig,
    "goexplore_rnd": GoExploreRNDConfig,
}


OBJECTIVES = ("sma100_return", "sma100_goal", "mean_return")
PROGRESS_MODES = ("auto", "bar", "log", "none")
BACKPROP_MODES = ("numba", "torch")


@dataclasses.dataclass
class TrainConfig:
    """Budgets (the run stops at the first one reached, at an episode's end), checkpoint
    cadence, logging and the objective returned to sweepers."""

    episodes: int | None = field(10_000, at_least(1))  # budget: training episodes
    steps: int | None = field(None, at_least(1))  # budget: environment steps
    seconds: float | None = field(None, POSITIVE)  # budget: wall-clock seconds of training
    max_episode_steps: int = field("${env.max_steps}", at_least(1))  # T: decisions per episode
    checkpoint_every_episodes: int | None = field(500, at_least(1))  # a checkpoint every k episodes
    checkpoint_every_seconds: float | None = field(None, POSITIVE)  # a checkpoint every s seconds
    resume: bool = False  # continue the run in its directory (set by `dbql run --resume`)
    # the value returned to sweepers: mean return or goal rate of the last 100 episodes, or mean return
    objective: str = field("sma100_return", one_of(*OBJECTIVES))
    progress: str = field("auto", one_of(*PROGRESS_MODES))  # auto: a bar on a terminal, else log lines
    log_every_seconds: float = field(30.0, POSITIVE)  # seconds between progress log lines
    flush_every_seconds: float = field(2.0, POSITIVE)  # episodes.csv / timers.json rewrites
    # torch's and BLAS's threads: jobs run one per core, and these tiny products gain nothing
    torch_threads: int = field(1, at_least(1))
    # the learner's implementation (nn/learner.py): numba kernels where they apply, or torch
    backprop: str = field("numba", one_of(*BACKPROP_MODES))
    compiled_loop: bool = True  # the decisions between learning steps as one kernel where possible
    # float32 subnormals to zero (Adam's moments; torch: FTZ/DAZ): a mostly-zero gradient's
    # moment decays through the subnormals, where every operation is much slower
    flush_denormals: bool = True
    # seeds run one after another in seed<k>/ of one job, the objective their mean (tuning:
    # one lucky seed cannot win); None: one run with ``seed``
    seeds: list[int] | None = field(None, at_least(0))

    def __post_init__(self) -> None:
        check(self, "train")
        if self.episodes is None and self.steps is None and self.seconds is None:
            raise ConfigError("no budget: set at least one of train.episodes, train.steps, train.seconds")


@dataclasses.dataclass
class DsmcConfig:
    """With ``every_checkpoint``: evaluate each checkpoint during training (for sweeps),
    with these options (the defaults of ``dbql dsmc``; its own flags apply to later calls)."""

    every_checkpoint: bool = False  # true: evaluate each checkpoint during training
    method: str = field("both", one_of("exact", "smc", "both"))  # exact, statistical (smc) or both
    eps_grp: float = field(0.01, POSITIVE)  # smc: half-width ε of the goal probability's interval
    eps_return: float | None = field(1.0, POSITIVE)  # smc: half-width ε of the return's interval
    # smc: error probability δ of the intervals
    delta: float = field(0.05, Rule(lambda v: 0.0 < v < 1.0, "a number in (0, 1)"))
    horizons: list[Any] | None = None  # ints or "inf"; None: the step limit T and unbounded
    sequential: bool = False  # smc: stop early once the intervals are within ±ε
    seed: int = field(0, at_least(0))  # smc: seed of the sampled runs

    def __post_init__(self) -> None:
        check(self, "dsmc")


@dataclasses.dataclass
class LoggerConfig:
    """Trackers (``logger=[csv,tensorboard]``, docs/tracking.md), each option of ``conf/logger/``
    setting its own flag; the CSV/JSON files of the run directory are always written."""

    csv: bool = True  # episodes.csv, timers.json, summary.json (always written; the flag is informative)
    tensorboard: bool = False  # event files in <run dir>/tb/
    mlflow: bool = False  # one MLflow run per dbql run (the ``mlflow`` extra)
    tracking_uri: str | None = None  # MLflow server or store; None: mlruns/ beside outputs/
    experiment: str | None = None  # MLflow experiment; None: the multirun's directory, or "dbql"
    flush_every_seconds: float = field(5.0, POSITIVE)  # MLflow: metrics are sent in batches
    background: bool = True  # trackers write from a child process (fork), not the training loop
    # log every k-th episode (SMA-100 over all of them); None: TensorBoard 1, MLflow 100
    every_episodes: int | None = field(None, at_least(1))

    def __post_init__(self) -> None:
        check(self, "logger")


@dataclasses.dataclass
class ExperimentConfig:
    """A preset of ``conf/experiment/`` (docs/reproduce.md): ``scale`` multiplies its budgets
    (:func:`scaled`); with ``allow_mixed`` its cells may run a part on different implementations."""

    name: str | None = None  # the preset's name (set by the preset)
    scale: float = field(1.0, POSITIVE)  # multiplies the preset's budgets (0.05: a 5 % smoke run)
    allow_mixed: bool = False  # true: a cell may run a part on a different implementation

    def __post_init__(self) -> None:
        check(self, "experiment")


@dataclasses.dataclass
class Config:
    env: EnvConfig = MISSING  # the model (group env)
    agent: AgentConfig = MISSING  # the learner (group agent)
    exploration: ExplorationConfig = MISSING  # the exploration technique (group exploration)
    n: int = field(1, at_least(1))  # n-step parameter (dbql_dp, dbql_s, dbql_m); dqn, ddqn, dbql: 1
    seed: int = field(1, at_least(0))  # seeds Python, NumPy, torch and the env
    train: TrainConfig = dataclasses.field(default_factory=TrainConfig)  # budgets, checkpoints, logging
    dsmc: DsmcConfig = dataclasses.field(default_factory=DsmcConfig)  # evaluation during training
    experiment: ExperimentConfig = dataclasses.field(default_factory=ExperimentConfig)  # the preset's knobs
    # trackers beside the CSV/JSON files (group logger)
    logger: LoggerConfig = dataclasses.field(default_factory=LoggerConfig)

    def __post_init__(self) -> None:
        check(self, "")
        if self.agent.name in ONE_STEP_AGENTS and self.n != 1:
            alt = " (use agent=dbql_dp for n-step expected updates)" if self.agent.name == "dbql" else ""
            raise ConfigError(f"invalid value n={self.n} for agent={self.agent.name}; allowed: 1{alt}")
        if getattr(self.exploration, "separate_values", False) and self.agent.name not in VALUE_AGENTS:
            raise ConfigError(
                f"exploration.separate_values=true needs a value agent, not agent={self.agent.name}; "
                f"allowed: {', '.join(VALUE_AGENTS)}"
            )


#: Each section's schemas (agent, exploration: every choice's), for keys such as ``agent.mask``.
SECTIONS: dict[str, list[type]] = {
    "env": [EnvConfig],
    "agent": list(AGENTS.values()),
    "exploration": list(EXPLORATIONS.values()),
    "train": [TrainConfig],
    "dsmc": [DsmcConfig],
    "experiment": [ExperimentConfig],
    "logger": [LoggerConfig],
}


def schema_field(full_key: str) -> dataclasses.Field | None:
    """The schema field of a dotted key (``agent.mask``: any agent's; ``seed``: the root's), or None."""
    head, _, rest = full_key.partition(".")
    classes, name = (SECTIONS.get(head, []), rest) if rest else ([Config], head)
    return next((f for cls in classes for f in dataclasses.fields(cls) if f.name == name), None)


def scaled(value: Any, scale: Any) -> int | float:
    """``${scaled:VALUE,${experiment.scale}}``: a preset's budget times the scale knob
    (integers stay integers, at least 1; seconds stay seconds)."""
    try:
        factor = float(scale)
    except (TypeError, ValueError):
        factor = math.nan
    if not factor > 0 or math.isinf(factor):
        raise ConfigError(f"invalid value experiment.scale={scale!r}; allowed: a number > 0")
    if isinstance(value, bool) or not isinstance(value, (int, float)):
        raise ConfigError(f"scaled: expected a number to scale, got {value!r}")
    if isinstance(value, int):
        return max(1, round(value * factor))
    return float(value) * factor


def register() -> None:
    """Put the schemas into Hydra's ConfigStore (``conf/`` files extend them) and the
    presets' ``scaled`` resolver into OmegaConf."""
    if not OmegaConf.has_resolver("scaled"):
        OmegaConf.register_new_resolver("scaled", scaled)
    if not OmegaConf.has_resolver("offset"):  # job numbers of a resumed Optuna study (tuning.py)
        OmegaConf.register_new_resolver("offset", lambda num, offset: int(num) + int(offset))
    cs = ConfigStore.instance()
    cs.store(name="dbql_schema", node=Config)
    for name, node in AGENTS.items():
        cs.store(group="schema/agent", name=name, node=node)
    for name, node in EXPLORATIONS.items():
        cs.store(group="schema/exploration", name=name, node=node)
