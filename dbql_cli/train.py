"""The training loop (spec §5, thesis Alg. 1): budgets, checkpoints, logs, timers, resume.
The run directory (docs/run-directory.md) is written atomically; ``wall_time`` counts
training only, file writes (``io``) and DSMC during training (``dsmc``) are timed apart.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import math
import random
import signal
import sys
import tempfile
import threading
import time
from collections.abc import Iterator
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np
from threadpoolctl import threadpool_limits

from .agents import Agent, build_agent
from .agents.base import DIAGNOSTICS
from .atomic import atomic_write_text
from .compiled_steps import LEARN, PYTHON, UPDATE, CompiledSteps
from .config import Config
from .envs import registry
from .errors import DbqlError
from .exploration import Exploration, build_exploration
from .logger import Trackers
from .nn.checkpoint import checkpoint_name, make_checkpoint, save_checkpoint
from .nn.kernels import kernel_cpu
from .paths import run_label
from .snapshot import AppendOnly, SnapshotStore
from .timers import Timers

#: Packages whose version decides a run's float bits, with the CPU (summary.json ``versions``).
VERSIONED = ("dbql", "numpy", "numba", "llvmlite", "torch")

log = logging.getLogger("dbql.train")

COLUMNS = (
    tuple(
        "episode global_step return length goal terminated truncated epsilon intrinsic_reward wall_time"
        " returned return_length derailed".split()
    )
    + DIAGNOSTICS
)
#: the values of columns that rows of older snapshots lack (Go-Explore's, the diagnostics)
_MISSING = (False, 0, False) + (math.nan,) * (len(DIAGNOSTICS) - 1) + (0,)
SNAPSHOT = Path("resume") / "state.pt"  # the snapshot's manifest (snapshot.py)


def format_row(row: tuple) -> str:
    ep, step, ret, length, goal, term, trunc, eps, intr, wall, returned, ret_len, derailed = row[:13]
    *diagnostics, fill = row[13:]
    learned = ",".join("" if math.isnan(v) else f"{v:.6g}" for v in diagnostics)  # empty: no learning step
    return (
        f"{ep},{step},{ret:.10g},{length},{goal:d},{term:d},{trunc:d},{eps:.6g},{intr:.6g},{wall:.3f},"
        f"{returned:d},{ret_len},{derailed:d},{learned},{fill}\n"
    )


class Streams:
    """Independent streams from the seed (env, exploration, replay, initial weights), so that
    e.g. greedy decisions do not shift the env's draws; nothing draws from torch's."""

    SAVED = ("env", "explore", "replay")  # ``networks`` is saved by the learner drawing from it

    def __init__(self, seed: int) -> None:
        random.seed(seed)
        np.random.seed(seed % 2**32)
        streams = np.random.SeedSequence(seed).spawn(4)
        self.env, self.explore, self.replay, self.networks = map(np.random.default_rng, streams)

    def state_dict(self) -> dict[str, Any]:
        generators = {name: getattr(self, name).bit_generator.state for name in self.SAVED}
        return {**generators, "python": random.getstate(), "numpy": np.random.get_state()}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        for name in self.SAVED:
            getattr(self, name).bit_generator.state = state[name]
        random.setstate(state["python"])
        np.random.set_state(state["numpy"])


class Stepper:
    """Scalar reset/step on a model. An unavailable action (dqn with ``agent.mask=false``) keeps
    the state, gives ``invalid_action_reward`` and draws nothing, as in momba.gym. The compiled
    loop reproduces :meth:`step` and :meth:`is_terminal`; a subclass overriding either does not."""

    compiled = True

    def __init_subclass__(cls, **kwargs: Any) -> None:
        super().__init_subclass__(**kwargs)
        if "compiled" not in cls.__dict__ and ("step" in cls.__dict__ or "is_terminal" in cls.__dict__):
            cls.compiled = False

    def __init__(self, model: Any, rng: np.random.Generator, invalid_action_reward: float = -100.0) -> None:
        self.model, self.rng = model, rng
        self.invalid_action_reward = float(invalid_action_reward)
        self.fast = hasattr(model, "step_one")
        if self.fast:
            self._terminal, self._goal = model.scalar.terminal, model.scalar.goal

    def reset(self) -> int:
        if self.fast:
            return int(self.model.sample_initial_one(self.rng))
        return int(self.model.sample_initial(self.rng, 1)[0])

    def step(self, state: int, action: int) -> tuple[int, float]:
        if self.fast:
            try:  # (int, float) from the model's Python-list tables
                return self.model.step_one(state, action, self.rng)
            except ValueError:  # unavailable action (checked before any draw)
                return int(state), self.invalid_action_reward
        if not self.model.masks(np.asarray([state]))[0][int(action)]:
            return int(state), self.invalid_action_reward
        nxt, rew = self.model.step(np.asarray([state]), np.asarray([action]), self.rng)
        return int(nxt[0]), float(rew[0])

    def is_terminal(self, state: int) -> bool:
        return (
            bool(self._terminal[state]) if self.fast else bool(self.model.is_terminal(np.asarray([state]))[0])
        )

    def is_goal(self, state: int) -> bool:
        return bool(self._goal[state]) if self.fast else bool(self.model.is_goal(np.asarray([state]))[0])


class Progress:
    """A live status line on a terminal (``bar``), periodic log lines (``log``), or nothing."""

    def __init__(self, mode: str, budget: dict[str, float | None], log_every: float, label: str) -> None:
        if mode == "auto":
            mode = "bar" if sys.stderr.isatty() else "log"
        self.mode, self.budget, self.log_every, self.label = mode, budget, log_every, label
        self.last_draw = self.last_log = -math.inf
        self.origin = (0.0, 0, 0)  # (wall, episode, step) at start/resume

    def update(
        self, episode: int, step: int, wall: float, sma: float, eps: float, force: bool = False
    ) -> None:
        if self.mode == "none":
            return
        now = time.monotonic()
        interval = 0.1 if self.mode == "bar" else self.log_every
        if not force and now - (self.last_draw if self.mode == "bar" else self.last_log) < interval:
            return
        w0, e0, s0 = self.origin
        elapsed = max(wall - w0, 1e-9)
        eps_rate, step_rate = (episode - e0) / elapsed, (step - s0) / elapsed
        text = (
            f"{self.label} ep {episode}{'/' + str(self.budget['episodes']) if self.budget['episodes'] else ''}"
            f"  {eps_rate:.1f} ep/s  sma100 {sma:+.1f}  ε {eps:.3f}  ETA {self._eta(episode, step, wall, eps_rate, step_rate)}"
        )
        if self.mode == "bar":
            sys.stderr.write("\r" + text.ljust(100)[:120])
            sys.stderr.flush()
            self.last_draw = now
        else:
            log.info(text)
            self.last_log = now

    def _eta(self, episode: int, step: int, wall: float, eps_rate: float, step_rate: float) -> str:
        left = []
        if self.budget["episodes"] and eps_rate > 0:
            left.append((self.budget["episodes"] - episode) / eps_rate)
        if self.budget["steps"] and step_rate > 0:
            left.append((self.budget["steps"] - step) / step_rate)
        if self.budget["seconds"]:
            left.append(self.budget["seconds"] - wall)
        if not left:
            return "?"
        seconds = max(0, int(min(left)))
        if seconds >= 3600:
            return f"{seconds // 3600}h{seconds // 60 % 60:02d}m"
        return f"{seconds // 60}m{seconds % 60:02d}s"

    def close(self) -> None:
        if self.mode == "bar":
            sys.stderr.write("\n")
            sys.stderr.flush()


@contextlib.contextmanager
def graceful_stop() -> Iterator[dict[str, int]]:
    """First SIGINT/SIGTERM: finish the current episode, checkpoint, stop. Second: abort."""
    flag = {"signals": 0}
    if threading.current_thread() is not threading.main_thread():
        yield flag
        return

    def handler(signum: int, frame: Any) -> None:
        flag["signals"] += 1
        if flag["signals"] > 1:
            raise KeyboardInterrupt
        log.warning("stopping after this episode (interrupt again to abort)")

    previous = {s: signal.signal(s, handler) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        yield flag
    finally:
        for s, h in previous.items():
            signal.signal(s, h)


def planned_implementation(cfg: Config) -> dict[str, str]:
    """Which implementation a run of ``cfg`` would run each part on (before its first decision)."""
    with tempfile.TemporaryDirectory() as tmp:
        return Trainer(cfg, Path(tmp), env_dict={}).implementation


class Trainer:
    """One training run writing into ``run_dir``."""

    def __init__(
        self,
        cfg: Config,
        run_dir: Path,
        *,
        env_dict: dict[str, Any],
        config_text: str | None = None,
        progress: str | None = None,
    ) -> None:
        self.cfg, self.run_dir, self.env_dict, self.config_text = cfg, Path(run_dir), env_dict, config_text
        # OpenBLAS starts a thread per core: with a job per core extra threads only contend
        threadpool_limits(limits=cfg.train.torch_threads, user_api="blas")
        if cfg.train.backprop == "torch" or "torch" in sys.modules:
            import torch

            torch.set_num_threads(cfg.train.torch_threads)
            # per thread (FTZ/DAZ): set always, so a run does not inherit an earlier run's
            torch.set_flush_denormal(cfg.train.flush_denormals and cfg.train.backprop == "torch")
        self.model = registry.build(registry.validate(cfg.env)).model
        self.streams = Streams(cfg.seed)
        self.env = Stepper(self.model, self.streams.env, cfg.env.invalid_action_reward)
        self.timers = Timers()
        # Exploration first: it may ask the agent for noisy networks or give it a bonus.
        self.exploration: Exploration = build_exploration(
            cfg.exploration, self.model, self.streams.explore, self.timers, cfg.train.backprop
        )
        self.agent: Agent = build_agent(
            cfg.agent,
            self.model,
            cfg.n,
            self.streams.replay,
            timers=self.timers,
            noisy=self.exploration.noisy,
            sigma0=self.exploration.sigma0,
            bonus_fn=self.exploration.bonus_fn,
            backprop=cfg.train.backprop,
            net_rng=self.streams.networks,
            separate_values=getattr(cfg.exploration, "separate_values", False),
        )
        self.compiled_steps: CompiledSteps | None = None
        self.decisions = [0, 0]  # made by the compiled loop, by the Python loop
        if cfg.train.backprop == "numba" and cfg.train.compiled_loop and self.env.fast and self.env.compiled:
            self.compiled_steps = CompiledSteps.build(
                self.model, self.streams.env, self.streams.explore, self.agent,
                cfg.env.invalid_action_reward, cfg.train.max_episode_steps,
            )  # fmt: skip
        for adam in (
            self.agent.learner.adam,
            getattr(self.agent.intrinsic, "adam", None),
            getattr(getattr(self.exploration, "module", None), "adam", None),
        ):
            if adam is not None and hasattr(adam, "flush"):
                adam.flush = cfg.train.flush_denormals
        self.implementation = self.implementations()
        # constant for the process: read once, not at every summary.json write (~4 ms)
        self.platform = {
            "cpu": kernel_cpu(),
            "versions": {name: metadata.version(name) for name in VERSIONED},
        }
        if cfg.train.backprop == "numba":
            slow = {part: impl for part, impl in self.implementation.items() if impl != "numba"}
            if slow:
                log.info(
                    "train.backprop=numba: %s (no kernel for this configuration)",
                    ", ".join(f"{part} runs on {impl}" for part, impl in slow.items()),
                )
        self.rows: list[tuple] = []
        self.lines: list[str] = []
        self.episode = self.global_step = 0
        self.wall_offset = 0.0  # wall time before a resume
        self.last_checkpoint_wall = 0.0
        self.checkpoints: list[str] = []
        self.snapshots = SnapshotStore(self.run_dir / SNAPSHOT.parent, SNAPSHOT.name)
        self._off_clock_depth = 0
        self.trackers = Trackers()  # logger=[...]: opened by run()
        t = cfg.train
        self.progress = Progress(
            progress or t.progress,
            {"episodes": t.episodes, "steps": t.steps, "seconds": t.seconds},
            t.log_every_seconds,
            run_label(
                cfg.env.name,
                cfg.agent.name,
                cfg.exploration.name,
                cfg.n,
                cfg.seed,
                mask=getattr(cfg.agent, "mask", True),
                separate=getattr(cfg.exploration, "separate_values", False),
            ),  # fmt: skip
        )

    def implementations(self) -> dict[str, str]:
        """Which implementation ran each part (summary.json ``implementation``)."""
        parts = self.agent.implementations()
        module = getattr(self.exploration, "module", None)
        if module is not None:
            parts["curiosity"] = module.adam.implementation
        kernel, python = self.decisions
        if kernel + python == 0:
            parts["decision_loop"] = "numba" if self.compiled_steps is not None else "python"
        else:
            parts["decision_loop"] = "numba" if python == 0 else "python" if kernel == 0 else "numba+python"
        return parts

    def wall(self) -> float:
        return self.wall_offset + (time.perf_counter() - self.started)

    @contextlib.contextmanager
    def off_the_clock(self, section: str) -> Iterator[None]:
        """Time a block as ``section``, outside the run's wall clock; nested blocks count once."""
        self._off_clock_depth += 1
        started = time.perf_counter()
        try:
            yield
        finally:
            self._off_clock_depth -= 1
            if self._off_clock_depth == 0:
                seconds = time.perf_counter() - started
                self.wall_offset -= seconds
                self.timers.add(section, seconds)

    def write_logs(self, status: str) -> None:
        with self.off_the_clock("io"):
            for name, text in (
                ("episodes.csv", ",".join(COLUMNS) + "\n" + "".join(self.lines)),
                ("timers.json", json.dumps(self.timers.as_dict(self.agent.cache.as_dict()), indent=2) + "\n"),
                ("summary.json", json.dumps(self.summary(status), indent=2) + "\n"),
            ):
                atomic_write_text(self.run_dir / name, text)
        self.last_flush = time.monotonic()

    def summary(self, status: str) -> dict[str, Any]:
        returns = np.asarray([r[2] for r in self.rows], dtype=np.float64)
        goals = np.asarray([r[4] for r in self.rows], dtype=np.float64)
        stats = {
            "sma100_return": float(returns[-100:].mean()) if returns.size else None,
            "sma100_goal": float(goals[-100:].mean()) if goals.size else None,
            "mean_return": float(returns.mean()) if returns.size else None,
        }
        wall = self.rows[-1][9] if self.rows else 0.0
        return {
            "status": status,
            "episodes": self.episode,
            "global_step": self.global_step,
            "wall_time": wall,
            "objective": stats[self.cfg.train.objective],
            "objective_name": self.cfg.train.objective,
            **stats,
            "final_epsilon": self.exploration.epsilon,
            "episodes_per_second": self.episode / wall if wall > 0 else None,
            "checkpoints": len(self.checkpoints),
            "implementation": self.implementations(),
            **self.platform,
            **self.exploration.stats(),
            "io_seconds": self.timers.totals.get("io", 0.0),
            "dsmc_seconds": self.timers.totals.get("dsmc", 0.0),
        }

    def checkpoint(self) -> None:
        """Policy checkpoint (the contract) + resume snapshot (everything else), off the clock."""
        wall = self.rows[-1][9] if self.rows else self.wall()
        name = checkpoint_name(self.episode)
        with self.off_the_clock("io"):
            ckpt = make_checkpoint(
                episode=self.episode,
                global_step=self.global_step,
                wall_time=wall,
                agent=self.cfg.agent.name,
                network=self.agent.spec,
                gamma=self.agent.gamma,
                state=self.agent.learner.parameters("online"),
                feature_names=list(self.model.feature_names),
                env=self.env_dict,
                n=self.cfg.n,
                exploration=self.cfg.exploration.name,
                seed=self.cfg.seed,
            )
            save_checkpoint(self.run_dir / "checkpoints" / name, ckpt)
            if name not in self.checkpoints:
                self.checkpoints.append(name)
            self.snapshots.save(
                {
                    "episode": self.episode,
                    "global_step": self.global_step,
                    "wall_time": wall,
                    "last_checkpoint_wall": wall,
                    "agent": self.agent.state_dict(),
                    "exploration": self.exploration.state_dict(),
                    "streams": self.streams.state_dict(),
                    "timers": self.timers.state_dict(),
                    "decisions": list(self.decisions),
                    "rows": AppendOnly(self.rows),
                    "checkpoints": self.checkpoints,
                }
            )
        self.last_checkpoint_wall = wall
        if self.cfg.dsmc.every_checkpoint:
            self.trackers.dsmc(self.evaluate(self.run_dir / "checkpoints" / name))

    def evaluate(self, ckpt_path: Path) -> list[dict[str, Any]]:
        """DSMC of a fresh checkpoint (``dsmc.every_checkpoint``), off the clock."""
        from .dsmc.runner import evaluate_checkpoint

        with self.off_the_clock("dsmc"):
            self.write_logs("running")  # dsmc reads the run directory
            options = dataclasses.asdict(self.cfg.dsmc)
            return evaluate_checkpoint(self.run_dir, ckpt_path, options, model=self.model)

    def resume(self) -> bool:
        """Continue from the resume snapshot if there is one; False for a fresh run."""
        if not self.snapshots.exists():
            return False
        snap = self.snapshots.load()
        if "learner" not in snap.get("agent", {}):  # 0.1.0 kept torch modules and optimizers
            raise DbqlError(
                f"{self.run_dir}'s resume snapshot was written by dbql 0.1.0 (torch networks); "
                "resume it with that version (git tag v0.1.0) or start a new run"
            )
        self.agent.load_state_dict(snap["agent"])
        self.exploration.load_state_dict(snap["exploration"])
        self.streams.load_state_dict(snap["streams"])
        self.timers.load_state_dict(snap["timers"])
        self.decisions = [int(v) for v in snap.get("decisions", (0, 0))]
        # Rows of snapshots from before the Go-Explore or diagnostics columns get their defaults.
        self.rows = [tuple(r) + _MISSING[len(r) + len(_MISSING) - len(COLUMNS) :] for r in snap["rows"]]
        self.lines = [format_row(r) for r in self.rows]
        self.episode, self.global_step = int(snap["episode"]), int(snap["global_step"])
        self.wall_offset = self.last_checkpoint_wall = float(snap["wall_time"])
        self.checkpoints = list(snap["checkpoints"])
        log.info("resumed %s at episode %d (global step %d)", self.run_dir, self.episode, self.global_step)
        return True

    def budget_left(self) -> bool:
        t = self.cfg.train
        if t.episodes is not None and self.episode >= t.episodes:
            return False
        if t.steps is not None and self.global_step >= t.steps:
            return False
        return not (t.seconds is not None and self.rows and self.rows[-1][9] >= t.seconds)

    def checkpoint_due(self) -> bool:
        t = self.cfg.train
        if t.checkpoint_every_episodes and self.episode % t.checkpoint_every_episodes == 0:
            return True
        return bool(
            t.checkpoint_every_seconds
            and self.rows[-1][9] - self.last_checkpoint_wall >= t.checkpoint_every_seconds
        )

    def run_episode(self) -> tuple:
        """One episode (thesis Alg. 1 lines 5–21); returns its episodes.csv row."""
        env, agent, exploration, timers = self.env, self.agent, self.exploration, self.timers
        T, C = self.cfg.train.max_episode_steps, self.cfg.agent.learn_every
        started = time.perf_counter()
        s = env.reset()
        terminated = env.is_terminal(s)
        exploration.start_episode(s)
        epsilon = exploration.epsilon
        ret = intrinsic = acting = 0.0
        length = 0
        fast = self.compiled_steps
        while not terminated and length < T:
            t0 = time.perf_counter()
            plan = exploration.compiled_plan() if fast is not None else None
            if plan is not None:  # the decisions up to the next event in one kernel call
                s, ret, flags = fast.run(s, ret, length, self.global_step, plan)
                before = length
                length, self.global_step, _, _, pending, logged = fast.counters.tolist()
                self.decisions[0] += length - before
                exploration.compiled_steps_done(pending, logged, bool(flags & UPDATE))
                terminated = env.is_terminal(s)
                acting += time.perf_counter() - t0
                if flags & LEARN:
                    agent.learn()
                if not flags & PYTHON:
                    continue
                t0 = time.perf_counter()  # a state without choices: the Python step below
            a = exploration.select_action(agent, s)
            self.decisions[1] += 1
            s2, r = env.step(s, a)
            terminated = env.is_terminal(s2)
            agent.remember(s, a, r, s2, terminated)
            intrinsic += exploration.observe(s, a, r, s2, terminated)
            acting += time.perf_counter() - t0
            ret += r
            length += 1
            self.global_step += 1
            if self.global_step % C == 0 and agent.can_learn(self.global_step):
                agent.learn()
            s = s2
        timers.add("acting", acting, length)  # the episode's decisions, summed here (hot path)
        agent.end_episode(s, terminated)
        exploration.end_episode()
        intrinsic += exploration.episode_intrinsic()
        timers.add("episode", time.perf_counter() - started)
        self.episode += 1
        truncated = not terminated and length >= T
        stats = exploration.episode_stats()  # returned, return_length, derailed
        row = (self.episode, self.global_step, ret, length, env.is_goal(s), terminated, truncated, epsilon)
        return (*row, intrinsic, self.wall(), *stats, *agent.episode_diagnostics())

    def show_progress(self, force: bool = False) -> None:
        row, sma = self.rows[-1], float(np.mean([r[2] for r in self.rows[-100:]]))
        self.progress.update(self.episode, self.global_step, row[9], sma, row[7], force)

    def run(self) -> dict[str, Any]:
        """Train until a budget is reached (or a stop signal); return summary.json's content."""
        self.run_dir.mkdir(parents=True, exist_ok=True)
        resumed = self.resume() if self.cfg.train.resume else False
        if not resumed and (self.run_dir / "episodes.csv").exists():
            if not self.cfg.train.resume:
                raise DbqlError(
                    f"{self.run_dir} already holds a run; resume it with `dbql run --resume {self.run_dir}`"
                )
            # Killed before its first checkpoint: a restart from episode 0 is the exact resume.
            log.warning("%s has no resume snapshot yet; restarting it from episode 0", self.run_dir)
        for stale in self.run_dir.rglob(".*.tmp"):  # left by a writer killed mid-write (atomic.py)
            stale.unlink(missing_ok=True)
        if self.config_text is not None:
            atomic_write_text(self.run_dir / "config.yaml", self.config_text)
        self.started = time.perf_counter()
        self.progress.origin = (self.wall_offset, self.episode, self.global_step)
        self.write_logs("running")
        self.trackers = Trackers.open(
            self.cfg, self.run_dir, columns=COLUMNS, history=self.rows, clock=self.off_the_clock
        )
        status = "complete"
        try:
            with graceful_stop() as stop:
                while self.budget_left():
                    row = self.run_episode()
                    self.rows.append(row)
                    self.lines.append(format_row(row))
                    self.trackers.episode(row)
                    if self.checkpoint_due():
                        self.checkpoint()
                        self.write_logs("running")
                    elif time.monotonic() - self.last_flush >= self.cfg.train.flush_every_seconds:
                        self.write_logs("running")
                    self.show_progress()
                    if stop["signals"]:
                        status = "interrupted"
                        break
        except KeyboardInterrupt:
            self.progress.close()
            self.write_logs("interrupted")  # rows so far; resume continues from the last checkpoint
            self.trackers.close("interrupted")
            raise
        if self.rows and (not self.checkpoints or self.checkpoints[-1] != checkpoint_name(self.episode)):
            self.checkpoint()
        if self.rows:
            self.show_progress(force=True)
        self.progress.close()
        self.write_logs(status)
        self.trackers.close(status)
        summary = self.summary(status)
        if status == "interrupted":
            log.warning(
                "interrupted after episode %d; continue with: dbql run --resume %s",
                self.episode,
                self.run_dir,
            )
        log.info(
            "%s: %d episodes, %d steps, %.1f s, sma100 return %s; run directory %s",
            status,
            self.episode,
            self.global_step,
            summary["wall_time"],
            "n/a" if summary["sma100_return"] is None else f"{summary['sma100_return']:.2f}",
            self.run_dir,
        )
        return summary
