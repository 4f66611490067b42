"""Test defaults: benchmark models from ../shared/models, a compile cache for tests, and
what a session shares (session_cache.py): a whole-suite run warms numba's kernel cache
(when these sources have not been warmed yet) while the workers collect, and they wait for
it before their first test; the shared models compile in the background. So the workers
do not each compile the same kernels and models."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest
import session_cache
from threadpoolctl import threadpool_limits

from dbql_cli.paths import cache_dir

REPO = Path(__file__).resolve().parents[1]
SHARED_MODELS = REPO.parent / "shared" / "models"

# Benchmark models: DBQL_MODEL_PATH (CI: ../shared/models), else ../shared/models, plus
# wherever `dbql models fetch` put them (the user's cache, which the line below replaces).
_user_models = str(cache_dir() / "models")
os.environ["DBQL_MODEL_PATH"] = os.pathsep.join(
    [os.environ.get("DBQL_MODEL_PATH") or str(SHARED_MODELS), _user_models]
)
# A compile cache shared by the xdist workers of one session (writes are atomic), kept out of ~.
os.environ.setdefault("DBQL_CACHE_DIR", str(Path(tempfile.gettempdir()) / "dbql-test-cache"))
# One BLAS thread per process (the workers are the parallelism), as training runs
# (train.torch_threads): on 2 busy cores OpenBLAS's second thread made a 909 × 20 by 20 × 64
# product 25× slower (test_dsmc_agreement 43 → 12 s). The variable reaches the workers and
# every process the tests start; the call covers the libraries this process loaded already.
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
threadpool_limits(limits=int(os.environ["OPENBLAS_NUM_THREADS"]), user_api="blas")


TESTS = Path(__file__).resolve().parent
_WARMING = pytest.StashKey[dict]()  # warm-up processes by name
#: Set while this session's kernel warm-up runs: each process that runs tests waits for it
#: before its first test (an xdist worker collects meanwhile: ~10 s CPU each).
KERNELS_WARMING = "DBQL_TEST_KERNELS_WARMING"


def _whole_suite(config: pytest.Config) -> bool:
    """Whether this run is the suite (``pytest [-n 2] tests``), not a few files or tests;
    DBQL_TEST_WARMUP=1 / 0 forces the warm-up on or off."""
    forced = os.environ.get("DBQL_TEST_WARMUP")
    if forced in ("0", "1"):
        return forced == "1"
    paths = [Path(config.invocation_params.dir, arg.split("::")[0]).resolve() for arg in config.args]
    return any(p in (TESTS, REPO) for p in paths)


def pytest_configure(config: pytest.Config) -> None:
    if hasattr(config, "workerinput"):
        return  # an xdist worker: its controller set the session up (the environment says where)
    session_cache.session_dir()  # for the workers and every process they start
    config.stash[_WARMING] = {}
    os.environ.pop(KERNELS_WARMING, None)
    if _whole_suite(config):
        config.stash[_WARMING]["models"] = session_cache.start("models")
        if not session_cache.kernel_stamp().exists():
            config.stash[_WARMING]["kernels"] = session_cache.start("kernels")
            os.environ[KERNELS_WARMING] = "1"  # reaches the workers, started after this hook


@pytest.hookimpl(tryfirst=True)
def pytest_runtestloop(session: pytest.Session) -> None:
    """Before this process's first test: the kernels warmed (not in an xdist controller,
    which runs no tests)."""
    workers = not hasattr(session.config, "workerinput") and session.config.getoption("dist", "no") != "no"
    if os.environ.get(KERNELS_WARMING) == "1" and not workers and not session.config.option.collectonly:
        session_cache.wait("kernels")


def pytest_terminal_summary(terminalreporter, config: pytest.Config) -> None:
    kernels = config.stash.get(_WARMING, {}).get("kernels")
    if kernels is not None and kernels.poll() is not None:
        record = session_cache.wait("kernels", timeout=0) or {"ok": False, "seconds": float("nan")}
        terminalreporter.write_line(
            f"numba kernels compiled for this session in {record['seconds']:.0f} s (while the workers collected)"
            + (
                ""
                if kernels.returncode == 0
                else f" (warm-up exit code {kernels.returncode}; see the tests' own errors)"
            )
        )


def pytest_unconfigure(config: pytest.Config) -> None:
    for proc in config.stash.get(_WARMING, {}).values():
        if proc.poll() is None:  # a run that ended before needing every model
            proc.terminate()
            proc.wait()


def model_file(name: str) -> Path:
    """A benchmark model file on the search path, or skip the test."""
    for d in os.environ["DBQL_MODEL_PATH"].split(os.pathsep):
        if d and (Path(d) / name).is_file():
            return Path(d) / name
    pytest.skip(f"benchmark model {name} not on DBQL_MODEL_PATH")


@pytest.fixture
def one_torch_thread():
    """torch on one thread, as training runs (train.torch_threads): tiny nets, no
    contention, and the same float order in every test."""
    from dbql_cli.dsmc.runner import torch_threads

    with torch_threads(1):
        yield
