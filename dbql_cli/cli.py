"""The ``dbql`` command: a thin dispatcher over the packages.

Each command's module is imported only when that command runs (``dbql report`` does not
import the DSMC code, nor ``dbql run`` the report's), except for ``dbql --help`` and
errors, which list them all.
"""

from __future__ import annotations

import argparse
import atexit
import logging
import os
import sys
import threading

from . import __version__
from .errors import DbqlError


def _add_models(sub: argparse._SubParsersAction) -> None:
    from . import models_cmd

    models_cmd.add_parser(sub)


def _add_dsmc(sub: argparse._SubParsersAction) -> None:
    from .dsmc import cli as dsmc_cli

    dsmc_cli.add_parser(sub)


def _add_report(sub: argparse._SubParsersAction) -> None:
    from .report import cli as report_cli

    report_cli.add_parser(sub)


def _add_run(sub: argparse._SubParsersAction) -> None:
    # `dbql run` goes to its Hydra app before argparse (see main); listed here for --help.
    sub.add_parser(
        "run", help="train: dbql run [--resume RUN_DIR] env=… agent=… n=… seed=… [-m]", add_help=False
    )


COMMANDS = {"models": _add_models, "dsmc": _add_dsmc, "report": _add_report, "run": _add_run}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of ``dbql``; with ``command``, of that one command only (its module alone
    is imported), else of every command."""
    parser = argparse.ArgumentParser(
        prog="dbql", description="Deep RL experiments on JANI models (DBQL, DQN, DSMC)."
    )
    parser.add_argument("--version", action="version", version=f"dbql {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, add in COMMANDS.items():
        if command in (None, name):
            add(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    """``dbql COMMAND ...``; returns the exit code. Without ``argv`` (the ``dbql`` script,
    ``python -m dbql_cli.cli``) it is the process's entry point, and once the command is
    done it ends the process at once (:func:`exit_now`)."""
    code = _run(sys.argv[1:] if argv is None else argv)
    if argv is None:
        exit_now(code)
    return code


def exit_now(code: int) -> None:
    """End the process with ``code`` after the exit handlers, without the interpreter's
    teardown: freeing the modules of torch, numba and the rest one by one takes 1–4 s
    (measured by bench/bench_startup.py) and does nothing a finished command needs.
    ``atexit`` handlers still run (logging's flush of dbql.log, multiprocessing's joins),
    and the standard streams are flushed. While another non-daemon thread runs, or a
    profiler or tracer (cProfile, coverage) is active and still has to write its results,
    the process exits normally."""
    if sys.getprofile() is not None or sys.gettrace() is not None:
        return
    main_thread = threading.main_thread()
    if any(t is not main_thread and t.is_alive() and not t.daemon for t in threading.enumerate()):
        return
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except (OSError, ValueError):  # closed, or a broken pipe
            pass
    os._exit(code)


def _run(argv: list[str]) -> int:
    logging.basicConfig(level=logging.WARNING, format="dbql: %(message)s")
    try:
        if argv[:1] == ["run"]:
            from .run_app import main as run_main

            return run_main(argv[1:])
        command = argv[0] if argv and argv[0] in COMMANDS else None
        if argv == ["--version"]:
            command = ""  # no command's module
        args = build_parser(command).parse_args(argv)
        return int(args.func(args) or 0)
    except DbqlError as exc:
        if os.environ.get("DBQL_DEBUG"):
            raise
        print(f"dbql: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("dbql: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
