"""On-disk cache of compiled models, keyed by model content, parameters and semantics:
``.npz`` entries written atomically, so concurrent runs may share it; an entry that fails to
load or does not match its key is rebuilt, never used."""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
from filelock import FileLock

from ..atomic import atomic_open
from ..paths import cache_dir
from .model import ARRAY_FIELDS, CompiledModel

log = logging.getLogger(__name__)

# Bump when the compiler's output changes, so stale entries are not used.
COMPILER_VERSION = 1


def cache_key(model_text: str, options: dict[str, Any]) -> str:
    h = hashlib.sha256()
    h.update(hashlib.sha256(model_text.encode()).digest())
    h.update(json.dumps({"compiler": COMPILER_VERSION, **options}, sort_keys=True, default=str).encode())
    return h.hexdigest()[:32]


def entry_path(key: str) -> Path:
    return cache_dir() / "compiled" / f"{key}.npz"


def save(model: CompiledModel, key: str) -> Path:
    path = entry_path(key)
    header = {
        "key": key,
        "num_actions": model.num_actions,
        "feature_names": model.feature_names,
        "action_names": model.action_names,
        "meta": model.meta,
    }
    with atomic_open(path, "wb") as f:
        np.savez(f, header=np.array(json.dumps(header)), **model.arrays())
    return path


def load(key: str) -> CompiledModel | None:
    """The cached model, or None if absent or broken (a broken entry is removed)."""
    path = entry_path(key)
    if not path.exists():
        return None
    try:
        with np.load(path, allow_pickle=False) as data:
            header = json.loads(str(data["header"]))
            if header["key"] != key:
                raise ValueError("key mismatch")
            arrays = {name: data[name] for name in ARRAY_FIELDS}
        model = CompiledModel(
            **arrays,
            num_actions=int(header["num_actions"]),
            feature_names=list(header["feature_names"]),
            action_names=list(header["action_names"]),
            meta=dict(header["meta"]),
        )
        _validate(model)
        return model
    except Exception as exc:  # corrupt zip, missing array, wrong shapes: rebuild
        log.warning("ignoring broken cache entry %s (%s); rebuilding", path, exc)
        path.unlink(missing_ok=True)
        return None


def _validate(m: CompiledModel) -> None:
    S, P, O = m.num_states, m.num_pairs, m.num_outcomes
    ok = (
        m.state_ptr.shape == (S + 1,)
        and m.pair_ptr.shape == (P + 1,)
        and m.state_ptr[-1] == P
        and m.pair_ptr[-1] == O
        and m.out_prob.shape == (O,)
        and len(m.feature_names) == m.num_features
        and (O == 0 or (m.out_next.min() >= 0 and m.out_next.max() < S))
    )
    if not ok:
        raise ValueError("inconsistent arrays")


def load_or_build(key: str, build: Callable[[], CompiledModel]) -> tuple[CompiledModel, bool]:
    """(model, loaded_from_cache). Many jobs of a sweep starting on one model compile it
    once: one holds the entry's file lock (an OS lock, released if its holder dies) while it
    compiles, the others wait for it and load its entry."""
    model = load(key)
    if model is not None:
        return model, True
    lock = entry_path(key).with_suffix(".lock")
    lock.parent.mkdir(parents=True, exist_ok=True)
    with FileLock(str(lock)):
        model = load(key)  # built by another process while this one waited
        if model is not None:
            return model, True
        model = build()
        save(model, key)
    return model, False
