"""The start-up bench (bench/bench_startup.py): the stack sampler labels a real `dbql`
process's time by phase, and the phases add up to the rows of the table."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import time
from pathlib import Path

from bench import bench_startup

REPO = Path(__file__).resolve().parents[1]


def test_phases_group_imports_and_split_the_writes_at_the_last_episode():
    record = {
        "spawn": 100.0,
        "first_line": 100.1,
        "first_cpu": 0.04,
        "sampled_from": 0.01,
        "main_returned": 106.1,
        "returned_cpu": 5.0,
        "segments": [
            ["import omegaconf", 0.0, 0.5, 0.0, 0.4],
            ["import hydra_plugins", 0.5, 0.7, 0.4, 0.5],
            ["import torch", 0.7, 2.7, 0.5, 2.0],
            ["training (episodes)", 2.7, 4.0, 2.0, 3.2],
            ["file writes", 4.0, 4.2, 3.2, 3.3],
            ["training (episodes)", 4.2, 5.0, 3.3, 4.0],
            ["file writes", 5.0, 5.6, 4.0, 4.5],
            ["import some_package", 5.6, 5.8, 4.5, 4.6],
            ["other (x.y)", 5.8, 6.0, 4.6, 4.7],
        ],
    }
    wall = bench_startup.phases(record, ended=106.4, total_cpu=5.2)["wall"]
    cpu = bench_startup.phases(record, ended=106.4, total_cpu=5.2)["cpu"]
    hydra = "import Hydra/OmegaConf (+ plugins, antlr4, yaml)"
    assert wall[hydra] == 0.7 and abs(cpu[hydra] - 0.5) < 1e-9
    assert wall["import torch"] == 2.0
    assert abs(wall["file writes during training"] - 0.2) < 1e-9
    assert abs(wall["final writes (after the last episode)"] - 0.6) < 1e-9
    assert abs(wall["import (other packages)"] - 0.2) < 1e-9 and abs(wall["other"] - 0.2) < 1e-9
    assert abs(wall["training (episodes)"] - 2.1) < 1e-9
    assert abs(wall["total"] - 6.4) < 1e-9 and abs(wall["everything but training"] - 4.3) < 1e-9
    assert abs(wall["interpreter start-up"] - 0.11) < 1e-9 and abs(wall["interpreter exit"] - 0.3) < 1e-9
    assert abs(wall["before the first episode"] - 2.8) < 1e-9
    assert abs(cpu["interpreter exit"] - 0.2) < 1e-9 and abs(cpu["everything but training"] - 3.3) < 1e-9


def test_the_probe_labels_a_real_dbql_process(tmp_path):
    out = tmp_path / "probe.json"
    env = dict(os.environ, PYTHONPATH=str(REPO), DBQL_PROBE_SPAWN=repr(time.time()))
    cmd = [sys.executable, str(bench_startup.PROBE), str(out), "run", "--dry-run", "env=gridworld"]
    proc = subprocess.run(cmd, cwd=tmp_path, env=env, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr
    assert "a single run" in proc.stdout  # the command ran as `dbql run --dry-run` does
    record = json.loads(out.read_text())
    assert record["rc"] == 0
    totals: dict[str, float] = {}
    for phase, start, end, _, _ in record["segments"]:
        totals[phase] = totals.get(phase, 0.0) + end - start
    assert {"import hydra", "import dbql_cli", "Hydra/OmegaConf (composition, job set-up)"} <= set(totals)
    assert "training (episodes)" not in totals and "import torch" not in totals  # a dry run trains nothing
    sampled = sum(totals.values())
    assert 0.9 < sampled / (record["main_returned"] - record["first_line"]) <= 1.0


def test_a_baseline_tree_is_named_relative_to_the_project(tmp_path):
    # docs/benchmarks.md is committed: no machine's absolute path goes into it
    tree = tmp_path / "old"
    (tree / "dbql_cli").mkdir(parents=True)
    (tree / "dbql_cli" / "cli.py").write_text("")
    path, label = bench_startup.baseline_tree(str(tree), tmp_path)
    assert path == tree.resolve()
    assert label == os.path.relpath(tree.resolve(), REPO) and not label.startswith("/")
