"""The ``dbql`` command: a thin dispatcher; each command's module is imported only when
that command runs (``dbql --help`` and errors list them all).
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
    """The parser of ``dbql``; with ``command``, of that command only (importing its module alone)."""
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
    """``dbql COMMAND ...``; returns the exit code. Without ``argv`` (the ``dbql`` script) it
    ends the process when the command is done (:func:`exit_now`)."""
    code = _run(sys.argv[1:] if argv is None else argv)
    if argv is None:
        exit_now(code)
    return code


def exit_now(code: int) -> None:
    """End the process after the ``atexit`` handlers and a flush of the standard streams,
    skipping the interpreter's slow teardown (not while another non-daemon thread runs or a
    profiler or tracer still has to write its results)."""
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
