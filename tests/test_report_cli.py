"""`dbql report` end to end on synthetic run directories: files, formats, messages, exit codes."""

from __future__ import annotations

import base64
import re
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from PIL import Image
from report_fixtures import SyntheticReport, synthetic_report, write_run

from dbql_cli.cli import main

# make test's --dist loadgroup: these tests run on the worker that builds what they read (built_once)
pytestmark = pytest.mark.xdist_group("synthetic-report")


@pytest.fixture(scope="module")
def shared() -> SyntheticReport:
    return synthetic_report()


@pytest.fixture(scope="module")
def sweep(shared) -> Path:
    """dbql_dp and dbql_m, n = 1, 2, 2 seeds, and one broken job (listed, not fatal)."""
    return shared.sweep


@pytest.fixture(scope="module")
def report(shared) -> Path:
    """`dbql report SWEEP -q` (the cli's main() in a fresh process)."""
    return shared.report


def check_png(path: Path) -> None:
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n", path
    with Image.open(path) as im:
        im.verify()
    with Image.open(path) as im:
        assert im.size[0] > 300 and im.size[1] > 200


def check_pdf(path: Path) -> None:
    data = path.read_bytes()
    assert data.startswith(b"%PDF-") and b"%%EOF" in data[-64:], path


def parse_markdown_table(text: str) -> pd.DataFrame:
    lines = [ln for ln in text.splitlines() if ln.startswith("|")]
    split = [[c.strip() for c in re.split(r"(?<!\\)\|", ln)[1:-1]] for ln in lines]
    header, sep, *rows = split
    assert all(set(s) <= {"-"} for s in sep)
    assert all(len(r) == len(header) for r in rows)
    return pd.DataFrame(rows, columns=header)


def test_every_figure_is_a_valid_png_and_pdf(report):
    pngs = sorted((report / "figures").glob("*.png"))
    kinds = {p.name.split("-")[0] for p in pngs}
    assert kinds == {"training", "dsmc", "nstep", "iqm", "profile", "timers"}
    for png in pngs:
        check_png(png)
        check_pdf(png.with_suffix(".pdf"))
    # per env: training and DSMC (return, GRP) by episodes and time; per agent: 3 measures x 2 axes
    assert len(pngs) == 2 + 4 + 2 * 6 + 2 + 1  # + IQM and performance profile (rliable)


def test_tables_parse(report):
    t = report / "tables"
    learning = pd.read_csv(t / "learning.csv")
    assert len(learning) == 4 and {"learned", "episodes_to_threshold", "dsmc_grp_learned"} <= set(
        learning.columns
    )
    dsmc = pd.read_csv(t / "dsmc.csv")
    assert {
        "final_grp",
        "final_grp_low",
        "final_grp_high",
        "best_return",
        "horizon",
        "final_grp_ratio",
    } <= set(dsmc.columns)
    imp = pd.read_csv(t / "improvement.csv")
    assert set(imp["verdict"]) <= {"strict", "partial", "none", "n/a"}
    assert len(imp) == 2 * 3 * 2  # 2 agents x (train, dsmc return, dsmc grp) x (episodes, time)
    assert set(pd.read_csv(t / "skipped.csv")["reason"]) == {"no config.yaml or episodes.csv"}
    runs = pd.read_csv(t / "runs.csv")
    assert len(runs) == 8 and set(runs["cpu"]) == {"—"}  # summaries without a cpu (older runs)
    for name in ("learning", "dsmc", "improvement", "timers", "runs"):
        md = parse_markdown_table((t / f"{name}.md").read_text())
        assert len(md) == len(pd.read_csv(t / f"{name}.csv")) or name == "improvement"
    assert len(parse_markdown_table((t / "improvement.md").read_text())) == 2
    for name in ("learning", "dsmc", "improvement", "timers"):
        tex = (t / f"{name}.tex").read_text()
        body = tex[tex.index("\\midrule") : tex.index("\\bottomrule")].splitlines()[1:]
        cols = len(re.search(r"\\begin\{tabular\}\{(\w+)\}", tex).group(1))
        assert body and all(ln.endswith("\\\\") and ln.count(" & ") == cols - 1 for ln in body)
        assert "_" not in tex.replace("\\_", "").split("\\begin{tabular}")[1]


def test_report_html_embeds_and_references_everything(report):
    page = (report / "report.html").read_text()
    figures = sorted((report / "figures").glob("*.png"))
    for png in figures:
        assert f'data-file="figures/{png.name}"' in page
        assert f'href="figures/{png.stem}.pdf"' in page
    imgs = re.findall(r'<img src="data:image/png;base64,([^"]+)"', page)
    assert len(imgs) == len(figures)
    assert all(base64.b64decode(b)[:4] == b"\x89PNG" for b in imgs)
    assert '<img src="figures/' not in page  # self-contained: no external images
    for table in (report / "tables").iterdir():
        assert f"tables/{table.name}" in page, table.name
    assert (
        "dbql report " in page and "k = 100" in page and "H = 100" in page and "frac = 0.25, it = 0" in page
    )
    assert "no config.yaml or episodes.csv" in page  # the skipped job
    assert "could not be drawn" not in page


def test_report_md_references_every_figure(report):
    md = (report / "report.md").read_text()
    for png in (report / "figures").glob("*.png"):
        assert f"(figures/{png.name})" in md and f"(figures/{png.stem}.pdf)" in md
    assert "## Runs skipped (1)" in md and "## Runs included (8)" in md


