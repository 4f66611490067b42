"""Run dbql's benchmarks and write ``docs/benchmarks.md``.

    python -m bench.run                 # every bench/bench_*.py module (what `make bench` runs)
    python -m bench.run envs dsmc       # only these; the other sections of the file are kept
    python -m bench.run --quick         # fast smoke version of the same measurements
    python -m bench.run --list          # the modules there are
    python -m bench.run startup --baseline ../old   # modules that compare against an older
                                        # tree (bench_startup) measure that one too

Each module ``bench/bench_<name>.py`` exposes ``run(quick: bool = False) -> str`` returning a
Markdown section (a module whose ``run`` also takes ``baseline`` gets ``--baseline``). In the file, a module's section sits between ``<!-- bench:<name> -->``
and ``<!-- /bench:<name> -->``, stamped with when, how and on what it was measured; a run
rewrites the header and the sections of the modules it ran and keeps every other section
as it was, so partial runs lose nothing. A module that fails keeps its previous section
and makes the command exit non-zero. The file is written atomically.
"""

from __future__ import annotations

import argparse
import datetime as dt
import importlib
import importlib.metadata
import inspect
import os
import platform
import re
import sys
import time
import traceback
from pathlib import Path

from bench.common import project_path

BENCH_DIR = Path(__file__).resolve().parent
PROJECT_ROOT = BENCH_DIR.parent
DEFAULT_OUTPUT = PROJECT_ROOT / "docs" / "benchmarks.md"
# Sections appear in this order; modules not listed follow alphabetically.
ORDER = ("envs", "train", "agents", "exploration", "grid", "startup", "dsmc", "report")

_SECTION = re.compile(r"<!-- bench:([\w-]+) -->\n(.*?)\n?<!-- /bench:\1 -->", re.DOTALL)


def discover() -> list[str]:
    """Names of the benchmark modules (``bench/bench_<name>.py``), in section order."""
    return sort_names(p.stem.removeprefix("bench_") for p in BENCH_DIR.glob("bench_*.py"))


def sort_names(names) -> list[str]:
    rank = {name: i for i, name in enumerate(ORDER)}
    return sorted(set(names), key=lambda n: (rank.get(n, len(ORDER)), n))


def parse_sections(text: str) -> dict[str, str]:
    """``{name: body}`` of the marked sections of an existing benchmarks file."""
    return {m.group(1): m.group(2) for m in _SECTION.finditer(text)}


def _version(dist: str) -> str:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return "not installed"


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine() or "unknown CPU"


def _nproc() -> int:
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def machine() -> dict[str, str]:
    return {
        "nproc": str(_nproc()),
        "cpu": _cpu_model(),
        "os": f"{platform.system()} {platform.release()}",
        "python": platform.python_version(),
        "numpy": _version("numpy"),
        "torch": _version("torch"),
        "momba": _version("momba"),
        "gymnasium": _version("gymnasium"),
    }


def _versions(m: dict[str, str]) -> str:
    return f"Python {m['python']}, numpy {m['numpy']}, torch {m['torch']}, momba {m['momba']}, gymnasium {m['gymnasium']}"


def header(now: str, command: str, ran: list[str], failed: list[str], m: dict[str, str]) -> str:
    failures = f"; failed: {', '.join(failed)} (previous sections kept)" if failed else ""
    return "\n".join(
        [
            "# Benchmarks",
            "",
            "Written by `make bench` (`python -m bench.run [MODULE...] [--quick]`, see `bench/run.py`);",
            "do not edit by hand. Every speed is measured against its baseline *in the same run* and",
            "reported as a ratio, because these machines are noisy. A partial run replaces only the",
            "sections of the modules it ran; each section says when and where it was measured.",
            "",
            f"- Last run: {now}: `{command}` (measured: {', '.join(ran) or 'none'}{failures})",
            f"- Machine: {m['nproc']} CPUs (`nproc`), {m['cpu']}, {m['os']}",
            f"- Software: {_versions(m)}",
            "",
        ]
    )


