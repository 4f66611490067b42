"""numba's on-disk cache of the compiled kernels (nn/kernels.py) when several jobs
start at once on a fresh machine: each compiles, none fails, and the next one loads.

The jobs compile a few small kernels of nn/kernels.py (one calling another, one with
fastmath), not a whole learning step: the cache's files (an index per kernel, a data file
per signature) are written the same way for every kernel, and a learning step's dozen
kernels took ~35 s of CPU per job. The jobs wait for each other before compiling, so
that they write the same cache files at the same time."""

from __future__ import annotations

import json
import os
import subprocess
import sys

JOBS = 2  # as many as the cores of a small machine: both compile at the same time

_JOB = """
import json, os, sys, time
from pathlib import Path
import numpy as np
from numba.core.registry import CPUDispatcher
from dbql_cli.nn import kernels

barrier, jobs = Path(sys.argv[1]), int(sys.argv[2])
if jobs > 1:  # every job imported: all compile (and write the cache) at the same time
    (barrier / str(os.getpid())).touch()
    deadline = time.monotonic() + 120
    while len(list(barrier.iterdir())) < jobs:
        assert time.monotonic() < deadline, "the other jobs did not start"
        time.sleep(0.005)
rng = np.random.default_rng(0)
f32 = lambda *shape: rng.random(shape, dtype=np.float32)
x, w1, b1, w2, b2, w3, b3 = f32(5, 3), f32(4, 3), f32(4), f32(4, 4), f32(4), f32(2, 4), f32(2)
out = kernels.mlp_forward(x, w1, b1, w2, b2, w3, b3)  # calls _three_layer
assert out.shape == (5, 2) and np.isfinite(out).all()
theta, grad, m, v = f32(8), f32(8), np.zeros(8, np.float32), np.zeros(8, np.float32)
s = np.float32
kernels.adam_update(theta, grad, m, v, s(0.1), s(0.999), s(0.001), s(1e-8), s(1e-3), True)
assert (m > 0).all() and (v > 0).all()
target = np.zeros(8, np.float32)
kernels.soft_update(target, theta, s(0.5))  # fastmath
assert np.array_equal(target, theta * s(0.5))
used = {n: k for n, k in vars(kernels).items() if isinstance(k, CPUDispatcher) and k.signatures}
print(json.dumps({n: [sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values())] for n, k in used.items()}))
"""


def _job(tmp_path, env, jobs: int) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-c", _JOB, str(tmp_path / "barrier"), str(jobs)],
        env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip


def test_jobs_starting_at_once_compile_without_error_and_the_next_loads(tmp_path) -> None:
    env = os.environ | {"NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    (tmp_path / "barrier").mkdir()
    jobs = [_job(tmp_path, env, JOBS) for _ in range(JOBS)]
    results = [job.communicate(timeout=300) for job in jobs]
    for job, (_, err) in zip(jobs, results, strict=True):
        assert job.returncode == 0, err
        assert "NumbaWarning" not in err, err  # e.g. "cannot cache function"
    first = [json.loads(out) for out, _ in results]
    assert all({"mlp_forward", "adam_update", "soft_update"} <= set(stats) for stats in first)
    assert any(misses > 0 for stats in first for _, misses in stats.values())  # a fresh cache: compiled
    assert list((tmp_path / "numba").rglob("*.nbi"))  # the index files numba writes
    job = _job(tmp_path, env, 1)
    out, err = job.communicate(timeout=300)
    assert job.returncode == 0, err
    stats = json.loads(out)
    assert stats and all(hits > 0 and misses == 0 for hits, misses in stats.values()), stats  # loaded
