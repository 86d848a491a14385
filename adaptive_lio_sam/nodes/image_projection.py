"""image_projection node: LIO-SAM's imageProjection around core.projection.

Subscribes the raw cloud (``pointCloudTopic``), the IMU (``imuTopic``) and the IMU-rate
odometry (``odomTopic`` + ``_incremental``, optional); publishes the deskewed cloud info pair on
``lio_sam/deskew/cloud_info`` (+ ``/meta``) with the cloud's header stamp. Each scan is reported
on ``lio_sam/scan_status``: ``deskewed`` or ``not_deskewed`` (published, the reason says why not)
are non-terminal, ``dropped`` is terminal, and so is ``skipped``: a scan that the mapping gate
has announced it will skip (``lio_sam/mapping/gate_horizon``) is not processed at all.
"""
from __future__ import annotations

import time

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from nav_msgs.msg import Odometry
from rclpy.node import Node
from sensor_msgs.msg import Imu, PointCloud2, TimeReference

from .. import topics
from ..conversions import (
    CloudLayoutError,
    cloud_info_to_msgs,
    gate_horizon_from_msg,
    imu_from_cdr,
    odometry_from_cdr,
    pointcloud2_to_array,
    stamp_to_ns,
)
from ..core.mapping_gate import gate_will_skip
from ..core.projection import (
    OUTCOME_DROPPED,
    OUTCOME_NOT_DESKEWED,
    ImageProjectionPipeline,
    ScanOutcome,
    get_image_projection_pipeline,
)
from .base import (
    QOS_IMU,
    QOS_IMU_ODOMETRY,
    QOS_INTERNAL,
    QOS_LATCHED,
    QOS_SENSOR,
    ScanStatusReporter,
    declare_params,
    exit_process,
    run_node,
    sensor_qos,
    write_node_summary,
)

__all__ = ["ImageProjectionNode", "main"]

# How often queued scans are checked against the wall clock (streams that stop mid-sweep)
_POLL_PERIOD = 0.05


class ImageProjectionNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("image_projection", **kwargs)
        self.params = p = declare_params(self)
        self.pipeline: ImageProjectionPipeline = get_image_projection_pipeline(p)
        self.status = ScanStatusReporter(self)
        self.create_subscription(PointCloud2, p.pointCloudTopic, self._on_cloud,
                                 sensor_qos(p, QOS_SENSOR))
        # IMU-rate inputs arrive serialized and are read straight from their bytes (conversions:
        # a few us per message instead of rclpy's ~0.1-0.2 ms of message objects)
        self.create_subscription(Imu, p.imuTopic, self._on_imu, sensor_qos(p, QOS_IMU), raw=True)
        # from our own reliable publisher (imu_preintegration): nothing lost in transport
        self.create_subscription(Odometry, topics.imu_incremental_topic(p.odomTopic), self._on_odom,
                                 QOS_IMU_ODOMETRY, raw=True)
        self.pub_cloud = self.create_publisher(PointCloud2, topics.DESKEW_CLOUD_INFO, QOS_INTERNAL)
        self.pub_meta = self.create_publisher(DiagnosticArray, topics.DESKEW_CLOUD_INFO + topics.META_SUFFIX,
                                              QOS_INTERNAL)
        self.create_timer(_POLL_PERIOD, self._on_timer)
        self._gate_horizon = (0, 0)
        self.n_skipped_by_gate = 0
        if p.image_projection.skip_gated_scans:
            self.create_subscription(TimeReference, topics.MAPPING_GATE_HORIZON,
                                     self._on_gate_horizon, QOS_LATCHED)
        self._warned_6axis = False
        self.get_logger().info(
            f"image projection ready: {p.sensor}, N_SCAN {p.N_SCAN}, Horizon_SCAN {p.Horizon_SCAN}, "
            f"cloud '{p.pointCloudTopic}', IMU '{p.imuTopic}'")

    # ------------------------------------------------------------------ inputs
    def _on_imu(self, data: bytes) -> None:
        _, sample = imu_from_cdr(data)
        if sample.quat is None and not self._warned_6axis:
            self._warned_6axis = True
            self.get_logger().warning(
                "the IMU reports no orientation (6-axis): deskew uses the gyroscope, but there is "
                "no IMU attitude for the initial guess (imu_available = false)")
        if not self.pipeline.add_imu(sample, now=time.monotonic()):
            self.get_logger().warning(
                f"IMU sample at {sample.t:.6f} s rejected (time not after the previous sample's "
                f"{self.pipeline.imu.last_time or float('nan'):.6f} s, or not finite); "
                f"{self.pipeline.counters.get('imu_rejected', 0)} rejected so far",
                throttle_duration_sec=5.0)
            return
        self._publish(self.pipeline.poll(time.monotonic()))

    def _on_odom(self, data: bytes) -> None:
        t, pose, _ = odometry_from_cdr(data)
        if not self.pipeline.add_odometry(t, pose, now=time.monotonic()):
            self.get_logger().warning(
                f"IMU odometry at {t:.6f} s rejected (time not increasing or pose not finite)",
                throttle_duration_sec=5.0)
            return
        # a scan may be waiting for exactly this sample (the odometry comes after the IMU)
        self._publish(self.pipeline.poll(time.monotonic()))

    def _on_gate_horizon(self, msg: TimeReference) -> None:
        self._gate_horizon = gate_horizon_from_msg(msg)

    def _on_cloud(self, msg: PointCloud2) -> None:
        stamp_ns = stamp_to_ns(msg.header.stamp)
        # every cloud counts into the sweep length of clouds without per-point time; the same
        # cloud again is dropped (and acknowledged) before the gate could call it skipped
        stale = self.pipeline.observe_stamp(stamp_ns)
        if stale is not None:
            self._publish([stale])
            return
        if gate_will_skip(stamp_ns, *self._gate_horizon):
            self.n_skipped_by_gate += 1
            self.status.report(stamp_ns, "skipped", terminal=True,
                               reason="mapping interval (announced by the mapping gate)")
            return
        try:
            points = pointcloud2_to_array(msg)
        except CloudLayoutError as exc:
            self._publish([self.pipeline.drop(stamp_ns, f"unreadable cloud: {exc}", kind="unreadable")])
            return
        self._publish(self.pipeline.add_scan(points, stamp_ns, msg.header.frame_id, now=time.monotonic()))

    def _on_timer(self) -> None:
        self._publish(self.pipeline.poll(time.monotonic()))

    # ------------------------------------------------------------------ outputs
    def _publish(self, outcomes: list[ScanOutcome]) -> None:
        for note in self.pipeline.pop_notices():
            self.get_logger().warning(note)
        for o in outcomes:
            stamp = o.stamp_ns * 1e-9
            if o.status == OUTCOME_DROPPED:
                self.status.report(o.stamp_ns, o.status, reason=o.reason, terminal=True,
                                   level=DiagnosticStatus.WARN, kind=o.kind)
                self.get_logger().warning(f"scan {stamp:.3f} dropped: {o.reason}", throttle_duration_sec=2.0)
                continue
            cloud, meta = cloud_info_to_msgs(o.cloud_info, serialized=True)
            self.pub_cloud.publish(cloud)
            self.pub_meta.publish(meta)
            s = o.stats
            values = dict(deskew=o.deskew, points=s.n_points, raw_points=s.n_raw,
                          nonfinite=s.n_nonfinite, out_of_range=s.n_out_of_range,
                          bad_ring=s.n_bad_ring, duplicate_cell=s.n_duplicate_cell,
                          ring_source=s.ring_source, time_source=s.time_source)
            if o.status == OUTCOME_NOT_DESKEWED:
                self.status.report(o.stamp_ns, o.status, reason=o.reason, level=DiagnosticStatus.WARN,
                                   **values)
                self.get_logger().warning(f"scan {stamp:.3f} published WITHOUT deskew: {o.reason}",
                                          throttle_duration_sec=2.0)
            else:
                self.status.report(o.stamp_ns, o.status, **values)
            if s.n_nonfinite:
                self.get_logger().warning(f"scan {stamp:.3f}: removed {s.n_nonfinite} NaN/inf points",
                                          throttle_duration_sec=10.0)
            if s.n_bad_ring and s.n_bad_ring > 0.1 * max(s.n_raw, 1):
                self.get_logger().warning(
                    f"scan {stamp:.3f}: {s.n_bad_ring} points have a ring outside "
                    f"0..{self.params.N_SCAN - 1}: is N_SCAN right for this lidar?",
                    throttle_duration_sec=10.0)

    def on_shutdown(self) -> None:
        """Publish what is still waiting for the IMU (flagged), then log the counters."""
        try:
            self._publish(self.pipeline.flush())
        except Exception as exc:
            print(f"[image_projection] could not flush the last scans: {exc!r}", flush=True)
        counters = dict(self.pipeline.counters, skipped_by_gate=self.n_skipped_by_gate)
        print(f"[image_projection] counters: {counters}", flush=True)
        write_node_summary(self, self.params, counters)


def main(args=None) -> int:
    return run_node(ImageProjectionNode, args, prog="image_projection")


if __name__ == "__main__":
    exit_process(main())
