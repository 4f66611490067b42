"""All seven agents of the thesis's exploration grid, readably (issue 8 item 5, issue 11):
legend order as in the thesis, one fixed colour per (agent, exploration) in every figure."""

from __future__ import annotations

import numpy as np
from report_fixtures import dsmc_rows, write_run

from dbql_cli.report import analysis, figures, load

GRID = [("dqn", "egreedy")] + [
    ("dbql", e) for e in ("egreedy", "noisynet", "icm", "rnd", "goexplore_icm", "goexplore_rnd")
]


def _grid_runs(root, pairs, extra=()):
    ck = np.arange(100, 1001, 100)
    for i, (agent, exploration) in enumerate([*pairs, *extra]):
        g = np.linspace(0, 0.1 * (i + 1) % 1, len(ck))
        rows = dsmc_rows(ck, g, 100 * g, optimal=(1.0, 100.0), random=(0.05, 5.0))
        write_run(
            root / f"{agent}-{exploration}", np.zeros(1000), agent=agent, exploration=exploration, dsmc=rows
        )
    return analysis.analyse(load.load([root]), analysis.Params(bootstrap_reps=50))


def _legend(monkeypatch, draw) -> list[str]:
    got: list[list[str]] = []

    def capture(fig, ax, out, stem, legend=True):
        got.append(ax.get_legend_handles_labels()[1])
        figures.plt.close(fig)

    monkeypatch.setattr(figures, "_finish", capture)
    draw()
    return got[0]


def test_thesis_agents_in_thesis_order_with_fixed_colours(tmp_path, monkeypatch):
    # written in reverse order: the legend must not follow the directory order
    a = _grid_runs(tmp_path, GRID[::-1])
    colours = figures.variant_colours(a)
    order = [(c["agent"], c["exploration"]) for c in figures.ordered_configs(a.configs)]
    assert order == GRID
    by_pair = {(c["agent"], c["exploration"]): colours[c["variant"]] for _, c in a.configs.iterrows()}
    assert by_pair == figures.THESIS_COLOURS and len(set(by_pair.values())) == 7
    for draw in (
        lambda: figures.training_figure(a, "gridworld", "episodes", tmp_path, colours),
        lambda: figures.dsmc_figure(a, "gridworld", "grp", "episodes", tmp_path, colours),
    ):
        labels = [lab for lab in _legend(monkeypatch, draw) if "·" in lab]
        assert [tuple(lab.split(" · ")[:2]) for lab in labels] == GRID


def test_a_thesis_agent_keeps_its_colour_whatever_else_is_in_the_report(tmp_path):
    one = figures.variant_colours(_grid_runs(tmp_path / "a", [("dbql", "rnd")]))
    more = figures.variant_colours(
        _grid_runs(tmp_path / "b", [("dbql", "rnd"), ("dqn", "egreedy")], extra=[("dbql_m", "egreedy")])
    )
    rnd = figures.THESIS_COLOURS[("dbql", "rnd")]
    assert set(one.values()) == {rnd}
    assert more["dbql · rnd · n=1"] == rnd
    assert more["dqn · egreedy · n=1"] == figures.THESIS_COLOURS[("dqn", "egreedy")]
    non_thesis = [v for k, v in more.items() if k.startswith("dbql_m")]
    assert non_thesis and non_thesis[0] not in figures.THESIS_COLOURS.values()


def test_dsmc_figure_draws_the_seed_means_as_points_and_the_random_floor(tmp_path, monkeypatch):
    a = _grid_runs(tmp_path, [("dbql", "egreedy")])
    colours = figures.variant_colours(a)
    drawn = {}

    def capture(fig, ax, out, stem, legend=True):
        drawn["points"] = [c.get_offsets() for c in ax.collections]
        drawn["lines"] = [ln.get_ydata() for ln in ax.get_lines()]
        figures.plt.close(fig)

    monkeypatch.setattr(figures, "_finish", capture)
    figures.dsmc_figure(a, "gridworld", "grp", "episodes", tmp_path, colours)
    x, y = a.dsmc[a.configs["group"][0]]["grp"].mean["episodes"]
    means = np.column_stack([x, y])
    assert any(p.shape == means.shape and np.allclose(p, means) for p in drawn["points"])
    assert any(np.allclose(line, 0.05) for line in drawn["lines"] if len(line) == 2)  # the floor
