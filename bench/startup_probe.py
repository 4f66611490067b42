"""Run ``dbql <args>`` in this process under a stack sampler and write where its time went.

    python bench/startup_probe.py OUT.json run env=elevators agent=dqn ...

Used by ``bench/bench_startup.py`` (which starts it with ``PYTHONPATH`` set to the tree it
measures, so it runs the old code as well as the new). It imports nothing of dbql before
``dbql_cli.cli.main`` runs, so the imports are measured as a user's process pays them.

A daemon thread looks at the main thread's stack every ``INTERVAL`` seconds and labels
the time since its previous look with the phase the stack is in (:func:`label`); a look
that comes ``LATE`` intervals late (the main thread held the GIL, as numba kernels do)
gives the time in between to the phase of the previous look:

- ``import <package>``: executing a module body or the import machinery, by the first
  package outside ``dbql_cli`` being imported (``dbql_cli`` when only its own modules are);
- otherwise the first of these phases that a frame on the stack belongs to: numba loading or compiling kernels;
  file writes (checkpoints, resume snapshot, logs); model loading (the env registry and
  compile cache); training (the episode loop); run set-up (the trainer's constructor and
  the rest of ``Trainer.run``); Hydra/OmegaConf (composition, job set-up, config objects);
  dbql's CLI (overrides, validation, the job plan);
- ``other`` for whatever matches none of these (reported with its innermost function).

``main()`` is called as the ``dbql`` script calls it (arguments in ``sys.argv``); if it
ends the process itself (``os._exit``), the record is written just before.

It writes the phases as a timeline of ``segments`` ``[phase, start, end, cpu_start,
cpu_end]`` (wall seconds since its first line; the process's CPU seconds, which a loaded
machine inflates much less than wall time), bracketed by stamps: ``spawn`` (set by the parent in
``DBQL_PROBE_SPAWN``, epoch seconds), ``first_line`` (this file's first statement: the
interpreter's start-up comes before it) and ``main_returned``; the parent adds the exit.
"""

import time

FIRST_LINE = time.time()
FIRST_PERF = time.perf_counter()
FIRST_CPU = time.process_time()  # the interpreter's start-up, in CPU seconds

import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import threading  # noqa: E402

INTERVAL = 0.002
LATE = 5  # a look this many intervals late: the main thread held the GIL in between

_THIS = os.path.abspath(__file__)
_IMPORT_FILES = ("<frozen importlib._bootstrap>", "<frozen importlib._bootstrap_external>")
#: (module prefix, function names or None for any) → phase; the first entry that matches a
#: frame anywhere on the stack wins (so the training loop outranks the Hydra job around it).
MARKERS = (
    ("numba.core.", None, "numba: load/compile kernels"),
    ("llvmlite", None, "numba: load/compile kernels"),
    ("dbql_cli.snapshot", None, "file writes"),
    ("dbql_cli.atomic", None, "file writes"),
    ("torch.serialization", None, "file writes"),
    ("dbql_cli.agents.policy", ("save_checkpoint", "make_checkpoint"), "file writes"),
    ("dbql_cli.nn.checkpoint", None, "file writes"),
    ("dbql_cli.train", ("checkpoint", "_save_checkpoint", "write_logs"), "file writes"),
    ("dbql_cli.envs.registry", None, "model loading"),
    ("dbql_cli.envs.cache", None, "model loading"),
    ("dbql_cli.envs.compile", None, "model loading"),
    ("dbql_cli.train", ("run_episode",), "training (episodes)"),
    ("dbql_cli.train", None, "run set-up (agent, exploration, buffers)"),
    ("dbql_cli.agents", None, "run set-up (agent, exploration, buffers)"),
    ("dbql_cli.exploration", None, "run set-up (agent, exploration, buffers)"),
    ("dbql_cli.compiled_steps", None, "run set-up (agent, exploration, buffers)"),
    ("dbql_cli.nn", None, "run set-up (agent, exploration, buffers)"),
    ("hydra", None, "Hydra/OmegaConf (composition, job set-up)"),
    ("omegaconf", None, "Hydra/OmegaConf (composition, job set-up)"),
    ("dbql_cli", None, "dbql CLI (overrides, validation, job plan)"),
)

_code_cache: dict = {}


def _code_rank(frame) -> int:
    """The index in :data:`MARKERS` of the first marker a frame's function matches."""
    code = frame.f_code
    try:
        return _code_cache[code]
    except KeyError:
        pass
    module = str(frame.f_globals.get("__name__", ""))
    rank = len(MARKERS)
    for i, (prefix, names, _) in enumerate(MARKERS):
        if (module == prefix or module.startswith(prefix)) and (names is None or code.co_name in names):
            rank = i
            break
    _code_cache[code] = rank
    return rank


