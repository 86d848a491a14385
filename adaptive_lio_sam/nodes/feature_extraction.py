"""feature_extraction node: LIO-SAM's featureExtraction around core.features.

Pairs the two messages of the deskewed cloud info by exact stamp, extracts edge and surface
features and publishes the feature cloud info pair on ``lio_sam/feature/cloud_info`` (+ ``/meta``,
points: edges labelled LABEL_EDGE then the downsampled surface cloud labelled LABEL_SURFACE),
plus ``lio_sam/feature/cloud_corner`` and ``cloud_surface`` as plain xyz clouds for viewing.
A scan whose two halves never pair, or whose cloud info is unreadable, is reported as dropped
(terminal) on ``lio_sam/scan_status``; the others get a non-terminal ``features`` status.
"""
from __future__ import annotations

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rclpy.node import Node
from sensor_msgs.msg import PointCloud2

from .. import topics
from ..conversions import (
    CloudLayoutError,
    cloud_info_to_msgs,
    msgs_to_cloud_info,
    stamp_from_cdr,
    stamp_to_ns,
    xyz_to_pointcloud2,
)
from ..core.cloud_info import LABEL_EDGE, LABEL_SURFACE
from ..core.features import get_feature_extractor
from ..core.stamp_pairing import ExactStampPairer
from .base import QOS_INTERNAL, ScanStatusReporter, declare_params, exit_process, run_node, write_node_summary

__all__ = ["FeatureExtractionNode", "main"]

OUTCOME_FEATURES = "features"


class FeatureExtractionNode(Node):
    def __init__(self, **kwargs) -> None:
        super().__init__("feature_extraction", **kwargs)
        self.params = p = declare_params(self)
        self.extractor = get_feature_extractor(p)
        self.status = ScanStatusReporter(self)
        self.pairer = ExactStampPairer(max_pending=20)
        self._reported_unpaired = 0
        self.counters: dict[str, int] = {"extracted": 0, "dropped": 0}
        # the cloud arrives serialized and is read as a view of its bytes (conversions), and the
        # feature cloud leaves as bytes: no rclpy message conversion of ~0.7 MB per scan
        self.create_subscription(PointCloud2, topics.DESKEW_CLOUD_INFO, self._on_cloud, QOS_INTERNAL,
                                 raw=True)
        self.create_subscription(DiagnosticArray, topics.DESKEW_CLOUD_INFO + topics.META_SUFFIX,
                                 self._on_meta, QOS_INTERNAL)
        self.pub_cloud = self.create_publisher(PointCloud2, topics.FEATURE_CLOUD_INFO, QOS_INTERNAL)
        self.pub_meta = self.create_publisher(DiagnosticArray, topics.FEATURE_CLOUD_INFO + topics.META_SUFFIX,
                                              QOS_INTERNAL)
        self.pub_corner = self.create_publisher(PointCloud2, topics.FEATURE_CORNER, QOS_INTERNAL)
        self.pub_surface = self.create_publisher(PointCloud2, topics.FEATURE_SURFACE, QOS_INTERNAL)
        self.get_logger().info(
            f"feature extraction ready: edgeThreshold {p.edgeThreshold}, surfThreshold "
            f"{p.surfThreshold}, odometrySurfLeafSize {p.odometrySurfLeafSize}")

    def _on_cloud(self, data: bytes) -> None:
        pair = self.pairer.add_first(stamp_from_cdr(data), data)
        self._report_unpaired()
        if pair is not None:
            self._on_pair(*pair)

    def _on_meta(self, msg: DiagnosticArray) -> None:
        pair = self.pairer.add_second(stamp_to_ns(msg.header.stamp), msg)
        self._report_unpaired()
        if pair is not None:
            self._on_pair(*pair)

    def _report_unpaired(self) -> None:
        lost = self.pairer.unpaired_stamps[-(self.pairer.n_unpaired - self._reported_unpaired):] \
            if self.pairer.n_unpaired > self._reported_unpaired else []
        for stamp_ns in lost:
            self._drop(stamp_ns, "the cloud info's other half (cloud or meta) never arrived")
        self._reported_unpaired = self.pairer.n_unpaired

    def _drop(self, stamp_ns: int, reason: str) -> None:
        self.counters["dropped"] += 1
        self.status.report(stamp_ns, "dropped", reason=reason, terminal=True, level=DiagnosticStatus.WARN)
        self.get_logger().warning(f"scan {stamp_ns * 1e-9:.3f} dropped: {reason}", throttle_duration_sec=2.0)

    def _on_pair(self, cloud: bytes, meta: DiagnosticArray) -> None:
        stamp_ns = stamp_to_ns(meta.header.stamp)    # the pair's key: the cloud's stamp too
        try:
            ci = msgs_to_cloud_info(cloud, meta)
            result = self.extractor.extract(ci)
        except (CloudLayoutError, ValueError) as exc:
            self._drop(stamp_ns, f"unusable cloud info: {exc}")
            return
        fc = result.feature_cloud
        out_cloud, out_meta = cloud_info_to_msgs(fc, serialized=True)
        self.pub_cloud.publish(out_cloud)
        self.pub_meta.publish(out_meta)
        if self.pub_corner.get_subscription_count():
            self.pub_corner.publish(xyz_to_pointcloud2(fc.xyz(LABEL_EDGE), stamp_ns, fc.frame_id))
        if self.pub_surface.get_subscription_count():
            self.pub_surface.publish(xyz_to_pointcloud2(fc.xyz(LABEL_SURFACE), stamp_ns, fc.frame_id))
        self.counters["extracted"] += 1
        self.status.report(stamp_ns, OUTCOME_FEATURES, edges=result.n_edges, surface=result.n_surface)

    def on_shutdown(self) -> None:
        summary = {**self.counters, "unpaired": self.pairer.n_unpaired}
        print(f"[feature_extraction] counters: {summary}", flush=True)
        write_node_summary(self, self.params, summary)


def main(args=None) -> int:
    return run_node(FeatureExtractionNode, args, prog="feature_extraction")


if __name__ == "__main__":
    exit_process(main())
