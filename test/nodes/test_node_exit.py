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
            threading.Event().wait()   # forever

    base.exit_process(base.run_node(Saver, ["saver"], prog="saver",
                                    executor_factory=HangingExecutor))
""")


def test_a_hanging_teardown_ends_after_the_save_with_the_exit_code(tmp_path) -> None:
    script = tmp_path / "hanging_node.py"
    script.write_text(_HANGING_NODE)
    result = tmp_path / "result.txt"
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.Popen([sys.executable, str(script), str(result), "1.0"], env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 30
        while not result.with_suffix(".ready").exists():
            assert proc.poll() is None, proc.communicate()[0]
            assert time.monotonic() < deadline, "the node did not come up"
            time.sleep(0.05)
        proc.send_signal(signal.SIGINT)
        out, _ = proc.communicate(timeout=20)
    finally:
        if proc.poll() is None:
            proc.kill()
    assert result.read_text() == "saved"
    assert proc.returncode == 0, out
    assert "teardown did not finish" in out
