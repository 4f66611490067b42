"""Where dbql finds models and keeps its caches."""

from __future__ import annotations

import os
from pathlib import Path

PROJECT_ROOT = Path(__file__).resolve().parent.parent
BUNDLED_MODELS = PROJECT_ROOT / "models"
CONF_DIR = PROJECT_ROOT / "conf"


def is_run_dir(path: Path) -> bool:
    """A directory is a run iff it holds config.yaml and episodes.csv (run-directory.md)."""
    return (path / "config.yaml").is_file() and (path / "episodes.csv").is_file()


def run_label(
    env: str, agent: str, exploration: str, n: int, seed: int, *, mask: bool = True, separate: bool = False
) -> str:
    """How progress lines and MLflow run names show a run: ``env/agent-exploration-nN/seedS``;
    MoGym's unmasked DQN (``agent.mask=false``) as ``agent(unmasked)`` and
    ``exploration.separate_values=true`` as ``exploration(separate)``, since a preset's
    sweeps run both variants of those cells."""
    agent += "" if mask else "(unmasked)"
    exploration += "(separate)" if separate else ""
    return f"{env}/{agent}-{exploration}-n{n}/seed{seed}"


def cache_dir() -> Path:
    """``$DBQL_CACHE_DIR``, else ``$XDG_CACHE_HOME/dbql``, else ``~/.cache/dbql``."""
    if os.environ.get("DBQL_CACHE_DIR"):
        return Path(os.environ["DBQL_CACHE_DIR"]).expanduser()
    base = os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache"
    return Path(base).expanduser() / "dbql"


def model_search_path() -> list[Path]:
    """``$DBQL_MODEL_PATH`` (colon-separated), then the download cache, then bundled models."""
    dirs = [Path(p).expanduser() for p in os.environ.get("DBQL_MODEL_PATH", "").split(os.pathsep) if p]
    return dirs + [cache_dir() / "models", BUNDLED_MODELS]
