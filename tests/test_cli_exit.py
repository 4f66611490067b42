"""`dbql` as a process's entry point ends it right after the command (cli.exit_now): the
exit code, the exit handlers and the flushed streams are kept; another running thread
is waited for; called with arguments (tests, notebooks), main() just returns."""

from __future__ import annotations

import subprocess
import sys

from dbql_cli.cli import main

SCRIPT = """
import atexit, sys, threading
from dbql_cli.cli import main
atexit.register(lambda: print("exit handler ran", flush=True))
done = threading.Event()
if "--thread" in sys.argv:  # a non-daemon thread that runs until main() has returned
    sys.argv.remove("--thread")
    threading.Thread(target=lambda: (done.wait(60), print("thread finished", flush=True))).start()
print("buffered before main", end="")  # no newline, no flush: exit_now must flush it
code = main()
print("main returned", code)
done.set()
sys.exit(code)
"""


def _run(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-c", SCRIPT, *args], capture_output=True, text=True, timeout=300, check=False
    )


def test_the_entry_point_ends_the_process_with_the_commands_code():
    proc = _run("run", "agent=no_such_agent")
    assert proc.returncode == 2
    assert "dbql: error: unknown agent 'no_such_agent'" in proc.stderr
    assert "buffered before main" in proc.stdout
    assert "exit handler ran" in proc.stdout
    assert "main returned" not in proc.stdout  # the process ended inside main()


def test_a_running_thread_keeps_the_normal_exit():
    proc = _run("--thread", "run", "agent=no_such_agent")
    assert proc.returncode == 2
    assert "main returned 2" in proc.stdout
    assert "thread finished" in proc.stdout
    assert "exit handler ran" in proc.stdout


def test_main_with_arguments_returns(capsys):
    assert main(["run", "agent=no_such_agent"]) == 2
    assert "unknown agent 'no_such_agent'" in capsys.readouterr().err
