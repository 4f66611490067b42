"""The ``dbql`` command: a thin dispatcher over the packages."""

from __future__ import annotations

import argparse
import logging
import os
import sys

from . import __version__
from .errors import DbqlError


def build_parser() -> argparse.ArgumentParser:
    from . import models_cmd

    parser = argparse.ArgumentParser(
        prog="dbql", description="Deep RL experiments on JANI models (DBQL, DQN, DSMC)."
    )
    parser.add_argument("--version", action="version", version=f"dbql {__version__}")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    models_cmd.add_parser(sub)
    __import__("dbql_cli.dsmc.cli", fromlist=["add_parser"]).add_parser(sub)  # dbql dsmc
    __import__("dbql_cli.report.cli", fromlist=["add_parser"]).add_parser(sub)  # dbql report
    # `dbql run` goes to its Hydra app before argparse (see main); listed here for --help.
    sub.add_parser(
        "run", help="train: dbql run [--resume RUN_DIR] env=… agent=… n=… seed=… [-m]", add_help=False
    )
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    logging.basicConfig(level=logging.WARNING, format="dbql: %(message)s")
    try:
        if argv[:1] == ["run"]:
            from .run_app import main as run_main

            return run_main(argv[1:])
        args = build_parser().parse_args(argv)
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
