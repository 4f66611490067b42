"""What one test session shares between its xdist workers (see conftest.py).

- :func:`compiled_with_index`: an env's compiled model and the map from momba engine
  state keys to its state indices (the oracle tests of tests/test_envs_mogym.py and
  tests/test_envs_gym.py need it). It is compiled once per session, whoever asks first (a
  worker, or the warm-up below); the model goes into the compile cache under the
  registry's own key, so every other test's ``registry.build`` loads it instead of
  compiling again, and the index into the session's directory. An entry that an earlier
  session left in the compile cache is compared with a fresh compile (a stale entry fails
  here, with a message, instead of being used silently) — unless that very entry (its
  arrays' digest) was compared already by the same compiler: the same dbql_cli/envs
  sources, momba, NumPy and Python, model text and env config. Such a check leaves the
  index beside the compile cache (``test-index/``), and the session loads both
  (racetrack_mogym alone took 40 s CPU to compile afresh in every session).
- :func:`built_once`: a directory of files that a test module's expensive fixture makes
  once per session, whichever worker asks first (the synthetic report of
  tests/report_fixtures.py, the trained runs and report of tests/test_report_e2e.py,
  joblib's reference multirun of tests/test_launchers.py).
- ``python tests/session_cache.py kernels|models``: the warm-up that conftest.py starts
  in two processes when a whole-suite run starts: numba's kernels for every agent and
  exploration technique (a fresh clone has no numba cache, and two workers and their
  subprocesses would each compile the same kernels at once; the workers collect
  meanwhile, and :func:`wait` for it before their first test), and the models the tests
  share, the slowest to compile first.
"""

from __future__ import annotations

import atexit
import functools
import hashlib
import json
import os
import pickle
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any
from unittest import mock

import numpy as np
from filelock import FileLock

SESSION_ENV = "DBQL_TEST_SESSION_DIR"
REPO = Path(__file__).resolve().parents[1]

#: The models of tests/test_envs_mogym.py (their index), slowest to compile first.
INDEXED_MODELS = [
    "racetrack_mogym",
    "firewire",
    "racetrack",
    "cdrive",
    "blocksworld",
    "elevators",
    "cdrive3",
    "cdrive2",
    "gridworld",
]

#: Runs whose kernels the warm-up compiles: every technique with a value agent and DQN,
#: the n-step agents (DBQL_M with the curiosity modules too), Double DQN, and the torch
#: implementation. The first compiles what every run shares (the decision loop, the random
#: streams, the value learner: ~30 of ~65 s CPU on a fresh clone); then two processes share
#: the rest, each technique's runs in one (Go-Explore after the curiosity module it uses),
#: ~25 s CPU each.
KERNEL_FIRST = ["agent=dbql", "exploration=egreedy"]
KERNEL_PARTS = (
    [
        ["agent=dbql", "exploration=noisynet"],
        ["agent=dqn", "exploration=egreedy"],
        ["agent=dqn", "exploration=noisynet"],
        ["agent=dbql", "exploration=rnd"],
        ["agent=dqn", "exploration=rnd"],
        *([a, "exploration=goexplore_rnd", "exploration.min_size=5"] for a in ("agent=dbql", "agent=dqn")),
        ["agent=dqn", "agent.mask=false"],
        ["agent=ddqn"],
        ["agent=dbql_s"],
        ["agent=dbql_s", "n=3"],
        ["agent=dbql_dp", "n=2"],
        ["agent=dbql_m", "n=2"],
        ["agent=dbql_m", "n=2", "exploration=rnd"],
        ["agent=dbql", "train.backprop=torch"],
        ["agent=dqn", "train.backprop=torch"],
    ],
    [
        ["agent=dbql", "exploration=icm"],
        ["agent=dqn", "exploration=icm"],
        *([a, "exploration=goexplore_icm", "exploration.min_size=5"] for a in ("agent=dbql", "agent=dqn")),
        ["agent=dbql_m", "n=2", "exploration=icm"],
        ["agent=dbql", "agent.hidden=[64,64,64]"],  # (its learning step on torch)
    ],
)
KERNEL_RUNS = [KERNEL_FIRST, *KERNEL_PARTS[0], *KERNEL_PARTS[1]]


def session_dir() -> Path:
    """The session's shared directory, made by the first process that asks (pytest's, or
    xdist's controller: its workers and children find it in the environment), removed when
    that process exits."""
    if not os.environ.get(SESSION_ENV):
        os.environ[SESSION_ENV] = tempfile.mkdtemp(prefix="dbql-test-session-")
        atexit.register(shutil.rmtree, os.environ[SESSION_ENV], ignore_errors=True)
    return Path(os.environ[SESSION_ENV])


def _same_model(a: Any, b: Any) -> bool:
    from dbql_cli.envs.model import ARRAY_FIELDS

    return (
        a.num_actions == b.num_actions
        and list(a.feature_names) == list(b.feature_names)
        and list(a.action_names) == list(b.action_names)
        and all(
            getattr(a, f).dtype == getattr(b, f).dtype and np.array_equal(getattr(a, f), getattr(b, f))
            for f in ARRAY_FIELDS
        )
    )


