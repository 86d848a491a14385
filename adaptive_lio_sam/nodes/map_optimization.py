"""map_optimization node: LIO-SAM's mapOptimization around core.map_optimization.

Cloud infos from feature extraction go through the mapping gate (the interval from the interval
policy node); opened scans run a mapping cycle in a worker thread, so that the executor keeps
receiving messages: a scan that arrives while a cycle runs waits in a one-slot queue, and a newer
one replaces it (reported as dropped, as LIO-SAM's depth-1 subscription would drop it silently).
Every scan gets a terminal status on lio_sam/scan_status: processed, skipped (gate) or dropped.
/tf comes from imu_preintegration (odometryFrame -> baselinkFrame at IMU rate, LIO-SAM's
transformFusion) where tf2_ros is installed; the mapping odometry carries the same transform at
the mapping rate.
"""
from __future__ import annotations

import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np
from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped
from nav_msgs.msg import Odometry
from nav_msgs.msg import Path as PathMsg
from rclpy.node import Node
from rclpy.qos import QoSProfile
from sensor_msgs.msg import NavSatFix, PointCloud2, TimeReference
from std_msgs.msg import Float64
from std_srvs.srv import Trigger

from .. import topics
from ..conversions import (
    CloudLayoutError,
    cycle_signals_msg,
    gate_horizon_msg,
    msgs_to_cloud_info,
    navsatfix_to_fix,
    odometry_msg,
    path_msg,
    pose_covariance_msg,
    stamp_from_cdr,
    stamp_to_ns,
    xyz_to_pointcloud2,
)
from ..core.cloud_info import LABEL_EDGE, LABEL_SURFACE
from ..core.divergence import WARNING_RULES
from ..core.interval_policy import make_interval_policy
from ..core.map_optimization import CycleResult, cycle_signals, map_optimizer_from_params
from ..core.mapping_gate import GateHorizon, MappingGate
from ..core.stamp_pairing import ExactStampPairer
from ..core.voxel import voxel_downsample
from ..run_results import mapping_cycle_row, save_mapping_results
from ..runfolder import RunFolder
from .base import (
    QOS_INTERNAL,
    QOS_LATCHED,
    QOS_SENSOR,
    ScanStatusReporter,
    declare_params,
    exit_process,
    run_node,
    sensor_qos,
)

# How long a processed scan's terminal status waits for the interval policy's answer (its
# answers take a few ms)
_POLICY_ANSWER_WAIT = 0.5


