"""Test defaults: benchmark models from ../shared/models, a per-session compile cache."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path

import pytest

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