def _fingerprint(model: Any) -> str:
    """A digest of what :func:`_same_model` compares."""
    from dbql_cli.envs.model import ARRAY_FIELDS

    h = hashlib.sha256(
        repr((model.num_actions, list(model.feature_names), list(model.action_names))).encode()
    )
    for f in ARRAY_FIELDS:
        a = np.ascontiguousarray(getattr(model, f))
        h.update(f"{f} {a.dtype} {a.shape}".encode())
        h.update(a.tobytes())
    return h.hexdigest()


def _checked_path(cfg: Any) -> Path:
    """Where the index of ``cfg``'s cache entry goes once that entry has been compared with
    a fresh compile by this compiler (its sources and dependencies) of this model text."""
    from importlib.metadata import version

    from dbql_cli.envs import registry
    from dbql_cli.paths import cache_dir

    h = hashlib.sha256(f"{sys.version} numpy {np.__version__} momba {version('momba')}".encode())
    for source in sorted((REPO / "dbql_cli" / "envs").rglob("*.py")):
        h.update(str(source.relative_to(REPO)).encode())
        h.update(source.read_bytes())
    h.update(registry.model_text(cfg)[0].encode())
    h.update(repr(cfg).encode())
    return cache_dir() / "test-index" / f"{cfg.name}-{h.hexdigest()[:32]}.pkl"


def _read_checked(path: Path) -> dict | None:
    try:
        with path.open("rb") as f:
            return pickle.load(f)
    except Exception:  # absent, or unreadable: compile afresh
        return None


def _write_atomically(path: Path, obj: Any) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(f".{os.getpid()}.tmp")
    with tmp.open("wb") as f:
        pickle.dump(obj, f, protocol=pickle.HIGHEST_PROTOCOL)
    tmp.replace(path)


@functools.cache
def compiled_with_index(name: str) -> tuple[Any, dict]:
    """(compiled model, engine state key → state index) of env ``name``, compiled this session."""
    from dbql_cli.envs import compile as compiling
    from dbql_cli.envs import registry
    from dbql_cli.envs.compile import compile_with_index

    cfg = registry.env_config(name)
    path = session_dir() / f"index-{name}.pkl"
    with FileLock(str(path.with_suffix(".lock"))):
        if path.is_file():  # compiled this session by another process, which saved the model
            built = registry.build(cfg)
            assert built.from_cache, f"{name}: the model compiled this session is not in the compile cache"
            with path.open("rb") as f:
                return built.model, pickle.load(f)
        fresh: dict[str, Any] = {}

        def compile_and_index(sem: Any, *, state_limit: int | None = None) -> Any:
            fresh["model"], fresh["index"] = compile_with_index(sem, state_limit=state_limit)
            return fresh["model"]

        with mock.patch.object(compiling, "compile_model", compile_and_index):
            built = registry.build(cfg)  # compiles with compile_and_index unless cached
        checked_path = _checked_path(cfg)
        checked = _read_checked(checked_path) if built.from_cache else None
        if checked is not None and checked["model"] == _fingerprint(built.model):
            model, index = built.model, checked["index"]  # this entry, compared by this compiler
        elif built.from_cache:  # left by an earlier session: compared with a fresh compile
            model, index = compile_with_index(registry.momba_semantics(cfg), state_limit=cfg.state_limit)
            assert _same_model(model, built.model), (
                f"{name}: the compile cache entry differs from a fresh compile "
                "(bump envs.cache.COMPILER_VERSION, or clear DBQL_CACHE_DIR)"
            )
        else:
            model, index = built.model, fresh["index"]
        if checked is None or checked["model"] != _fingerprint(model):
            _write_atomically(checked_path, {"model": _fingerprint(model), "index": index})
        _write_atomically(path, index)
    return model, index


def built_once(name: str, build: Callable[[Path], None]) -> Path:
    """Directory ``name`` in the session's directory, filled by ``build(directory)`` in the
    first process of the session that asks (under a file lock; the others wait for it, then
    only read its files): a module's expensive fixture that the xdist workers share. The
    modules that use it mark their tests ``xdist_group(name)``, so that ``make test``'s
    ``--dist loadgroup`` runs them on one worker (under ``--dist load`` a worker that asked
    second sat idle for the whole build: 16–28 s). A build that failed is run again by the
    next asker."""
    path = session_dir() / name
    done = path.with_name(f"{name}.done")
    with FileLock(str(path.with_name(f"{name}.lock"))):
        if not done.is_file():
            shutil.rmtree(path, ignore_errors=True)  # what a failed build left
            path.mkdir()
            build(path)
            done.touch()
    return path


def warm_models() -> None:
    from dbql_cli.envs import registry

    for name in INDEXED_MODELS:
        compiled_with_index(name)
    for name in sorted(set(registry.env_names()) - set(INDEXED_MODELS)):
        registry.build(registry.env_config(name))


