"""imu_preintegration node: LIO-SAM's imuPreintegration and transformFusion around
core.imu_preintegration.

In: the IMU (``imuTopic``), the mapping odometry without loop-closure jumps
(``lio_sam/mapping/odometry_incremental``, the corrections) and with them
(``lio_sam/mapping/odometry``, for the fused pose). Out, per IMU message: the IMU-rate odometry
of the lidar (``<odomTopic>_incremental``), the fused odometry (``odomTopic``), a throttled
path of recent fused poses (``lio_sam/imu/path``), and /tf when tf2_ros is installed.
"""
from __future__ import annotations

import time
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
from nav_msgs.msg import Odometry, Path
from rclpy.node import Node
from sensor_msgs.msg import Imu

from .. import topics
from ..conversions import (
    OdometryEncoder,
    imu_from_cdr,
    ns_to_stamp,
    odometry_from_cdr,
    path_msg,
    pose_to_msg,
)
from ..core.imu_frame import get_imu_extrinsics, imu_arrays_to_lidar
from ..core.imu_preintegration import (
    ImuInputError,
    ImuOdometry,
    OdometryThinning,
    TransformFusion,
    get_imu_preintegrator,
)
from .base import (
    QOS_IMU,
    QOS_IMU_ODOMETRY,
    QOS_INTERNAL,
    declare_params,
    exit_process,
    run_node,
    sensor_qos,
    write_node_summary,
)

try:  # tf2_ros is not on PyPI; the odometry messages carry the same transform
    from geometry_msgs.msg import TransformStamped
    from tf2_ros import TransformBroadcaster
except ImportError:  # pragma: no cover - depends on the install
    TransformBroadcaster = None

PATH_PERIOD = 0.1     # s between two poses of the IMU path (LIO-SAM)
PATH_HISTORY = 1.0    # s of path kept before the latest mapping odometry (LIO-SAM)


