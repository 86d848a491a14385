"""What every node shares: parameter declaration into the typed config, QoS profiles, scan
status reports, and the ``main()`` wrapper (clean exit on Ctrl-C / SIGTERM, clear message on a
bad configuration)."""
from __future__ import annotations

import math
import os
import signal
import sys
import threading
import time
from collections.abc import Callable, Sequence
from typing import NoReturn

import rclpy
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
from rclpy.node import Node
from rclpy.qos import (
    DurabilityPolicy,
    HistoryPolicy,
    QoSProfile,
    ReliabilityPolicy,
)

from ..config import ConfigError, Params, flatten_params, param_docs, params_from_flat
from ..conversions import make_header
from ..topics import SCAN_STATUS as SCAN_STATUS_TOPIC
from .spin import DrainingSpinner

__all__ = [
    "declare_params",
    "write_node_summary",
    "run_node",
    "exit_process",
    "ScanStatusReporter",
    "QOS_SENSOR",
    "QOS_IMU",
    "QOS_IMU_ODOMETRY",
    "QOS_INTERNAL",
    "QOS_LATCHED",
    "QOS_SCAN_STATUS",
    "SCAN_STATUS_TOPIC",
    "sensor_qos",
]

# Sensor input: best effort is compatible with every publisher (drivers and the bag player);
# the 16 MB shared-memory segment of config/fastdds_shm.xml keeps large clouds loss-free.
QOS_SENSOR = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=5,
                        reliability=ReliabilityPolicy.BEST_EFFORT)
# LIO-SAM keeps 2000 IMU messages: a slow subscriber with a short queue loses IMU data.
QOS_IMU = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                     reliability=ReliabilityPolicy.BEST_EFFORT)
# IMU-rate outputs: reliable, so that best-effort and reliable subscribers both match, and as
# deep as LIO-SAM's IMU queue, so that a subscriber busy with a cloud does not lose them; our
# own subscribers (image projection) take them reliably.
QOS_IMU_ODOMETRY = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=2000,
                              reliability=ReliabilityPolicy.RELIABLE)


def sensor_qos(params: Params, profile: QoSProfile) -> QoSProfile:
    """``profile`` (QOS_SENSOR or QOS_IMU) with ``params.sensorQosReliability``: reliable in
    lossless replay, where a message lost in transport under load changed the results."""
    if params.sensorQosReliability != "reliable":
        return profile
    return QoSProfile(history=profile.history, depth=profile.depth,
                      reliability=ReliabilityPolicy.RELIABLE)


# Between our own nodes: reliable with room, so that nothing is lost in transport; a stage
# that cannot keep up drops explicitly and reports it (ScanStatusReporter).
QOS_INTERNAL = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20,
                          reliability=ReliabilityPolicy.RELIABLE)
# Maps and paths that a viewer started later should still receive.
QOS_LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL)


# Scan statuses are acknowledgements (the lossless player waits for them): reliable, and
# transient-local so that a subscriber whose match with a publisher completes a moment after
# the first status still receives it.
QOS_SCAN_STATUS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=200,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)


def declare_params(node: Node) -> Params:
    """Declare every parameter of :class:`Params` on ``node`` (dotted names for sections) and
    return the validated config. Raises ConfigError naming the bad parameter."""
    defaults = flatten_params(Params())
    docs = param_docs()
    for name, default in defaults.items():
        # dynamic typing: LIO-SAM files write `lidarMinRange: 1` or `extrinsicRot: [-1, 0, ...]`
        # as integers; the typed config coerces instead of rclpy rejecting the file.
        node.declare_parameter(name, default, ParameterDescriptor(
            name=name, description=docs.get(name, ""), dynamic_typing=True))
    values = {name: node.get_parameter(name).value for name in defaults}
    overrides = getattr(node, "_parameter_overrides", {}) or {}
    unknown = sorted(set(overrides) - set(defaults) - {"use_sim_time"})
    if unknown:
        node.get_logger().warning(
            "ignoring unknown parameter(s) " + ", ".join(unknown) + " (typo? see config/params.yaml)")
    params = params_from_flat(values)

    def _reject_changes(changes) -> SetParametersResult:
        bad = [c.name for c in changes if c.name in defaults]
        if bad:
            return SetParametersResult(
                successful=False,
                reason=f"{', '.join(bad)}: read once at start; restart the node to change it")
        return SetParametersResult(successful=True)

    node.add_on_set_parameters_callback(_reject_changes)
    return params