def kernel_stamp() -> Path:
    """A file in numba's cache that says the warm-up ran :data:`KERNEL_RUNS` on these kernel
    sources with this numba (numba keeps its cache beside the modules, or in $NUMBA_CACHE_DIR; like numba's
    own cache, the stamp follows the files that define kernels)."""
    import numba

    h = hashlib.sha256(f"{numba.__version__} {sys.version} {KERNEL_RUNS}".encode())
    for source in sorted((REPO / "dbql_cli").rglob("*.py")):
        text = source.read_bytes()
        if b"njit" in text:
            h.update(str(source.relative_to(REPO)).encode())
            h.update(text)
    root = Path(os.environ.get("NUMBA_CACHE_DIR") or REPO / "dbql_cli" / "__pycache__")
    return root / f"dbql-tests-kernels-{h.hexdigest()[:16]}"


def _train(runs: list[list[str]], tmp: str) -> None:
    from dbql_cli.jobs import train_in_process

    for overrides in runs:
        train_in_process(
            ["env=gridworld", "train.episodes=4", "train.checkpoint_every_episodes=1000", *overrides],
            tempfile.mkdtemp(dir=tmp),
        )


def warm_kernels() -> None:
    """:data:`KERNEL_FIRST`, then the two :data:`KERNEL_PARTS` at once (the second in a
    process of its own); the stamp once both are done."""
    stamp = kernel_stamp()
    with tempfile.TemporaryDirectory(prefix="dbql-warm-") as tmp:
        _train([KERNEL_FIRST], tmp)
        other = subprocess.Popen(
            [sys.executable, __file__, "kernels-part", "1"], env=os.environ | _pythonpath()
        )
        try:
            _train(KERNEL_PARTS[0], tmp)
        except BaseException:
            other.terminate()
            raise
        finally:
            code = other.wait()
    assert code == 0, f"the warm-up of the second part of the kernels failed (exit code {code})"
    stamp.parent.mkdir(parents=True, exist_ok=True)
    stamp.touch()


def _warm_part() -> None:
    with tempfile.TemporaryDirectory(prefix="dbql-warm-") as tmp:
        _train(KERNEL_PARTS[int(sys.argv[2])], tmp)


def _pythonpath() -> dict[str, str]:
    """PYTHONPATH with this checkout first: run from tests/, the script would import the
    installed dbql_cli, which an editable install of another checkout (a venv shared by
    clones) puts elsewhere — and warm that checkout's numba cache, and stamp this one's."""
    return {"PYTHONPATH": os.pathsep.join(p for p in (str(REPO), os.environ.get("PYTHONPATH")) if p)}


def start(what: str) -> subprocess.Popen:
    """``python tests/session_cache.py what`` in the background (output in the session
    dir), on this checkout's dbql_cli (:func:`_pythonpath`); :func:`wait` waits for it."""
    log = (session_dir() / f"warm-{what}.log").open("w")
    proc = subprocess.Popen(
        [sys.executable, __file__, what], stdout=log, stderr=subprocess.STDOUT, cwd=session_dir(),
        env=os.environ | _pythonpath(),
    )  # fmt: skip
    (session_dir() / f"warm-{what}.pid").write_text(str(proc.pid))
    return proc


def _running(pid: int) -> bool:
    """Whether process ``pid`` runs (a zombie has ended: its parent has not reaped it yet)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False
    except OSError:  # no /proc: whether the pid exists
        try:
            os.kill(pid, 0)
        except ProcessLookupError:
            return False
        return True


def wait(what: str, timeout: float = 1800.0) -> dict | None:
    """Until this session's warm-up ``what`` has ended (any process of the session may
    wait): its record ``{"ok": …, "seconds": …}``, or None if it ended without writing one
    (killed) or did not end within ``timeout`` seconds."""
    done, pid = session_dir() / f"warm-{what}.done", int((session_dir() / f"warm-{what}.pid").read_text())
    deadline = time.monotonic() + timeout
    while True:
        if done.is_file():
            return json.loads(done.read_text())
        if not _running(pid):
            return json.loads(done.read_text()) if done.is_file() else None
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.1)


if __name__ == "__main__":
    import signal

    import dbql_cli

    # Terminated (conftest.py, at the end of a session): the finally blocks still run.
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))
    started, ok = time.perf_counter(), False
    try:
        # The stamp must not claim a warm cache for kernels compiled from other sources.
        assert Path(dbql_cli.__file__).resolve().parent == REPO / "dbql_cli", dbql_cli.__file__
        {"kernels": warm_kernels, "kernels-part": _warm_part, "models": warm_models}[sys.argv[1]]()
        ok = True
    finally:
        seconds = time.perf_counter() - started
        if sys.argv[1] != "kernels-part":  # the record :func:`wait` waits for
            record = session_dir() / f"warm-{sys.argv[1]}.done"
            tmp = record.with_suffix(f".{os.getpid()}.tmp")
            tmp.write_text(json.dumps({"ok": ok, "seconds": seconds}))
            tmp.replace(record)
    print(f"{sys.argv[1]}: {seconds:.1f} s")