class ImuPreintegrationNode(Node):
    def __init__(self, **node_kwargs: Any) -> None:
        super().__init__("imu_preintegration", **node_kwargs)
        self.params = p = declare_params(self)
        self.core = get_imu_preintegrator(p)
        self.fusion = TransformFusion()
        self.extrinsics = get_imu_extrinsics(p)
        self.imu_cpu_s = 0.0
        self.imu_messages = 0
        self.corrections_received = 0
        self.mapping_odometries_received = 0
        # bounded in case the mapping odometry stops (the path is trimmed relative to it)
        self._path: deque[tuple[int, np.ndarray]] = deque(maxlen=1000)
        self._last_path_t = -np.inf
        self._lidar_t = -np.inf

        # Inputs arrive serialized and are read from their bytes, outputs are written as bytes
        # (conversions: a few us per message where rclpy's message objects cost 0.1-0.4 ms)
        self.create_subscription(Imu, p.imuTopic, self._on_imu, sensor_qos(p, QOS_IMU), raw=True)
        # served before the IMU (nodes/spin.py): what makes lossless runs repeatable
        self.spin_priority = (self.create_subscription(
            Odometry, topics.MAPPING_ODOMETRY_INCREMENTAL, self._on_correction, QOS_INTERNAL,
            raw=True),)
        self.create_subscription(Odometry, topics.MAPPING_ODOMETRY, self._on_mapping_odometry,
                                 QOS_INTERNAL, raw=True)
        self._odometry = OdometryEncoder(p.odometryFrame, p.lidarFrame)
        self._thinning = OdometryThinning(p.imu_preintegration.incremental_odometry_rate)
        self.pub_incremental = self.create_publisher(Odometry, topics.imu_incremental_topic(p.odomTopic),
                                                     QOS_IMU_ODOMETRY)
        self.pub_fused = self.create_publisher(Odometry, p.odomTopic, QOS_IMU_ODOMETRY)
        self.pub_path = self.create_publisher(Path, topics.IMU_PATH, QOS_INTERNAL)
        self._tf = None
        if TransformBroadcaster is not None:  # pragma: no cover - needs tf2_ros
            if p.lidarFrame == p.baselinkFrame:
                self._tf = TransformBroadcaster(self)
            else:
                self.get_logger().warning(
                    f"lidarFrame '{p.lidarFrame}' != baselinkFrame '{p.baselinkFrame}': no /tf from "
                    "imu_preintegration (the fused odometry is the lidar's pose)")
        self.get_logger().info(
            f"IMU preintegration ready: IMU on '{p.imuTopic}', odometry on "
            f"'{topics.imu_incremental_topic(p.odomTopic)}' and '{p.odomTopic}'")

    # ------------------------------------------------------------------ IMU
    def _on_imu(self, data: bytes) -> None:
        cpu0 = time.thread_time()
        self.imu_messages += 1
        stamp_ns, sample = imu_from_cdr(data)
        # preintegration needs no orientation: 6-axis IMUs work the same
        acc, gyr, _ = imu_arrays_to_lidar(self.extrinsics, sample.acc[None], sample.gyr[None])
        gaps = self.core.stats["imu_gaps"]
        try:
            odom = self.core.add_imu(sample.t, acc[0], gyr[0])
        except ImuInputError as exc:
            self.get_logger().warning(f"{exc} ({self.core.stats['imu_rejected']} rejected so far)",
                                      throttle_duration_sec=5.0)
            odom = None
        if self.core.stats["imu_gaps"] != gaps:
            self.get_logger().warning(
                f"IMU gap of more than {self.core.max_imu_gap:g} s before t={sample.t:.3f} "
                f"({self.core.stats['imu_gaps']} so far): IMU messages were lost (driver, or a "
                "bag replayed faster than the pipeline runs); the integration holds the next "
                "sample over the gap", throttle_duration_sec=5.0)
        if odom is not None:
            self._publish(stamp_ns, odom)
        self.imu_cpu_s += time.thread_time() - cpu0

    def _publish(self, stamp_ns: int, odom: ImuOdometry) -> None:
        p = self.params
        twist = None
        # The incremental odometry only feeds image projection (deskew and initial guess, which
        # interpolate it at a scan's start and end: at 50 Hz and 1 m/s^2 the interpolation
        # error is below 0.1 mm): at most incremental_odometry_rate, because every message costs
        # CPU in both processes and lies on the path of every scan in lossless replay
        if self._thinning.keep(stamp_ns):
            twist = odom.body_twist()
            self.pub_incremental.publish(self._odometry.encode(stamp_ns, odom.pose, twist))
        fused = self.fusion.add(odom)
        if fused is None:
            return
        if self.pub_fused.get_subscription_count():
            # the same stamp, frames and twist with the fused pose
            twist = odom.body_twist() if twist is None else twist
            self.pub_fused.publish(self._odometry.encode(stamp_ns, fused, twist))
        if self._tf is not None:  # pragma: no cover - needs tf2_ros
            self._broadcast_tf(stamp_ns, fused)
        if odom.t - self._last_path_t > PATH_PERIOD:
            self._last_path_t = odom.t
            self._path.append((stamp_ns, fused))
            while self._path and self._path[0][0] * 1e-9 < self._lidar_t - PATH_HISTORY:
                self._path.popleft()
            if self.pub_path.get_subscription_count():
                stamps, poses = zip(*self._path, strict=True)
                self.pub_path.publish(path_msg(stamp_ns, p.odometryFrame, stamps, np.stack(poses)))

    def _broadcast_tf(self, stamp_ns: int, pose: np.ndarray) -> None:  # pragma: no cover
        t = TransformStamped()
        t.header.stamp = ns_to_stamp(stamp_ns)
        t.header.frame_id = self.params.odometryFrame
        t.child_frame_id = self.params.baselinkFrame
        pm = pose_to_msg(pose)
        t.transform.translation.x, t.transform.translation.y, t.transform.translation.z = \
            pm.position.x, pm.position.y, pm.position.z
        t.transform.rotation = pm.orientation
        self._tf.sendTransform(t)

    # ------------------------------------------------------------------ lidar odometry
    def _on_correction(self, data: bytes) -> None:
        self.corrections_received += 1
        t, pose, covariance = odometry_from_cdr(data)
        # LIO-SAM's mark of a degenerate scan-to-map result
        degenerate = int(covariance[0]) == 1
        try:
            result = self.core.add_lidar_odometry(t, pose, degenerate=degenerate)
        except ImuInputError as exc:
            self.get_logger().warning(str(exc), throttle_duration_sec=5.0)
            return
        if result.status == "corrected":
            self.fusion.rebase(result.imu_odometry)
        elif result.status == "waiting_for_imu":
            self.get_logger().warning(
                f"lidar odometry at t={t:.3f} but no IMU on '{self.params.imuTopic}' yet: check "
                "imuTopic and the IMU driver", throttle_duration_sec=5.0)
        elif result.status == "imu_outage":
            if result.message:   # the first lidar odometry of an outage; the others are counted
                self.get_logger().warning(result.message)
        elif result.status == "reset" or result.message:
            self.get_logger().warning(result.message)
        else:
            self.get_logger().info(f"IMU preintegration initialized at t={t:.3f}")

    def _on_mapping_odometry(self, data: bytes) -> None:
        self.mapping_odometries_received += 1
        t, pose, _ = odometry_from_cdr(data)
        self._lidar_t = t
        self.fusion.set_lidar_odometry(t, pose)

    # ------------------------------------------------------------------ shutdown
    @property
    def cpu_per_imu_message(self) -> float:
        """Mean CPU seconds spent per IMU message (conversion, integration, publishing)."""
        return self.imu_cpu_s / max(self.imu_messages, 1)

    def on_shutdown(self) -> None:
        s = self.core.stats
        print(
            f"[imu_preintegration] IMU messages {self.imu_messages} ({s['imu_rejected']} rejected, "
            f"{s['imu_gaps']} gaps > {self.core.max_imu_gap:g} s), mean CPU "
            f"{self.cpu_per_imu_message * 1e6:.0f} us per IMU message; corrections "
            f"{s['corrections']}, initializations {s['initializations']}, "
            f"failure resets {s['failure_resets']}, IMU outages {s['imu_outages']} (lidar "
            f"odometry without IMU {s['corrections_without_imu']})"
            + (f"; IMU noise factor {s['imu_noise_factor']:.3g} on variance (adapt_noise, "
               f"{s['imu_noise_observations']} innovations)" if "imu_noise_factor" in s else ""),
            flush=True)
        write_node_summary(self, self.params, {
            "imu_messages": self.imu_messages, "cpu_per_imu_message_s": self.cpu_per_imu_message,
            **s})


def main(args: Sequence[str] | None = None) -> int:
    """Console script ``imu_preintegration``."""
    return run_node(ImuPreintegrationNode, args, prog="imu_preintegration")


if __name__ == "__main__":
    exit_process(main())
