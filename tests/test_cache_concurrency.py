"""The compile cache when many jobs of a sweep start on the same model at once: one
process compiles, the others wait for its entry and load it (dbql_cli/envs/cache.py)."""

from __future__ import annotations

import multiprocessing as mp
from pathlib import Path

import cache_workers

PROCESSES = 4


def _run_together(target, *args) -> list[tuple]:
    ctx = mp.get_context("spawn")  # like separate jobs; no forked copy of this process's state
    barrier, queue = ctx.Barrier(PROCESSES), ctx.Queue()
    procs = [ctx.Process(target=target, args=(barrier, queue, *args)) for _ in range(PROCESSES)]
    for p in procs:
        p.start()
    results = [queue.get(timeout=120) for _ in procs]
    for p in procs:
        p.join(timeout=60)
        assert p.exitcode == 0
    return results


def _fresh_cache(tmp_path: Path, monkeypatch) -> Path:
    monkeypatch.setenv("DBQL_CACHE_DIR", str(tmp_path / "cache"))  # inherited by the children
    return tmp_path / "cache" / "compiled"


def test_concurrent_builds_of_one_key_compile_once(tmp_path, monkeypatch):
    compiled = _fresh_cache(tmp_path, monkeypatch)
    log = tmp_path / "builds.log"
    results = _run_together(cache_workers.load_or_build, str(log))
    assert len(log.read_text().splitlines()) == 1  # one compilation
    assert sorted(loaded for loaded, _ in results) == [False] + [True] * (PROCESSES - 1)
    assert {states for _, states in results} == {2}
    assert [p.name for p in compiled.glob("*.npz")] == [cache_workers.KEY + ".npz"]


def test_concurrent_jobs_on_one_model_share_one_cache_entry(tmp_path, monkeypatch):
    compiled = _fresh_cache(tmp_path, monkeypatch)
    results = _run_together(cache_workers.build_env)
    assert sum(not from_cache for from_cache, _ in results) == 1  # one compiled, the others loaded
    assert len({states for _, states in results}) == 1
    assert len(list(compiled.glob("*.npz"))) == 1
    assert not list(compiled.glob(".*.tmp"))
