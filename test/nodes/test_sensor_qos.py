"""The sensor subscriptions follow sensorQosReliability: best effort by default (every driver
matches it), reliable when slam_run --lossless asks (nothing lost in transport)."""
from __future__ import annotations

import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS 2 wheels")

from rclpy.parameter import Parameter
from rclpy.qos import ReliabilityPolicy

from adaptive_lio_sam import topics
from adaptive_lio_sam.nodes.image_projection import ImageProjectionNode
from adaptive_lio_sam.nodes.imu_preintegration import ImuPreintegrationNode
from adaptive_lio_sam.nodes.map_optimization import MapOptimizationNode

pytestmark = pytest.mark.ros


def _reliabilities(node_class, reliability: str | None) -> dict[str, ReliabilityPolicy]:
    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        overrides = [] if reliability is None else [Parameter("sensorQosReliability", value=reliability)]
        node = node_class(context=context, parameter_overrides=overrides)
        try:
            return {s.topic_name.lstrip("/"): s.qos_profile.reliability for s in node.subscriptions}
        finally:
            node.destroy_node()
    finally:
        rclpy.try_shutdown(context=context)


@pytest.mark.parametrize("node_class, sensor_topics", [
    (ImageProjectionNode, ("points_raw", "imu_raw")),
    (ImuPreintegrationNode, ("imu_raw",)),
    (MapOptimizationNode, ("gps/fix",)),
])
def test_sensor_subscriptions_follow_the_parameter(node_class, sensor_topics) -> None:
    default = _reliabilities(node_class, None)
    reliable = _reliabilities(node_class, "reliable")
    for topic in sensor_topics:
        assert default[topic] == ReliabilityPolicy.BEST_EFFORT, (topic, default)
        assert reliable[topic] == ReliabilityPolicy.RELIABLE, (topic, reliable)


def test_image_projection_takes_the_imu_odometry_reliably_always() -> None:
    odometry = topics.imu_incremental_topic("odometry/imu").lstrip("/")
    assert _reliabilities(ImageProjectionNode, None)[odometry] == ReliabilityPolicy.RELIABLE
