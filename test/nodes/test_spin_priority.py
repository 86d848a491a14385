"""The draining spinner's ``spin_priority``: IMU preintegration's corrections are delivered in
publication order with the IMU waiting beside them, whatever queue the wake-up drains first: a
correction published before IMU goes first, IMU published before a correction (the lossless
player's lead past a sweep, still queued) goes first. This is what makes lossless runs of a bag
give the offline pipeline's trajectory (see the README, "Offline pipeline and determinism")."""
from __future__ import annotations

import time

import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS 2 wheels")

from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import Int64

from adaptive_lio_sam.nodes.spin import DrainingSpinner

pytestmark = pytest.mark.ros
DEEP = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)


@pytest.mark.parametrize("priority", [False, True])
@pytest.mark.parametrize("first_published", [True, False])
def test_a_priority_subscription_is_served_in_publication_order(priority: bool, first_published: bool,
                                                                node_pair) -> None:
    node, probe, executor, _ = node_pair
    order: list[str] = []
    # created first, as IMU preintegration creates its IMU subscription first
    node.create_subscription(Int64, "bulk", lambda m: order.append(f"bulk{m.data}"), DEEP)
    first = node.create_subscription(Int64, "first", lambda m: order.append("first"), DEEP)
    if priority:
        node.spin_priority = (first,)
    spinner = DrainingSpinner(node, executor)
    try:
        bulk_pub = probe.create_publisher(Int64, "bulk", DEEP)
        first_pub = probe.create_publisher(Int64, "first", DEEP)
        deadline = time.monotonic() + 10.0
        while bulk_pub.get_subscription_count() == 0 or first_pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline, "no match"
            spinner.spin_once(timeout_sec=0.05)
        time.sleep(0.2)
        if first_published:
            first_pub.publish(Int64(data=0))
        for k in range(50):
            bulk_pub.publish(Int64(data=k))
        if not first_published:
            first_pub.publish(Int64(data=0))       # published last, waiting beside the bulk
        time.sleep(0.3)                            # both queues filled before the next wake
        deadline = time.monotonic() + 10.0
        while len(order) < 51:
            assert time.monotonic() < deadline, order
            spinner.spin_once(timeout_sec=0.05)
        bulk = [o for o in order if o != "first"]
        assert bulk == [f"bulk{k}" for k in range(50)]   # nothing lost or reordered
        if priority:
            assert order.index("first") == (0 if first_published else 50), order[:5] + order[-5:]
        else:
            # without priority the subscription created first is drained first: the race the
            # priority removes
            assert order.index("first") == 50, order[-5:]
    finally:
        spinner.close()


def test_a_held_priority_message_is_delivered_without_a_later_message(node_pair) -> None:
    """A correction with no IMU after it (the bag's end) is delivered after hold_limit."""
    node, probe, executor, _ = node_pair
    order: list[str] = []
    node.create_subscription(Int64, "bulk", lambda m: order.append("bulk"), DEEP)
    first = node.create_subscription(Int64, "first", lambda m: order.append("first"), DEEP)
    node.spin_priority = (first,)
    spinner = DrainingSpinner(node, executor)
    try:
        first_pub = probe.create_publisher(Int64, "first", DEEP)
        deadline = time.monotonic() + 10.0
        while first_pub.get_subscription_count() == 0:
            assert time.monotonic() < deadline, "no match"
            spinner.spin_once(timeout_sec=0.05)
        time.sleep(0.2)
        sent = time.monotonic()
        first_pub.publish(Int64(data=0))
        while not order:
            assert time.monotonic() < sent + 5.0, "never delivered"
            spinner.spin_once(timeout_sec=1.0)
        assert order == ["first"]
        assert time.monotonic() - sent < spinner.hold_limit + 0.5
    finally:
        spinner.close()


def test_imu_preintegration_serves_its_corrections_first() -> None:
    from adaptive_lio_sam import topics
    from adaptive_lio_sam.nodes.imu_preintegration import ImuPreintegrationNode

    context = rclpy.Context()
    rclpy.init(context=context)
    node = ImuPreintegrationNode(context=context)
    try:
        assert [s.topic_name for s in node.spin_priority] == ["/" + topics.MAPPING_ODOMETRY_INCREMENTAL]
    finally:
        node.destroy_node()
        rclpy.try_shutdown(context=context)
