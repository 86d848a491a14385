"""slam_run's stop of its node processes: bounded, and robust to a SIGINT that a process
swallows (one that lands while Python imports is "ignored" in an importlib callback)."""
from __future__ import annotations

import sys
import textwrap
import time

from adaptive_lio_sam.runner.nodes import NodeProcesses

# a process that swallows its first SIGINT (as an import's weakref callback does) and ends on
# the next one with exit code 0
_SWALLOWS_ONE = textwrap.dedent("""
    import signal, sys, time
    from pathlib import Path
    seen = []
    def handler(signum, frame):
        seen.append(signum)
        if len(seen) >= 2:
            sys.exit(0)
    signal.signal(signal.SIGINT, handler)
    Path(sys.argv[1]).write_text("up")
    while True:
        time.sleep(0.01)
""")


def _start(tmp_path, name: str, source: str) -> NodeProcesses:
    script = tmp_path / f"{name}.py"
    script.write_text(source)
    procs = NodeProcesses(tmp_path, env={})
    procs.start(name, [sys.executable, str(script), str(tmp_path / f"{name}.up")])
    deadline = time.monotonic() + 20
    while not (tmp_path / f"{name}.up").exists():
        assert time.monotonic() < deadline, "the process did not come up"
        time.sleep(0.02)
    return procs


def test_a_swallowed_sigint_is_repeated_until_the_process_ends(tmp_path) -> None:
    procs = _start(tmp_path, "swallower", _SWALLOWS_ONE)
    start = time.monotonic()
    procs.stop(["swallower"], timeout=30.0, resend_s=0.5)
    took = time.monotonic() - start
    procs.close()
    assert procs.procs["swallower"].returncode == 0      # ended by the second SIGINT
    assert took < 5.0                                      # not by the 30 s timeout


def test_a_process_that_ignores_sigint_is_terminated_after_the_timeout(tmp_path) -> None:
    source = _SWALLOWS_ONE.replace("if len(seen) >= 2:", "if False:")
    procs = _start(tmp_path, "ignorer", source)
    start = time.monotonic()
    procs.stop(["ignorer"], timeout=1.5, resend_s=0.5)
    took = time.monotonic() - start
    procs.close()
    assert procs.procs["ignorer"].returncode not in (0, None)   # SIGTERM
    assert 1.5 <= took < 8.0
