"""A node process ends once its results are saved, even when the rest of its teardown hangs
(seen once in CI: an imu_preintegration that had written everything did not exit in 65 s)."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import textwrap
import time

import pytest

pytest.importorskip("rclpy", reason="needs the ROS 2 wheels")

pytestmark = pytest.mark.ros

# a node whose executor's shutdown never returns, run through run_node like every node
_HANGING_NODE = textwrap.dedent("""
    import sys, threading
    from pathlib import Path
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from adaptive_lio_sam.nodes import base

    base._TEARDOWN_LIMIT_S = float(sys.argv[2])
    out = Path(sys.argv[1])

    class Saver(Node):
        def __init__(self):
            super().__init__("saver")
            out.with_suffix(".ready").write_text("ready")

        def on_shutdown(self):
            out.write_text("saved")

    class HangingExecutor(SingleThreadedExecutor):
        def shutdown(self, timeout_sec=None):
            if sys.argv[3:] == ["gil"]:
                # C code that never lets go of the GIL (a regular expression backtracking
                # for ever): the watchdog thread cannot run
                import re
                re.match(r"(a+)+$", "a" * 64 + "b")
            threading.Event().wait()   # forever

    base.exit_process(base.run_node(Saver, ["saver"], prog="saver",
                                    executor_factory=HangingExecutor))
""")


def _start_node(tmp_path, source: str, *args: str):
    """The node script's process and the path of its result file (``.ready`` beside it
    once the node is up)."""
    script = tmp_path / "node.py"
    script.write_text(source)
    result = tmp_path / "result.txt"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen([sys.executable, str(script), str(result), *args], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    return proc, result


def _wait_for(path, proc, what: str, limit_s: float = 30.0) -> None:
    deadline = time.monotonic() + limit_s
    while not path.exists():
        assert proc.poll() is None, proc.communicate()[0]
        assert time.monotonic() < deadline, what
        time.sleep(0.02)


def _interrupt_once_up(proc, result, timeout: float) -> tuple[str, float]:
    """SIGINT to the node once it is up; its output and the seconds it took to end."""
    try:
        _wait_for(result.with_suffix(".ready"), proc, "the node did not come up")
        proc.send_signal(signal.SIGINT)
        start = time.monotonic()
        out, _ = proc.communicate(timeout=timeout)
        return out, time.monotonic() - start
    finally:
        if proc.poll() is None:
            proc.kill()


def test_a_hanging_teardown_ends_after_the_save_with_the_exit_code(tmp_path) -> None:
    proc, result = _start_node(tmp_path, _HANGING_NODE, "1.0")
    out, _ = _interrupt_once_up(proc, result, timeout=20)
    assert result.read_text() == "saved"
    assert proc.returncode == 0, out
    assert "teardown did not finish" in out


# a node whose save takes a second, to be interrupted again while it saves
_SLOW_SAVER = textwrap.dedent("""
    import sys, time
    from pathlib import Path
    from rclpy.node import Node
    from adaptive_lio_sam.nodes import base

    out = Path(sys.argv[1])

    class SlowSaver(Node):
        def __init__(self):
            super().__init__("slow_saver")
            out.with_suffix(".ready").write_text("ready")

        def on_shutdown(self):
            out.with_suffix(".saving").write_text("saving")
            time.sleep(1.0)
            out.write_text("saved")

    base.exit_process(base.run_node(SlowSaver, ["slow_saver"], prog="slow_saver"))
""")


def test_a_teardown_that_holds_the_gil_is_ended_by_the_kernel_alarm(tmp_path) -> None:
    """Seen in CI: an image_projection that had saved hung in teardown without the watchdog's
    message (C code held the GIL) until slam_run killed it 65 s later and failed the run. The
    alarm ends it with SIGALRM, which slam_run reads as saved (runner/nodes.py)."""
    from adaptive_lio_sam.nodes import base
    from adaptive_lio_sam.runner.nodes import CLEAN_EXITS, TEARDOWN_ALARM_EXIT

    proc, result = _start_node(tmp_path, _HANGING_NODE, "1.0", "gil")
    out, took = _interrupt_once_up(proc, result, timeout=30)
    assert result.read_text() == "saved"
    assert proc.returncode == TEARDOWN_ALARM_EXIT, out
    assert TEARDOWN_ALARM_EXIT in CLEAN_EXITS
    assert "teardown did not finish" not in out   # the thread never got the GIL
    assert took < 1.0 + base._TEARDOWN_ALARM_MARGIN_S + 10


def test_a_second_sigint_while_saving_does_not_interrupt_the_save(tmp_path) -> None:
    """Python's default SIGINT handler would raise KeyboardInterrupt inside on_shutdown (the
    save lost, a traceback printed); the user's second Ctrl-C must not cost the results."""
    proc, result = _start_node(tmp_path, _SLOW_SAVER)
    try:
        _wait_for(result.with_suffix(".ready"), proc, "the node did not come up")
        proc.send_signal(signal.SIGINT)
        _wait_for(result.with_suffix(".saving"), proc, "the first SIGINT did not start the save")
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert result.read_text() == "saved", out
    assert proc.returncode == 0, out
    assert "Traceback" not in out and "KeyboardInterrupt" not in out, out