class ScanStatusReporter:
    """Publishes what happened to each scan on ``lio_sam/scan_status`` so that every scan is
    accounted for (processed, skipped by the mapping gate, or dropped with a reason) and the
    lossless bag player knows when the pipeline is done with a scan."""

    def __init__(self, node: Node) -> None:
        self._node = node
        self._pub = node.create_publisher(DiagnosticArray, SCAN_STATUS_TOPIC, QOS_SCAN_STATUS)
        self.counts: dict[str, int] = {}

    def report(self, stamp_ns: int, outcome: str, *, reason: str = "", terminal: bool = False,
               level: int = DiagnosticStatus.OK, **values: object) -> None:
        """``terminal`` marks the end of the scan's way through the pipeline."""
        self.counts[outcome] = self.counts.get(outcome, 0) + 1
        msg = DiagnosticArray()
        msg.header = make_header(stamp_ns, "")
        kv = [KeyValue(key="terminal", value="1" if terminal else "0"),
              KeyValue(key="reason", value=reason)]
        kv += [KeyValue(key=str(k), value=str(v)) for k, v in values.items()]
        msg.status = [DiagnosticStatus(level=level, name=self._node.get_name(), message=outcome,
                                       values=kv)]
        self._pub.publish(msg)


def write_node_summary(node: Node, params: Params, summary: dict) -> None:
    """``<savePCDDirectory>/<node>_summary.json`` with the node's counters, when saving is on
    (slam_run points savePCDDirectory at the run folder and reads these files)."""
    if not params.savePCD or not params.savePCDDirectory:
        return
    import json
    from pathlib import Path

    try:
        out = Path(params.savePCDDirectory)
        out.mkdir(parents=True, exist_ok=True)
        (out / f"{node.get_name()}_summary.json").write_text(json.dumps(summary, indent=2, default=str))
    except OSError as exc:
        print(f"[{node.get_name()}] could not write its summary: {exc}", file=sys.stderr)


def _make_executor():
    # Not rclpy.experimental.EventsExecutor: with the Jazzy PyPI wheels an idle node on it used
    # most of a core, and spin() did not return after SIGINT / SIGTERM / try_shutdown, so
    # on_shutdown() (saving results) never ran.
    return SingleThreadedExecutor()


# Test hook (for slam_run's fault tests): ``ADAPTIVE_LIO_SAM_TEST_RAISE=<node>:<N>`` makes that
# node raise RuntimeError in its spin loop once it has reported N scan statuses
TEST_RAISE_ENV = "ADAPTIVE_LIO_SAM_TEST_RAISE"


def _test_raise_after(prog: str) -> int | None:

    name, _, count = os.environ.get(TEST_RAISE_ENV, "").partition(":")
    return int(count) if name == prog and count.isdigit() else None


# After a node has saved its results, the rest of its teardown (executor, node, context, the
# interpreter's atexit) is not worth waiting for: once in the CI suite an imu_preintegration
# that had written everything did not exit within 65 s, and slam_run had to kill it
_TEARDOWN_LIMIT_S = 3.0
# ... and once an image_projection stuck in teardown for 60 s without the watchdog's message:
# C code holding the GIL (DDS destruction) starves the watchdog thread. The kernel's alarm
# needs no GIL: this many seconds after the thread's limit, SIGALRM (default action) ends the
# process; slam_run reads that exit as "saved, teardown cut short" (runner/nodes.py)
_TEARDOWN_ALARM_MARGIN_S = 2


