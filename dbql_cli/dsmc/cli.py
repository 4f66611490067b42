"""``dbql dsmc PATH...``: evaluate every checkpoint of runs (spec §6)."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from ..errors import DbqlError
from .bounds import SequentialSchedule
from .runner import CSV_NAME, METHODS, DsmcOptions, discover_runs, options_for, parse_horizon, run_dsmc


def _eps(value: str) -> float | None:
    if value.strip().lower() in ("none", "off"):
        return None
    try:
        return float(value)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number or 'none', got {value!r}") from None


def _horizons(value: str) -> list[int | str]:
    """Horizons as a config section writes them: decisions, or ``inf``."""
    try:
        return ["inf" if h is None else h for h in (parse_horizon(v) for v in value.split(",") if v.strip())]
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
    # Defaults (None) come from each run's own `dsmc` section, then from DsmcOptions; a flag overrides both.
    p.add_argument("--method", choices=METHODS, help="default: the run's dsmc.method, else both")
    p.add_argument("--eps-grp", type=float, metavar="EPS", help="±ε for GRP (default: the run's, else 0.01)")
    p.add_argument(
        "--eps-return",
        type=_eps,
        default=_UNSET,
        metavar="EPS",
        help="±ε for the expected return (default: the run's, else 1; 'none': N from --eps-grp alone)",
    )
    p.add_argument("--delta", type=float, help="1 − confidence (default: the run's, else 0.05)")
    p.add_argument(
        "--horizon",
        type=_horizons,
        action="append",
        metavar="H[,H...]",
        help="decisions per run, or 'inf'; repeatable (default: the run's dsmc.horizons, else its step limit T and inf)",
    )
    p.add_argument(
        "--sequential",
        action="store_true",
        default=None,
        help="SMC stops early once the intervals are within ±ε (default: the run's dsmc.sequential)",
    )
    p.add_argument("--force", action="store_true", help="re-evaluate checkpoints that have rows already")
    p.add_argument("--jobs", "-j", type=int, metavar="N", help="parallel processes (default: cores)")
    p.add_argument("--seed", type=int, help="SMC seed (default: the run's dsmc.seed, else 0)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    p.set_defaults(func=run)


#: ``--eps-return`` not given (None is a value of its own: "N from --eps-grp alone").
_UNSET = object()


def overrides_from(args: argparse.Namespace) -> dict[str, Any]:
    """The options given explicitly on the command line (they override each run's config)."""
    given = {k: getattr(args, k) for k in ("method", "eps_grp", "delta", "sequential", "seed", "jobs")}
    given["horizons"] = None if args.horizon is None else [h for hs in args.horizon for h in hs]
    given["force"] = args.force or None
    out = {k: v for k, v in given.items() if v is not None}
    if args.eps_return is not _UNSET:
        out["eps_return"] = args.eps_return
    return out


def run(args: argparse.Namespace) -> int:
    overrides = overrides_from(args)
    DsmcOptions.from_mapping(overrides)  # bad flags fail before anything is printed
    runs = discover_runs(args.paths)  # a path without runs fails before anything is printed
    described = set()
    for run_dir in runs:
        try:
            options = options_for(run_dir, overrides)
        except DbqlError:
            continue  # reported with the run's failure below
        if options.method == "exact":
            continue
        p = options.precision()
        n = SequentialSchedule.for_precision(p).max_runs if options.sequential else p.fixed_n()
        what = "at most " if options.sequential else ""
        line = (
            f"dbql: SMC with {what}{n:,} runs per checkpoint and horizon (ε_GRP={p.eps_grp}, "
            f"ε_return={p.eps_return}, δ={p.delta}, returns in [{p.return_low:g}, {p.return_high:g}])"
        )
        if line not in described:
            described.add(line)
            print(line, file=sys.stderr)

    def report(msg: str) -> None:
        print(f"dbql: {msg}", file=sys.stderr)

    summary = run_dsmc(args.paths, overrides=overrides, progress=not args.no_progress, report=report)
    print(
        f"{summary.runs} run(s): {summary.evaluated} checkpoint(s) evaluated, {summary.skipped} already done, "
        f"{len(summary.failures)} failed; {summary.rows} row(s) written to {CSV_NAME}"
    )
    return 0 if summary.ok else 1
