"""``dbql report PATH...``: the thesis's plots and tables from a directory of runs (spec §7)."""

from __future__ import annotations

import argparse
import shlex
import sys

from ..errors import DbqlError
from .order import KINDS


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "report",
        help="figures, tables and report.html from run directories",
        description="Turn run directories (single runs, Hydra multirun sweeps, or several) into the "
        "figures and tables of the thesis's results chapter: PNG/PDF figures, CSV/Markdown/LaTeX "
        "tables, report.html and report.md.",
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="run directories or directories of runs")
    p.add_argument("--out", metavar="DIR", help="output directory (default: PATH/report)")
    p.add_argument(
        "--figures",
        default="all",
        metavar="LIST",
        help=f"comma-separated figure kinds: {','.join(KINDS)}, all or none (default: all)",
    )
    p.add_argument(
        "--no-pdf",
        action="store_true",
        help="PNG figures only, no PDFs (about a third faster; report.html shows the PNGs either way)",
    )
    p.add_argument(
        "--where",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="only runs whose config matches (dotted key or env/agent/exploration/n/seed; "
        "VALUE may be a comma list; KEY!=VALUE excludes); repeatable, all must hold",
    )
    p.add_argument(
        "--group-by",
        action="append",
        default=[],
        metavar="KEY",
        help="also tell configurations apart by this config key (e.g. agent.lr); repeatable",
    )
    p.add_argument(
        "--x",
        choices=("episodes", "time", "both"),
        default="both",
        help="x-axis of the curve figures (default: both)",
    )
    p.add_argument("--sma-window", type=int, default=100, metavar="K", help="SMA window k (default: 100)")
    p.add_argument(
        "--loess-frac",
        type=float,
        default=None,
        metavar="F",
        help="LOESS fraction of the display-only DSMC lines (default: 0.25; it = 0)",
    )
    p.add_argument(
        "--bootstrap-reps",
        type=int,
        default=2000,
        metavar="N",
        help="bootstrap resamples of the rliable intervals (default: 2000, fixed seed 0)",
    )
    p.add_argument(
        "--horizon", metavar="H", help="DSMC horizon to report (default: the most common one per env)"
    )
    p.add_argument(
        "--include-incomplete",
        action="store_true",
        help="also report runs whose summary.json is not 'complete'",
    )
    p.add_argument(
        "--claims",
        metavar="NAME|FILE",
        help="evaluate a claims file (a name under conf/claims/, e.g. thesis, or a path): a table of "
        "verdicts at the top of the report and in tables/claims.{csv,md}",
    )
    p.add_argument("-q", "--quiet", action="store_true", help="no progress messages")
    p.set_defaults(func=run)


def _kinds(text: str) -> tuple[str, ...]:
    items = [t.strip() for t in text.split(",") if t.strip()]
    if items == ["all"]:
        return KINDS
    if items == ["none"]:
        return ()
    bad = [t for t in items if t not in KINDS]
    if bad or not items:
        what = ", ".join(bad) if bad else repr(text)
        raise DbqlError(f"--figures: unknown kind {what}; choose from {', '.join(KINDS)}, all, none")
    return tuple(items)


def _command(args: argparse.Namespace) -> str:
    """The command line that reproduces this report (non-default options only)."""
    options = [
        ("--out", args.out, None),
        ("--figures", args.figures, "all"),
        *(("--where", w, None) for w in args.where),
        *(("--group-by", g, None) for g in args.group_by),
        ("--x", args.x, "both"),
        ("--sma-window", args.sma_window, 100),
        ("--loess-frac", args.loess_frac, None),
        ("--horizon", args.horizon, None),
        ("--bootstrap-reps", args.bootstrap_reps, 2000),
        ("--claims", args.claims, None),
    ]
    words = ["dbql", "report", *args.paths]
    for flag, value, default in options:
        if value not in (None, "", default):
            words += [flag, str(value)]
    words += [
        flag
        for flag, on in (("--no-pdf", args.no_pdf), ("--include-incomplete", args.include_incomplete))
        if on
    ]
    return shlex.join(words)


def run(args: argparse.Namespace) -> int:
    from . import analysis, build  # pandas/matplotlib only when the command runs

    if args.sma_window < 1:
        raise DbqlError(f"--sma-window {args.sma_window}: must be >= 1")
    if args.loess_frac is not None and not 0.0 < args.loess_frac <= 1.0:
        raise DbqlError(f"--loess-frac {args.loess_frac}: must be in (0, 1]")
    if args.bootstrap_reps < 100:
        raise DbqlError(f"--bootstrap-reps {args.bootstrap_reps}: must be >= 100")
    params = analysis.Params(
        bootstrap_reps=args.bootstrap_reps,
        sma_window=args.sma_window,
        loess_frac=args.loess_frac if args.loess_frac is not None else analysis.smoothing.LOESS_FRAC,
        horizon=args.horizon,
    )
    axes = analysis.AXES if args.x == "both" else (args.x,)

    def progress(msg: str) -> None:
        print(f"dbql report: {msg}", file=sys.stderr, flush=True)

    result = build.make_report(
        args.paths,
        out=args.out,
        where=args.where,
        group_by=args.group_by,
        kinds=_kinds(args.figures),
        axes=axes,
        params=params,
        include_incomplete=args.include_incomplete,
        command=_command(args),
        progress=None if args.quiet else progress,
        claims_file=args.claims,
        pdf=not args.no_pdf,
    )
    from ..logger import attach  # logger=mlflow: the report becomes an artifact of each run

    attach(result.run_dirs, report=result.out)
    print(
        f"{result.html}  ({result.runs} runs, {len(result.skipped)} skipped; "
        f"{len(result.figures)} figures, {len([t for t in result.tables if t.latex])} tables)"
    )
    return 0