def stamp(now: str, command: str, quick: bool, m: dict[str, str]) -> str:
    mode = "quick (smoke) run: numbers are rough" if quick else "full run"
    return f"_Measured {now} by `{command}` ({mode}) on {m['nproc']} CPUs, {m['cpu']}; {_versions(m)}._"


def with_stamp(body: str, line: str) -> str:
    """The section with its stamp line below its heading (if it starts with one)."""
    body = body.strip()
    first, _, rest = body.partition("\n")
    if first.startswith("#"):
        return f"{first}\n\n{line}\n\n{rest.strip()}"
    return f"{line}\n\n{body}"


def render(head: str, sections: dict[str, str]) -> str:
    parts = [head]
    for name in sort_names(sections):
        parts.append(f"<!-- bench:{name} -->\n{sections[name].strip()}\n<!-- /bench:{name} -->\n")
    return "\n".join(parts)


def main(argv: list[str] | None = None) -> int:
    argv = sys.argv[1:] if argv is None else argv
    available = discover()
    parser = argparse.ArgumentParser(prog="python -m bench.run", description=__doc__.splitlines()[0])
    parser.add_argument(
        "modules",
        nargs="*",
        metavar="MODULE",
        help=f"modules to run (default: all of {', '.join(available)})",
    )
    parser.add_argument("--quick", action="store_true", help="a fast smoke version of every measurement")
    parser.add_argument(
        "--output", type=Path, default=DEFAULT_OUTPUT, help="file to write (default: docs/benchmarks.md)"
    )
    parser.add_argument("--list", action="store_true", help="list the benchmark modules and exit")
    parser.add_argument(
        "--baseline",
        metavar="DIR",
        help="an older source tree to measure against, for the modules that take one (startup; "
        "default: theirs, e.g. the tag v0.1.0)",
    )
    args = parser.parse_args(argv)
    if args.list:
        print("\n".join(available))
        return 0
    unknown = [name for name in args.modules if name not in available]
    if unknown:
        parser.error(f"unknown benchmark module(s) {', '.join(unknown)}; available: {', '.join(available)}")
    selected = sort_names(args.modules) if args.modules else available

    from dbql_cli.atomic import atomic_write_text

    words = [project_path(a) if argv[i - 1 : i] == ["--baseline"] else a for i, a in enumerate(argv)]
    command = " ".join(["python -m bench.run", *words])
    m = machine()
    sections = parse_sections(args.output.read_text(encoding="utf-8")) if args.output.is_file() else {}
    failed: list[str] = []
    ran: list[str] = []
    for name in selected:
        print(f"bench {name}: running{' (quick)' if args.quick else ''} ...", file=sys.stderr, flush=True)
        started = time.perf_counter()
        now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
        try:
            module = importlib.import_module(f"bench.bench_{name}")
            extra = (
                {"baseline": args.baseline} if "baseline" in inspect.signature(module.run).parameters else {}
            )
            body = module.run(quick=args.quick, **extra)
            if not isinstance(body, str):
                raise TypeError(f"bench_{name}.run() returned {type(body).__name__}, not str")
        except Exception:
            traceback.print_exc()
            failed.append(name)
            kept = "kept its previous section" if name in sections else "has no section"
            print(f"bench {name}: FAILED; the file {kept}", file=sys.stderr, flush=True)
        else:
            sections[name] = with_stamp(body, stamp(now, command, args.quick, m))
            ran.append(name)
            print(f"bench {name}: done in {time.perf_counter() - started:.1f} s", file=sys.stderr, flush=True)
        if ran:  # after every module, so that an interrupted run keeps what it measured
            now = dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC")
            atomic_write_text(args.output, render(header(now, command, ran, failed, m), sections))
    if not ran:
        print(f"bench: nothing measured; {args.output} unchanged", file=sys.stderr)
    else:
        print(f"bench: wrote {args.output}", file=sys.stderr)
    if failed:
        print(f"bench: failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
