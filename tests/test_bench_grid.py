"""The grid projection (bench/bench_grid.py) enumerates the presets' cells and budgets."""

from __future__ import annotations

from bench import bench_grid
from bench.bench_grid import Cell, episode_jobs, registered, timeout_jobs


def test_the_exploration_and_nstep_grids_are_enumerated_from_the_presets():
    cells, episodes, checkpoints = episode_jobs("thesis_exploration")
    assert sum(cells.values()) == 72 and (episodes, checkpoints) == (100_000, 100)
    # the thesis's DQN is MoGym's, unmasked; the masked one is an extra cell
    assert Cell("firewire", "dqn", "egreedy", 1, ("agent.mask=false",)) in cells
    assert Cell("firewire", "dqn", "egreedy", 1, ("agent.mask=true",)) in cells
    assert Cell("blocksworld", "dbql", "goexplore_rnd", 1) in cells
    assert not any(c.agent == "dqn" and c.exploration != "egreedy" for c in cells)
    cells, episodes, checkpoints = episode_jobs("thesis_nstep_episodes")
    assert sum(cells.values()) == 36 and (episodes, checkpoints) == (10_000, 20)
    assert {(c.agent, c.n) for c in cells} == {(a, n) for a in ("dbql_dp", "dbql_m") for n in (1, 2, 3)}


def test_the_timeout_budgets_are_the_thesis_s():
    assert timeout_jobs() == [("cdrive", 283.0, 11.0, 18), ("racetrack", 1404.0, 56.0, 18)]


def test_unregistered_cells_are_named_not_measured():
    assert registered(Cell("cdrive", "dbql_dp", "egreedy", 2)) is None
    assert registered(Cell("cdrive", "no_such_agent", "no_such_technique", 1)) == (
        "agent no_such_agent and exploration no_such_technique not registered"
    )


def test_the_reproduce_section_is_replaced_in_place(tmp_path, monkeypatch):
    doc = tmp_path / "reproduce.md"
    monkeypatch.setattr(bench_grid, "REPRODUCE", doc)
    bench_grid.write_reproduce_section("## heading\n\nfirst", quick=True)  # creates the file
    doc.write_text("# Reproducing\n\nintro\n\n" + doc.read_text().split("\n", 1)[1] + "\n## Later section\n")
    bench_grid.write_reproduce_section("## heading\n\nsecond", quick=False)
    text = doc.read_text()
    assert text.count("## Projected full-scale time") == 1 and "second" in text and "first" not in text
    assert text.startswith("# Reproducing\n\nintro") and text.rstrip().endswith("## Later section")