def _arm_teardown_watchdog(prog: str, code: int) -> None:
    def expire() -> None:
        time.sleep(_TEARDOWN_LIMIT_S)
        print(f"[{prog}] teardown did not finish {_TEARDOWN_LIMIT_S:.0f} s after saving; "
              "exiting without it (its results are saved)", file=sys.stderr, flush=True)
        os._exit(code)

    threading.Thread(target=expire, name="teardown_watchdog", daemon=True).start()
    if hasattr(signal, "alarm") and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGALRM, signal.SIG_DFL)
        signal.alarm(math.ceil(_TEARDOWN_LIMIT_S) + _TEARDOWN_ALARM_MARGIN_S)


def exit_process(code: int) -> NoReturn:
    """End a node process whose results are saved, skipping the interpreter's finalization
    (DDS and GTSAM destructors there can hang); a normal exit under cProfile, which writes
    its profile on the way out."""
    sys.stdout.flush()
    sys.stderr.flush()
    if sys.monitoring.get_tool(sys.monitoring.PROFILER_ID) is not None:
        sys.exit(code)
    os._exit(code)


def _sigint_once_rclpy_owns_it(signum, frame) -> None:
    # rclpy's handler shuts the context down (the spin loop ends, results are saved) and then
    # calls this one; Python's default would raise KeyboardInterrupt wherever the main thread
    # is, once in CI inside a Future.__del__ during teardown ("Exception ignored ... Traceback")
    if not rclpy.ok():
        return
    raise KeyboardInterrupt


def _hold_sigint_for_rclpy() -> None:
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGINT, _sigint_once_rclpy_owns_it)


def run_node(make_node: Callable[[], Node], args: Sequence[str] | None = None,
             *, prog: str = "node", executor_factory: Callable[[], object] | None = None) -> int:
    """Create, spin and tear down one node. A node with an ``on_shutdown()`` method gets it
    called after spinning stops (Ctrl-C, SIGTERM, or rclpy shutdown), so that results are saved;
    returns the process exit code. ``executor_factory`` replaces the default executor."""
    _hold_sigint_for_rclpy()
    rclpy.init(args=list(args) if args is not None else None)
    node = None
    code = 0
    try:
        node = make_node()
    except ConfigError as exc:
        print(f"[{prog}] configuration error: {exc}", file=sys.stderr)
        rclpy.try_shutdown()
        return 2
    executor = (executor_factory or _make_executor)()
    executor.add_node(node)
    # a loop rather than spin(): it exits as soon as the context shuts down, and the draining
    # spinner costs a third of spin_once's CPU per IMU message (see spin.py)
    spinner = DrainingSpinner(node, executor)
    raise_after = _test_raise_after(prog)
    try:
        while rclpy.ok():
            try:
                spinner.spin_once(timeout_sec=0.1)
            except Exception:
                if rclpy.ok():
                    # a take can fail while a SIGINT's shutdown is under way, just before ok()
                    # turns False (seen as an exit code 1 of a node slam_run had stopped)
                    time.sleep(0.2)
                if rclpy.ok():
                    raise
                break  # the context went down during the wait (Ctrl-C, SIGTERM)
            status = getattr(node, "status", None)   # the ScanStatusReporter of a scan node
            if raise_after is not None and status is not None and sum(status.counts.values()) >= raise_after:
                raise RuntimeError(f"{TEST_RAISE_ENV} test hook: {prog} raises after {raise_after} "
                                   "scan statuses")
    except (KeyboardInterrupt, ExternalShutdownException):
        pass
    finally:
        spinner.close()
        hook = getattr(node, "on_shutdown", None)
        if hook is not None:
            try:
                hook()
            except Exception as exc:
                print(f"[{prog}] error while saving at shutdown: {exc!r}", file=sys.stderr)
                code = 1
        _arm_teardown_watchdog(prog, code)
        try:
            executor.shutdown(timeout_sec=5.0)
        except Exception:
            pass
        node.destroy_node()
        rclpy.try_shutdown()
    return code