def test_rerun_replaces_the_previous_report(tmp_path):
    write_run(tmp_path / "r", np.r_[np.full(50, -20.0), np.full(150, 100.0)])
    assert main(["report", str(tmp_path), "-q", "--figures", "training"]) == 0
    report = tmp_path / "report"
    (report / "figures" / "old.png").write_bytes(b"x")
    assert main(["report", str(tmp_path), "-q", "--figures", "training", "--x", "episodes"]) == 0
    names = sorted(p.name for p in (report / "figures").iterdir())
    assert names == ["training-gridworld-episodes.pdf", "training-gridworld-episodes.png"]
    assert "--figures training --x episodes" in (report / "report.html").read_text()


def test_where_and_out(sweep, tmp_path):
    out = tmp_path / "cd"
    assert (
        main(["report", str(sweep), "--out", str(out), "--where", "agent=dbql_m", "-q", "--figures", "none"])
        == 0
    )
    assert pd.read_csv(out / "tables" / "runs.csv")["agent"].unique().tolist() == ["dbql_m"]
    assert "4 excluded by --where" in (out / "report.md").read_text()


def test_no_runs_is_an_error(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    assert main(["report", str(tmp_path / "empty")]) == 2
    err = capsys.readouterr().err
    assert "dbql: error: no runs under" in err and "config.yaml and episodes.csv" in err
    assert not (tmp_path / "empty" / "report").exists()


def test_only_broken_runs_is_an_error(tmp_path, capsys):
    write_run(tmp_path / "r", [1.0], episodes_csv=False)
    assert main(["report", str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "skipped" in err and "no episodes.csv" in err and "nothing to report" in err


def test_a_run_without_episodes_is_skipped_but_the_rest_is_reported(tmp_path, capsys):
    write_run(tmp_path / "good", np.r_[np.full(50, -20.0), np.full(150, 100.0)])
    write_run(tmp_path / "broken", [1.0], episodes_csv=False)
    assert main(["report", str(tmp_path), "-q", "--figures", "none"]) == 0
    captured = capsys.readouterr()
    assert f"dbql: skipped {tmp_path / 'broken'}: no episodes.csv" in captured.err
    assert "1 runs, 1 skipped" in captured.out
    assert (tmp_path / "report" / "report.html").is_file()


def test_everything_filtered_out_is_an_error(tmp_path, capsys):
    write_run(tmp_path / "r", [1.0])
    assert main(["report", str(tmp_path), "--where", "env=nope"]) == 2
    assert "excluded by --where" in capsys.readouterr().err


def test_refuses_to_write_into_a_foreign_directory(tmp_path, capsys):
    write_run(tmp_path / "r", [1.0])
    other = tmp_path / "mine"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    assert main(["report", str(tmp_path), "--out", str(other)]) == 2
    assert "not a dbql report directory" in capsys.readouterr().err
    assert (other / "notes.txt").read_text() == "keep me"


@pytest.mark.parametrize(
    "args, message",
    [
        (["--sma-window", "0"], "--sma-window"),
        (["--loess-frac", "1.5"], "--loess-frac"),
        (["--bootstrap-reps", "5"], "--bootstrap-reps"),
        (["--figures", "pie"], "unknown kind pie"),
        (["--where", "envcdrive"], "KEY=VALUE"),
    ],
)
def test_bad_options(tmp_path, capsys, args, message):
    write_run(tmp_path / "r", [1.0])
    assert main(["report", str(tmp_path), *args]) == 2
    assert message in capsys.readouterr().err


def test_single_run_with_options(tmp_path):
    run = write_run(
        tmp_path / "r", np.r_[np.full(30, -20.0), np.full(60, 100.0)], wall_times=np.arange(1, 91) * 0.1
    )
    assert main(["report", str(run), "--sma-window", "10", "--loess-frac", "0.5", "-q"]) == 0
    out = run / "report"
    learning = pd.read_csv(out / "tables" / "learning.csv")
    # SMA over 10: > 0 once 2 of the last 10 returns are 100 (episode 32)
    assert learning["learned_from_episode"][0] == 32
    page = (out / "report.html").read_text()
    assert "k = 10 " in page and "frac = 0.5" in page and "--sma-window 10 --loess-frac 0.5" in page
    assert sorted(p.name for p in run.iterdir()) == ["config.yaml", "episodes.csv", "report", "summary.json"]


def test_report_does_not_import_torch(shared):
    # every figure kind, table and page of the sweep, in a process that had not loaded torch
    assert not shared.torch_imported


def test_runs_without_wall_time_get_no_time_figures(tmp_path):
    write_run(tmp_path / "a", np.r_[np.full(50, -20.0), np.full(150, 100.0)])
    b = write_run(tmp_path / "b", np.r_[np.full(50, -20.0), np.full(150, 100.0)], agent="dqn")
    frame = pd.read_csv(b / "episodes.csv").drop(columns=["wall_time"])
    frame.to_csv(b / "episodes.csv", index=False)
    assert main(["report", str(tmp_path), "-q", "--figures", "training"]) == 0
    assert sorted(p.name for p in (tmp_path / "report" / "figures").glob("*.png")) == [
        "training-gridworld-episodes.png",
        "training-gridworld-time.png",  # the run that has wall times
    ]
    assert "could not be drawn" not in (tmp_path / "report" / "report.md").read_text()