def _importing(frame) -> str | None:
    """The package a frame is importing, if it is a module body or the import machinery."""
    code = frame.f_code
    if code.co_filename in _IMPORT_FILES:
        if code.co_name == "_find_and_load":
            name = frame.f_locals.get("name")
            return str(name).split(".")[0] if name else "?"
        return "?"
    if code.co_name == "<module>" and code.co_filename != _THIS and not code.co_filename.startswith("<"):
        return str(frame.f_globals.get("__name__", "?")).split(".")[0]
    return None


def label(frame) -> str:
    stack = []
    while frame is not None:
        stack.append(frame)
        frame = frame.f_back
    stack.reverse()  # outermost first
    package = None
    for f in stack:
        p = _importing(f)
        if p is None or p == "?":
            continue
        if package is None or package == "dbql_cli":
            package = p
        if package != "dbql_cli":
            break
    if package is not None:
        return f"import {package}"
    if any(f.f_code.co_filename in _IMPORT_FILES for f in stack):
        return "import ?"
    rank = min((_code_rank(f) for f in stack), default=len(MARKERS))
    if rank < len(MARKERS):
        return MARKERS[rank][2]
    inner = stack[-1] if stack else None
    if inner is None:
        return "other"
    return f"other ({inner.f_globals.get('__name__', '?')}.{inner.f_code.co_name})"


def main() -> int:
    out, argv = sys.argv[1], sys.argv[2:]
    segments: list[list] = []  # [phase, start, end, cpu start, cpu end] (seconds since the first line)
    main_id = threading.get_ident()
    stop = threading.Event()

    def add(phase: str, start: float, end: float, cpu_start: float, cpu_end: float) -> None:
        if segments and segments[-1][0] == phase:
            segments[-1][2], segments[-1][4] = end, cpu_end
        else:
            segments.append([phase, start, end, cpu_start, cpu_end])

    def sample() -> None:
        last, last_cpu = time.perf_counter() - FIRST_PERF, time.process_time()
        previous = None
        while not stop.wait(INTERVAL):
            frame = sys._current_frames().get(main_id)
            now, cpu = time.perf_counter() - FIRST_PERF, time.process_time()
            phase = label(frame) if frame is not None else "other"
            if previous is not None and now - last > LATE * INTERVAL:
                # The main thread held the GIL since the last look (a compiled kernel does):
                # that time belongs to the phase it was in then, not to the one it is in now,
                # which is often a write that released the GIL (issue 19: the episode loop's
                # kernels had been counted as "file writes").
                split = now - INTERVAL
                split_cpu = last_cpu + (cpu - last_cpu) * (split - last) / (now - last)
                add(previous, last, split, last_cpu, split_cpu)
                last, last_cpu = split, split_cpu
            add(phase, last, now, last_cpu, cpu)
            previous, last, last_cpu = phase, now, cpu

    sampler = threading.Thread(target=sample, daemon=True)
    before_sampler = time.perf_counter()
    written: list[bool] = []

    def record(rc: int | None) -> None:
        """Write the record once: when ``main`` returns, or when it ends the process."""
        if written:
            return
        written.append(True)
        returned, returned_cpu = time.time(), time.process_time()
        stop.set()
        sampler.join()
        data = {
            "spawn": float(os.environ.get("DBQL_PROBE_SPAWN", "nan")),
            "first_line": FIRST_LINE,
            "first_cpu": FIRST_CPU,
            "main_returned": returned,
            "returned_cpu": returned_cpu,
            "sampled_from": before_sampler - FIRST_PERF,
            "segments": segments,
            "interval": INTERVAL,
            "rc": rc,
        }
        with open(out, "w", encoding="utf-8") as fh:
            json.dump(data, fh, indent=1)

    real_exit = os._exit

    def exit_recorded(code: int) -> None:  # dbql's own exit (cli.exit_now): record, then exit
        record(code)
        real_exit(code)

    os._exit = exit_recorded
    sampler.start()
    sys.argv = ["dbql", *argv]  # main() reads them, as the `dbql` script calls it
    rc = None
    try:
        from dbql_cli.cli import main as dbql_main

        rc = int(dbql_main() or 0)
    finally:
        record(rc)
    return rc or 0


if __name__ == "__main__":
    sys.exit(main())
