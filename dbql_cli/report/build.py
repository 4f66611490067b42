"""One report from paths to files: load → analyse → figures, tables → report.html/.md."""

from __future__ import annotations

import dataclasses
import os
import shutil
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from ..atomic import atomic_write_text
from ..errors import DbqlError
from . import analysis, claims, figures, html, load, tables


@dataclasses.dataclass
class Result:
    """What a report run produced."""

    out: Path
    html: Path
    markdown: Path
    figures: list[figures.Figure]
    tables: list[tables.Table]
    runs: int
    skipped: list[load.Skipped]
    seconds: dict[str, float]  # wall time per stage: load, analyse, figures, tables, pages
    run_dirs: list[Path] = dataclasses.field(default_factory=list)  # the runs reported


def default_out(paths: Sequence[Path]) -> Path:
    """``<PATH>/report`` for one path; ``<common parent>/report`` for several."""
    if len(paths) == 1:
        return Path(paths[0]) / "report"
    return Path(os.path.commonpath([str(Path(p).resolve()) for p in paths])) / "report"


def prepare_out(out: Path) -> None:
    """Create ``out``, or clear a previous report there; refuse any other non-empty directory."""
    if out.exists():
        if not out.is_dir():
            raise DbqlError(f"--out {out}: exists and is not a directory")
        if any(out.iterdir()) and not (out / load.REPORT_MARKER).is_file():
            raise DbqlError(f"--out {out}: not empty and not a dbql report directory; choose another --out")
        # Only what an earlier report wrote: stale figures must not survive a new report.
        for sub in ("figures", "tables"):
            shutil.rmtree(out / sub, ignore_errors=True)
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / load.REPORT_MARKER, "dbql report output; run discovery skips this directory\n")


def _nothing_message(paths: Sequence[Path], rs: load.RunSet) -> str:
    where = ", ".join(str(p) for p in paths)
    if rs.skipped:
        shown = "; ".join(f"{s.path}: {s.reason}" for s in rs.skipped[:3])
        more = f" (and {len(rs.skipped) - 3} more)" if len(rs.skipped) > 3 else ""
        return f"nothing to report under {where}: {len(rs.skipped)} run(s) skipped — {shown}{more}"
    if rs.excluded:
        return f"nothing to report under {where}: all {rs.excluded} run(s) excluded by --where"
    return (
        f"no runs under {where} (a run directory holds config.yaml and episodes.csv; "
        "make some with `dbql run`)"
    )


def make_report(
    paths: Sequence[Path | str],
    out: Path | str | None = None,
    where: Sequence[str] = (),
    group_by: Sequence[str] = (),
    kinds: Sequence[str] = figures.KINDS,
    axes: Sequence[str] = analysis.AXES,
    params: analysis.Params | None = None,
    include_incomplete: bool = False,
    command: str = "",
    progress: Callable[[str], None] | None = None,
    claims_file: str | None = None,
    pdf: bool = True,
) -> Result:
    """Write the report of every run under ``paths`` (with the verdicts of a claims file, a
    name under conf/claims/ or a path); DbqlError if there is nothing to report."""
    paths = [Path(p) for p in paths]
    stated = claims.read(claims_file) if claims_file else None  # a bad file fails before any work
    filters = [load.Filter.parse(w) for w in where]
    say = progress or (lambda _msg: None)
    seconds: dict[str, float] = {}
    clock = [time.perf_counter()]

    def lap(stage: str) -> None:
        clock.append(time.perf_counter())
        seconds[stage] = clock[-1] - clock[-2]

    rs = load.load(paths, filters, group_by, include_incomplete)
    lap("load")
    for s in rs.skipped:
        print(f"dbql: skipped {s.path}: {s.reason}", file=sys.stderr)
    if rs.empty:
        raise DbqlError(_nothing_message(paths, rs))
    say(f"{len(rs.runs)} runs loaded ({len(rs.skipped)} skipped)")
    a = analysis.analyse(rs, params)
    lap("analyse")
    out = Path(out) if out is not None else default_out(paths)
    prepare_out(out)
    figs = figures.make_figures(a, out / "figures", kinds, axes, progress=say, pdf=pdf)
    lap("figures")
    tabs = tables.build_tables(a)
    if stated is not None:
        tabs.insert(0, tables.claims_table(claims.evaluate(a, stated), str(claims_file)))
    tables.write_tables(tabs, out / "tables")
    lap("tables")
    ctx = html.Context(command=command or "dbql report " + " ".join(str(p) for p in paths))
    page = html.write_html(a, figs, tabs, out, ctx)
    md = html.write_markdown(a, figs, tabs, out, ctx)
    lap("pages")
    return Result(out, page, md, figs, tabs, len(rs.runs), rs.skipped, seconds, rs.dirs)
