"""``dbql dsmc PATH...``: evaluate every checkpoint of runs (spec §6)."""

from __future__ import annotations

import argparse
import sys

from ..errors import DbqlError
from .bounds import SequentialSchedule
from .runner import CSV_NAME, DsmcOptions, discover_runs, parse_horizon, run_dsmc


def _eps(value: str) -> float | None:
    if value.strip().lower() in ("none", "off"):
        return None
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'none', got {value!r}") from None


def _horizons(value: str) -> list[int | None]:
    try:
        return [parse_horizon(v) for v in value.split(",") if v.strip()]
    except DbqlError as exc:
        raise argparse.ArgumentTypeError(str(exc)) from None


def add_parser(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "dsmc",
        help="evaluate every checkpoint of runs (exact and statistical model checking)",
        description=(
            "Evaluate the greedy policy of every checkpoint of the runs under PATH (run "
            "directories or a multirun directory): exactly on the compiled model and/or by "
            "statistical model checking with N from the Okamoto bound. Results and the "
            f"references (optimal and uniform random policy) go to {CSV_NAME} in each run directory; checkpoints already "
            "evaluated are skipped unless --force."
        ),
    )
    p.add_argument("paths", nargs="+", metavar="PATH", help="run directories or directories containing runs")
    p.add_argument("--method", choices=("exact", "smc", "both"), default="both", help="default: both")
    p.add_argument("--eps-grp", type=float, default=0.01, metavar="EPS", help="±ε for GRP (default 0.01)")
    p.add_argument(
        "--eps-return", type=_eps, default=1.0, metavar="EPS",
        help="±ε for the expected return (default 1; 'none': N from --eps-grp alone)",
    )  # fmt: skip
    p.add_argument("--delta", type=float, default=0.05, help="1 − confidence (default 0.05)")
    p.add_argument(
        "--horizon", type=_horizons, action="append", default=None, metavar="H[,H...]",
        help="decisions per run, or 'inf'; repeatable (default: the run's step limit T, and inf)",
    )  # fmt: skip
    p.add_argument(
        "--sequential", action="store_true", help="SMC stops early once the intervals are within ±ε"
    )
    p.add_argument("--force", action="store_true", help="re-evaluate checkpoints that have rows already")
    p.add_argument(
        "--jobs", "-j", type=int, default=None, metavar="N", help="parallel processes (default: cores)"
    )
    p.add_argument("--seed", type=int, default=0, help="SMC seed (default 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    options = DsmcOptions(
        method=args.method,
        eps_grp=args.eps_grp,
        eps_return=args.eps_return,
        delta=args.delta,
        horizons=None if args.horizon is None else [h for hs in args.horizon for h in hs],
        sequential=args.sequential,
        force=args.force,
        jobs=args.jobs,
        seed=args.seed,
    ).validated()
    discover_runs(args.paths)  # a path without runs fails before anything is printed
    if options.method != "exact":
        p = options.precision()
        n = SequentialSchedule.for_precision(p).max_runs if options.sequential else p.fixed_n()
        what = "at most " if options.sequential else ""
        print(
            f"dbql: SMC with {what}{n:,} runs per checkpoint and horizon (ε_GRP={p.eps_grp}, "
            f"ε_return={p.eps_return}, δ={p.delta}, returns in [{p.return_low:g}, {p.return_high:g}])",
            file=sys.stderr,
        )

    def report(msg: str) -> None:
        print(f"dbql: {msg}", file=sys.stderr)

    summary = run_dsmc(args.paths, options, progress=not args.no_progress, report=report)
    print(
        f"{summary.runs} run(s): {summary.evaluated} checkpoint(s) evaluated, {summary.skipped} already done, "
        f"{len(summary.failures)} failed; {summary.rows} row(s) written to {CSV_NAME}"
    )
    return 0 if summary.ok else 1
