"""What slam_run watches while a bag plays: scan statuses, interval-policy diagnostics, the pose
of every mapping cycle (the trajectory of last resort if map_optimization dies), and the CPU and
resident memory of every node process (sampled with psutil at 1 Hz)."""
from __future__ import annotations

import threading
import time
from collections import defaultdict
from collections.abc import Callable

import psutil
import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions

from ..config import Params
from ..conversions import odometry_to_pose, stamp_to_ns
from ..nodes.base import QOS_INTERNAL, QOS_SCAN_STATUS
from ..nodes.spin import DrainingSpinner
from ..runfolder import Observations
from ..topics import MAPPING_ODOMETRY, POLICY_DIAGNOSTICS, SCAN_STATUS

__all__ = ["RunMonitor"]


class RunMonitor:
    def __init__(self, params: Params, sample_period: float = 1.0) -> None:
        self.params = params
        self.sample_period = sample_period
        self.scan_status: dict[int, dict] = defaultdict(dict)   # stamp_ns -> node -> outcome
        self._scans = Observations()     # each scan's final status (terminal, duplicates)
        self.policy: list[dict] = []
        self.poses: list[tuple[float, object]] = []              # (stamp s, 4x4) per mapping cycle
        self.resources: dict[str, list[tuple[float, float, float]]] = defaultdict(list)
        self.cpu_seconds: dict[str, float] = {}
        self._procs: dict[str, psutil.Process] = {}
        self._last_status_wall = time.monotonic()
        self._stop_sampling = threading.Event()
        self._t0 = time.monotonic()
        self.missing_endpoints: list[str] = []
        self._context = rclpy.Context()
        # slam_run handles Ctrl-C / SIGTERM itself (stop the nodes, keep their results): rclpy's
        # handlers would only shut this context down, silently. No args: rcl would read
        # slam_run's own command line, and take `-p NAME:=VALUE` for deprecated remap rules
        rclpy.init(args=[], context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node("slam_monitor", context=self._context)
        qos = QoSProfile(depth=500, reliability=ReliabilityPolicy.RELIABLE)
        self.node.create_subscription(DiagnosticArray, SCAN_STATUS, self._on_status, QOS_SCAN_STATUS)
        self.node.create_subscription(DiagnosticArray, POLICY_DIAGNOSTICS, self._on_policy, qos)
        self.node.create_subscription(Odometry, MAPPING_ODOMETRY, self._on_odometry, QOS_INTERNAL)
        self._executor = SingleThreadedExecutor(context=self._context)
        self._executor.add_node(self.node)
        self._spinner = DrainingSpinner(self.node, self._executor)
        self._stop_spinning = threading.Event()
        self._spin = threading.Thread(target=self._spin_forever, daemon=True)
        self._sampler = threading.Thread(target=self._sample_forever, daemon=True)

    # ------------------------------------------------------------------ lifecycle
    def start(self, procs: dict) -> None:
        for name, p in procs.items():
            self.watch(name, p)
        self._spin.start()
        self._sampler.start()

    def watch(self, name: str, popen) -> None:
        try:
            proc = psutil.Process(popen.pid)
            proc.cpu_percent(None)  # prime: the first call always returns 0
            self._procs[name] = proc
        except psutil.Error:
            pass

    def _spin_forever(self) -> None:
        try:
            while self._context.ok() and not self._stop_spinning.is_set():
                try:
                    self._spinner.spin_once(timeout_sec=0.1)
                except Exception:
                    return
        finally:
            self._spinner.close()

    def _sample_forever(self) -> None:
        while not self._stop_sampling.wait(self.sample_period):
            now = time.monotonic() - self._t0
            for name, proc in list(self._procs.items()):
                try:
                    with proc.oneshot():
                        cpu = proc.cpu_percent(None)
                        rss = proc.memory_info().rss / 1e6
                        t = proc.cpu_times()
                    self.cpu_seconds[name] = t.user + t.system
                    self.resources[name].append((round(now, 2), round(cpu, 1), round(rss, 1)))
                except psutil.Error:
                    continue

    def stop_sampling(self) -> None:
        self._stop_sampling.set()

    def shutdown(self) -> None:
        self._stop_sampling.set()
        # the spinning thread holds the node's handles while it waits: let it release them
        # before the node goes, or the process aborts in a handle's destructor at exit
        self._stop_spinning.set()
        if self._spin.is_alive():
            self._spin.join(timeout=5.0)
        try:
            self.node.destroy_node()
        finally:
            rclpy.try_shutdown(context=self._context)

    def observations(self) -> Observations:
        """What was seen, for the run folder (copies: the spinning thread may still add)."""
        return Observations(terminal=dict(self._scans.terminal),
                            duplicates=dict(self._scans.duplicates), resources=dict(self.resources),
                            cpu_seconds=dict(self.cpu_seconds), policy=list(self.policy),
                            poses=list(self.poses))

    # ------------------------------------------------------------------ waiting
    def wait_for_graph(self, needs: dict[str, tuple[int, int]], timeout: float, children,
                       settle: float = 1.0) -> bool:
        """Until every topic has its (publishers, subscribers), then ``settle`` seconds more:
        this process seeing an endpoint does not mean its peers have matched it yet, and a
        message published before the match is lost."""
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if all(self.node.count_publishers(t) >= pub and self.node.count_subscribers(t) >= sub
                   for t, (pub, sub) in needs.items()):
                time.sleep(settle)
                return True
            if children.dead():
                return False
            time.sleep(0.2)
        missing = [t for t, (pub, sub) in needs.items()
                   if self.node.count_publishers(t) < pub or self.node.count_subscribers(t) < sub]
        self.missing_endpoints = missing
        return False

    def wait_until_drained(self, quiet_seconds: float, max_seconds: float,
                           stop: Callable[[], bool] | None = None, at_least: float = 0.5) -> None:
        """Until no scan status came for ``quiet_seconds`` (the last scans are through) and
        ``at_least`` seconds have passed (the IMU published after the last scan is processed
        too: its counts are in the summaries), or ``stop()`` is true (a node died)."""
        start = time.monotonic()
        deadline = start + max_seconds
        while time.monotonic() < deadline:
            now = time.monotonic()
            if (now - self._last_status_wall > quiet_seconds and now - start >= at_least) or (
                    stop and stop()):
                return
            time.sleep(0.1)

    # ------------------------------------------------------------------ callbacks
    def _on_status(self, msg: DiagnosticArray) -> None:
        self._last_status_wall = time.monotonic()
        stamp = stamp_to_ns(msg.header.stamp)
        for st in msg.status:
            values = {kv.key: kv.value for kv in st.values}
            self.scan_status[stamp][st.name] = st.message
            if values.get("terminal") == "1":
                self._scans.add_terminal(stamp, (st.name, st.message, values.get("reason", "")),
                                         duplicate=values.get("kind") == "duplicate")

    def _on_odometry(self, msg: Odometry) -> None:
        self.poses.append(odometry_to_pose(msg))

    def _on_policy(self, msg: DiagnosticArray) -> None:
        for st in msg.status:
            row = {"stamp": stamp_to_ns(msg.header.stamp) * 1e-9, "policy": st.message}
            for kv in st.values:
                try:
                    row[kv.key] = float(kv.value)
                except ValueError:
                    row[kv.key] = kv.value
            self.policy.append(row)
