"""numba's on-disk cache of the compiled kernels (nn/kernels.py) when several jobs
start at once on a fresh machine: each compiles, none fails, and the next one loads."""

from __future__ import annotations

import json
import os
import subprocess
import sys

_JOB = """
import json, numpy as np
from dbql_cli.agents import build_agent
from dbql_cli.nn import kernels as compiled
from dbql_cli.config import AgentConfig
from dbql_cli.envs.registry import load_model
agent = build_agent(AgentConfig(name="dbql"), load_model("gridworld"), 1, np.random.default_rng(0), backprop="numba")
for s in range(30):
    agent.remember(s % 20, 0, 0.0, 0, False)
agent.learn()
kernels = (compiled.expected_values, compiled.regression_gradients, compiled.adam_update)
print(json.dumps([[sum(k.stats.cache_hits.values()), sum(k.stats.cache_misses.values())] for k in kernels]))
"""


def test_jobs_starting_at_once_compile_without_error_and_the_next_loads(tmp_path) -> None:
    env = os.environ | {"NUMBA_CACHE_DIR": str(tmp_path / "numba")}
    jobs = [
        subprocess.Popen(
            [sys.executable, "-c", _JOB], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
        )
        for _ in range(3)
    ]
    results = [job.communicate(timeout=300) for job in jobs]
    for job, (_, err) in zip(jobs, results, strict=True):
        assert job.returncode == 0, err
    first = [json.loads(out) for out, _ in results]
    assert any(misses > 0 for stats in first for _, misses in stats)  # a fresh cache: compiled
    assert list((tmp_path / "numba").rglob("*.nbi"))  # the index files numba writes
    out = subprocess.run(
        [sys.executable, "-c", _JOB], env=env, capture_output=True, text=True, check=True
    ).stdout
    assert all(hits > 0 and misses == 0 for hits, misses in json.loads(out))  # loaded, not compiled