class MapOptimizationNode(Node):
    """The mapping gate, the mapping cycle and its outputs behind topics; ``node_kwargs`` go to
    rclpy's Node (context, parameter_overrides) for in-process use."""

    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("map_optimization", **node_kwargs)
        self.params = p = declare_params(self)
        self.core = map_optimizer_from_params(p)
        policy = make_interval_policy(p)
        self.gate = MappingGate(policy.initial_interval)
        self.horizon = GateHorizon(self.gate)
        self._gate_lock = threading.Lock()  # gate + horizon: worker (cycles) vs executor (intervals)
        self._policy_uses_cost = p.interval_policy.type == "budget"
        self._policy_uses_signals = p.interval_policy.type == "innovation"
        self._last_cycle_stamp: float | None = None
        self.status = ScanStatusReporter(self)
        self._lock = threading.Lock()       # guards self.core between worker and executor
        self._pending: deque = deque(maxlen=1)
        self._wake = threading.Condition()
        self._stop = False
        self._last_loop_attempt: float | None = None
        self._cycles: list[dict] = []
        self._scans: dict[str, int] = {"received": 0, "processed": 0, "skipped": 0, "dropped": 0}
        self._out_dir = Path(p.savePCDDirectory or "lio_sam_map")
        self._saved_once = False

        self._pairer = ExactStampPairer(max_pending=20)
        # read as a view of the serialized bytes (conversions): no rclpy message conversion
        self.create_subscription(PointCloud2, topics.FEATURE_CLOUD_INFO, self._on_cloud, QOS_INTERNAL,
                                 raw=True)
        self.create_subscription(DiagnosticArray, topics.FEATURE_CLOUD_INFO + topics.META_SUFFIX,
                                 self._on_meta, QOS_INTERNAL)
        self.create_subscription(NavSatFix, p.gpsTopic, self._on_gps, sensor_qos(p, QOS_SENSOR))
        # transient-local like the publisher (a late start still gets the latest interval), but a
        # queue: the budget policy answers a keyframe twice (covariance and cost) within a
        # millisecond, and the horizon counts the answers
        self.create_subscription(Float64, topics.POLICY_INTERVAL, self._on_interval,
                                 QoSProfile(depth=20, reliability=QOS_LATCHED.reliability,
                                            durability=QOS_LATCHED.durability))

        self.pub_odom = self.create_publisher(Odometry, topics.MAPPING_ODOMETRY, QOS_INTERNAL)
        self.pub_odom_inc = self.create_publisher(Odometry, topics.MAPPING_ODOMETRY_INCREMENTAL, QOS_INTERNAL)
        self.pub_cov = self.create_publisher(PoseWithCovarianceStamped, topics.MAPPING_POSE_COVARIANCE,
                                             QOS_INTERNAL)
        self.pub_cost = self.create_publisher(Float64, topics.MAPPING_CYCLE_COST, QOS_INTERNAL)
        self.pub_signals = self.create_publisher(DiagnosticArray, topics.MAPPING_CYCLE_SIGNALS,
                                                 QOS_INTERNAL)
        self.pub_horizon = self.create_publisher(TimeReference, topics.MAPPING_GATE_HORIZON, QOS_LATCHED)
        self.pub_path = self.create_publisher(PathMsg, topics.MAPPING_PATH, QOS_LATCHED)
        self.pub_registered = self.create_publisher(PointCloud2, topics.MAPPING_CLOUD_REGISTERED,
                                                    QOS_INTERNAL)
        self.pub_local_map = self.create_publisher(PointCloud2, topics.MAPPING_MAP_LOCAL, QOS_LATCHED)
        self.pub_global_map = self.create_publisher(PointCloud2, topics.MAPPING_MAP_GLOBAL, QOS_LATCHED)
        self.pub_keyframes = self.create_publisher(PointCloud2, topics.MAPPING_KEYFRAMES, QOS_LATCHED)
        self.create_service(Trigger, topics.MAPPING_SAVE_MAP, self._on_save_map)
        self.create_timer(5.0, self._publish_global_map)
        self.create_timer(0.05, self._report_overdue_statuses)

        self._worker = threading.Thread(target=self._work, name="mapping", daemon=True)
        self._worker.start()
        self.get_logger().info(
            f"map optimization ready: policy {p.interval_policy.type}, start interval "
            f"{self.gate.interval:.2f} s, loop closure {'on' if p.loopClosureEnableFlag else 'off'}, "
            f"saving to {self._out_dir}")

    # ------------------------------------------------------------------ inputs
    def _on_cloud(self, data: bytes) -> None:
        pair = self._pairer.add_first(stamp_from_cdr(data), data)
        if pair is not None:
            self._on_pair(*pair)

    def _on_meta(self, msg: DiagnosticArray) -> None:
        pair = self._pairer.add_second(stamp_to_ns(msg.header.stamp), msg)
        if pair is not None:
            self._on_pair(*pair)

    def _on_pair(self, cloud: bytes, meta: DiagnosticArray) -> None:
        self._scans["received"] += 1
        stamp_ns = stamp_to_ns(meta.header.stamp)    # the pair's key: the cloud's stamp too
        try:
            ci = msgs_to_cloud_info(cloud, meta)
        except CloudLayoutError as exc:
            self._drop(stamp_ns, f"unreadable cloud info: {exc}")
            return
        with self._wake:
            if self._pending:
                old = self._pending[0]
                self._drop(old.stamp_ns, "mapping busy: a newer scan arrived while waiting")
            self._pending.append(ci)
            self._wake.notify()

    def _on_gps(self, msg: NavSatFix) -> None:
        with self._lock:
            self.core.add_gps_fix(navsatfix_to_fix(msg))

    def _on_interval(self, msg: Float64) -> None:
        with self._gate_lock:
            if not self.gate.set_interval(msg.data):
                self.get_logger().warning(f"ignoring invalid mapping interval {msg.data!r} from the policy")
            announce = self.horizon.after_interval()
            answered = self.horizon.release_answered()
        self._announce(announce)
        for stamp_ns, values in answered:
            self.status.report(stamp_ns, "processed", terminal=True, **values)

    def _report_overdue_statuses(self) -> None:
        """A policy that does not answer (it rejected the covariance, or is not running) must
        not hold a scan's status back for long."""
        with self._gate_lock:
            overdue = self.horizon.release_overdue(time.monotonic())
        for stamp_ns, values in overdue:
            self.status.report(stamp_ns, "processed", terminal=True,
                               note="reported without the interval policy's answer", **values)

    def _announce(self, horizon: tuple[int, int]) -> None:
        if horizon[0] > 0:  # nothing to say before the first cycle
            self.pub_horizon.publish(gate_horizon_msg(*horizon))

    def _drop(self, stamp_ns: int, reason: str) -> None:
        self._scans["dropped"] += 1
        self.status.report(stamp_ns, "dropped", reason=reason, terminal=True)
        self.get_logger().warning(f"scan {stamp_ns * 1e-9:.3f} dropped: {reason}",
                                  throttle_duration_sec=5.0)

    # ------------------------------------------------------------------ worker
    def _work(self) -> None:
        while True:
            with self._wake:
                while not self._pending and not self._stop:
                    self._wake.wait(0.5)
                if self._stop:
                    return
                ci = self._pending.popleft()
            try:
                self._handle(ci)
            except Exception as exc:
                self.get_logger().error(f"mapping cycle failed for scan {ci.stamp:.3f}: {exc!r}")
                self._drop(ci.stamp_ns, f"mapping cycle error: {exc!r}")

    def _handle(self, ci) -> None:
        with self._gate_lock:
            opened = self.gate.should_run(ci.stamp_ns)
        if not opened:
            self._scans["skipped"] += 1
            self.status.report(ci.stamp_ns, "skipped", reason="mapping interval", terminal=True,
                               interval=f"{self.gate.interval:.3f}")
            return
        corner = ci.xyz(LABEL_EDGE)
        surf = ci.xyz(LABEL_SURFACE)
        wall0, cpu0 = time.perf_counter(), time.thread_time()
        with self._lock:
            res = self.core.process(ci.stamp, corner, surf, ci.meta)
        wall_ms = (time.perf_counter() - wall0) * 1e3
        cpu_s = time.thread_time() - cpu0
        loop_ms = self._maybe_detect_loop(ci.stamp)
        self._scans["processed"] += 1
        for ev in res.divergence:
            if ev.rule in WARNING_RULES:
                self.get_logger().warning(f"at {ev.stamp:.3f} ({ev.rule}): {ev.evidence}")
            else:
                self.get_logger().error(f"track lost at {ev.stamp:.3f} ({ev.rule}): {ev.evidence}")
        for lc in res.loops:
            self.get_logger().info(
                f"loop closure: keyframe {lc.index_from} -> {lc.index_to}, fitness {lc.fitness:.3f}")
        self._record_cycle(ci.stamp, res, wall_ms, cpu_s, loop_ms)
        # announced before the covariance and the cost go out: the policy's answers to them may
        # come back at once, and each must find itself awaited (and announce after this one)
        awaited = int(res.covariance_ros is not None and self.pub_cov.get_subscription_count() > 0) \
            + int(self._policy_uses_cost and self.pub_cost.get_subscription_count() > 0)
        awaited += int(self._policy_uses_signals and self.pub_signals.get_subscription_count() > 0)
        with self._gate_lock:
            announce = self.horizon.after_cycle(awaited)
        self._announce(announce)
        self._publish_cycle(ci, res, cpu_s)
        values = dict(registration=res.registration_status, degenerate=int(res.degenerate),
                      keyframe=-1 if res.keyframe_index is None else res.keyframe_index,
                      cycle_ms=f"{wall_ms:.1f}")
        # The scan is done when the policy has answered its covariance (and cost): the lossless
        # player then releases the next scan only once the interval for it is known, so that
        # the gate's decisions do not depend on which message won the race
        with self._gate_lock:
            held = self.horizon.hold(ci.stamp_ns, values, time.monotonic() + _POLICY_ANSWER_WAIT)
        if not held:
            self.status.report(ci.stamp_ns, "processed", terminal=True, **values)
        if res.registration_status == "too_few_features":
            self.get_logger().warning(
                f"scan {ci.stamp:.3f}: not enough features ({res.n_corner} edge, {res.n_surf} "
                "surface): kept the IMU prediction", throttle_duration_sec=5.0)
        if res.degenerate:
            self.get_logger().warning(
                f"scan {ci.stamp:.3f}: degenerate scan-to-map problem; the prediction is kept "
                "along the unconstrained directions", throttle_duration_sec=5.0)

    def _maybe_detect_loop(self, stamp: float) -> float:
        p = self.params
        if not p.loopClosureEnableFlag:
            return 0.0
        last = self._last_loop_attempt
        if last is not None and stamp - last < 1.0 / p.loopClosureFrequency:
            return 0.0
        self._last_loop_attempt = stamp
        t0 = time.perf_counter()
        with self._lock:
            self.core.detect_loop()
        return (time.perf_counter() - t0) * 1e3

    def _record_cycle(self, stamp: float, res: CycleResult, wall_ms: float, cpu_s: float,
                      loop_ms: float) -> None:
        self._cycles.append(mapping_cycle_row(stamp, res, wall_ms, cpu_s, loop_ms, self.gate.interval))

    # ------------------------------------------------------------------ outputs
    def _publish_cycle(self, ci, res: CycleResult, cpu_s: float) -> None:
        p = self.params
        stamp_ns = ci.stamp_ns
        self.pub_odom.publish(odometry_msg(stamp_ns, p.odometryFrame, p.lidarFrame, res.pose))
        inc = odometry_msg(stamp_ns, p.odometryFrame, p.lidarFrame, res.incremental_pose)
        cov = list(inc.pose.covariance)
        cov[0] = 1.0 if res.degenerate else 0.0
        inc.pose.covariance = cov
        self.pub_odom_inc.publish(inc)
        self.pub_cost.publish(Float64(data=float(cpu_s)))
        self.pub_signals.publish(cycle_signals_msg(stamp_ns, cycle_signals(res, self._last_cycle_stamp)))
        self._last_cycle_stamp = res.stamp
        if res.covariance_ros is not None:
            self.pub_cov.publish(pose_covariance_msg(stamp_ns, p.mapFrame, res.pose, res.covariance_ros))
        if res.keyframe_index is not None:
            with self._lock:
                stamps, poses = self.core.keyframe_trajectory()
            stamps_ns = [int(round(s * 1e9)) for s in stamps]
            self.pub_path.publish(path_msg(stamp_ns, p.odometryFrame, stamps_ns, poses))
            if self.pub_keyframes.get_subscription_count():
                self.pub_keyframes.publish(xyz_to_pointcloud2(poses[:, :3, 3], stamp_ns, p.odometryFrame))
        if self.pub_registered.get_subscription_count():
            xyz = ci.xyz()
            world = xyz @ res.pose[:3, :3].T + res.pose[:3, 3]
            self.pub_registered.publish(xyz_to_pointcloud2(world, stamp_ns, p.odometryFrame))
        if res.local_map_rebuilt and self.pub_local_map.get_subscription_count():
            with self._lock:
                corner, surf = self.core.local_map_points()
            self.pub_local_map.publish(xyz_to_pointcloud2(np.concatenate([corner, surf]), stamp_ns,
                                                          p.odometryFrame))

    def _publish_global_map(self) -> None:
        if not self.pub_global_map.get_subscription_count():
            return
        p = self.params
        with self._lock:
            if len(self.core.keyframes) == 0:
                return
            stamps, poses = self.core.keyframe_trajectory()
            center = poses[-1, :3, 3]
            near = np.flatnonzero(np.linalg.norm(poses[:, :3, 3] - center, axis=1)
                                  <= p.globalMapVisualizationSearchRadius)
            keep = near[np.unique(np.floor(poses[near, :3, 3] / p.globalMapVisualizationPoseDensity),
                                  axis=0, return_index=True)[1]]
            corner, surf = self.core.keyframes.assemble(np.sort(keep), 0.0, 0.0)
        pts = voxel_downsample(np.concatenate([corner, surf]), p.globalMapVisualizationLeafSize)
        self.pub_global_map.publish(xyz_to_pointcloud2(pts, int(round(stamps[-1] * 1e9)), p.odometryFrame))

    # ------------------------------------------------------------------ saving
    def save(self, out_dir: Path, resolution: float) -> list[Path]:
        """Maps, trajectories, GPS track, cycle log and parameters into ``out_dir``."""
        with self._lock:
            return save_mapping_results(
                RunFolder(out_dir), self.core, params=self.params, cycles=self._cycles,
                resolution=resolution,
                summary={"scans": dict(self._scans),
                         "cycles_unanswered_by_policy": self.horizon.n_unanswered})

    def _on_save_map(self, request, response):
        try:
            files = self.save(self._out_dir, self.params.saveMapResolution)
            response.success = True
            response.message = f"saved {len(files)} files to {self._out_dir}"
        except OSError as exc:
            response.success = False
            response.message = f"could not save to {self._out_dir}: {exc}"
        return response

    def on_shutdown(self) -> None:
        """Finish the running cycle, then write everything (Ctrl-C / SIGTERM keep the results)."""
        with self._wake:
            self._stop = True
            self._wake.notify()
        self._worker.join(timeout=30.0)
        with self._gate_lock:
            pending = self.horizon.release_all()
        for stamp_ns, values in pending:
            self.status.report(stamp_ns, "processed", terminal=True, **values)
        self.core.close()
        s = self._scans
        print(f"[map_optimization] scans received {s['received']}, processed {s['processed']}, "
              f"skipped {s['skipped']}, dropped {s['dropped']}; keyframes {len(self.core.keyframes)}; "
              f"cycles the interval policy did not answer within {_POLICY_ANSWER_WAIT} s: "
              f"{self.horizon.n_unanswered}",
              flush=True)
        if self.params.savePCD:
            files = self.save(self._out_dir, self.params.saveMapResolution)
            print(f"[map_optimization] saved {len(files)} files to {self._out_dir}", flush=True)


def main(args=None) -> int:
    return run_node(MapOptimizationNode, args, prog="map_optimization")


if __name__ == "__main__":
    exit_process(main())
