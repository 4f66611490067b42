"""The ``dbql`` command: a thin dispatcher; each command's module is imported only when
that command runs (``dbql --help`` and errors list them all).
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import logging
import os
import sys
import threading

from . import __version__
from .errors import DbqlError

#: Each command's module (``add_parser``); `dbql run` goes to its Hydra app before argparse
#: (see _run) and is listed for --help only.
COMMANDS = {"models": ".models_cmd", "dsmc": ".dsmc.cli", "report": ".report.cli", "run": None}


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The parser of ``dbql``; with ``command``, of that command only (importing its module alone)."""
    parser = argparse.ArgumentParser(
        prog="dbql", description="Deep RL experiments on JANI models (DBQL, DQN, DSMC)."
    )
    parser.add_argument("--version", action="version", version=f"dbql {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        if command not in (None, name):
            continue
        if module is None:
            sub.add_parser(
                name, help="train: dbql run [--resume RUN_DIR] env=… agent=… n=… seed=… [-m]", add_help=False
            )
        else:
            importlib.import_module(module, __package__).add_parser(sub)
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
