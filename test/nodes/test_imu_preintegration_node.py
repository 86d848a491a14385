"""The IMU preintegration node in-process: 6-axis IMU of a known motion and lidar odometry in,
IMU-rate and fused odometry out; bad IMU stamps are rejected and counted."""
from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy", reason="needs the ROS 2 wheels")
gtsam = pytest.importorskip("gtsam")

from nav_msgs.msg import Odometry
from rclpy.executors import SingleThreadedExecutor
from rclpy.parameter import Parameter
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Imu

from adaptive_lio_sam import topics
from adaptive_lio_sam.config import Params
from adaptive_lio_sam.conversions import msg_to_pose, ns_to_stamp, odometry_msg, stamp_to_ns
from adaptive_lio_sam.core.geometry import make_pose, quat_to_rot
from adaptive_lio_sam.nodes.base import QOS_INTERNAL
from adaptive_lio_sam.nodes.imu_preintegration import ImuPreintegrationNode

pytestmark = pytest.mark.ros
T0_NS = 1_700_000_000_000_000_000
G = 9.81
IMU_DT_NS = 5_000_000          # 200 Hz
IMU_OFFSET_NS = 1_300_000      # IMU stamps not aligned with the scans'
SCAN_DT_NS = 100_000_000       # 10 Hz lidar odometry
LATENCY_NS = 50_000_000        # a scan's odometry arrives after 50 ms more IMU
LEVER = np.array([0.3, -0.2, 0.1])  # extrinsicTrans
OMEGA = np.array([0.0, 0.0, 0.5])
VELOCITY = np.array([2.0, 0.0, 0.0])
# Same physics as test/core/test_imu_preintegration.py: GTSAM's first-order integration leaves
# eps = |w x v| |w| dt / 2 = 1.25e-3 m/s^2 of specific-force error, absorbed by the graph into
# sub-mm offsets; 3 mm bounds the pose, 4 eps * 1 s the velocity.
EPS = 1.0 * 0.5 * 0.005 / 2
# The loop closure between the incremental and the global mapping odometry
LOOP_CORRECTION = make_pose(quat_to_rot(np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])), [1.0, -2.0, 0.5])


class Harness:
    """The node plus a probe playing the IMU driver and map optimization."""

    def __init__(self, incremental_rate: float = 0.0) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.incremental_rate = incremental_rate
        # default extrinsicRot; the incremental odometry at every IMU message unless asked
        overrides = {"imuGravity": G, "extrinsicTrans": LEVER.tolist(),
                     "imu_preintegration.incremental_odometry_rate": incremental_rate}
        self.node = ImuPreintegrationNode(
            context=self.context,
            parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        self.params: Params = self.node.params
        self.probe = rclpy.create_node("probe", context=self.context)
        reliable = QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE)
        self.imu_pub = self.probe.create_publisher(Imu, self.params.imuTopic, reliable)
        self.inc_pub = self.probe.create_publisher(Odometry, topics.MAPPING_ODOMETRY_INCREMENTAL,
                                                   QOS_INTERNAL)
        self.map_pub = self.probe.create_publisher(Odometry, topics.MAPPING_ODOMETRY, QOS_INTERNAL)
        self.incremental: list[Odometry] = []
        self.fused: list[Odometry] = []
        self.probe.create_subscription(Odometry, topics.imu_incremental_topic(self.params.odomTopic),
                                       self.incremental.append, reliable)
        self.probe.create_subscription(Odometry, self.params.odomTopic, self.fused.append, reliable)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.executor.add_node(self.probe)
        self.scenario = gtsam.ConstantTwistScenario(OMEGA, VELOCITY)
        self.runner = gtsam.ScenarioRunner(self.scenario, gtsam.PreintegrationParams.MakeSharedU(G),
                                           0.005, gtsam.imuBias.ConstantBias())
        self.imu_sent = 0
        self.imu_stamps: list[int] = []

    def spin_until(self, condition, timeout: float = 10.0) -> None:
        deadline = time.monotonic() + timeout
        while not condition():
            if time.monotonic() > deadline:
                raise AssertionError("timed out waiting for the IMU preintegration node")
            self.executor.spin_once(timeout_sec=0.01)

    def connect(self) -> None:
        self.spin_until(lambda: all(p.get_subscription_count() > 0
                                    for p in (self.imu_pub, self.inc_pub, self.map_pub)))

    # truth, with the IMU's axes those of the lidar (the graph's frame)
    def lidar_pose(self, stamp_ns: int) -> np.ndarray:
        t = (stamp_ns - T0_NS) * 1e-9
        return self.scenario.pose(t).matrix() @ make_pose(np.eye(3), -LEVER)

    def lidar_twist(self, stamp_ns: int) -> np.ndarray:
        t = (stamp_ns - T0_NS) * 1e-9
        rot = self.scenario.pose(t).rotation().matrix()
        v = self.scenario.velocity_n(t) + rot @ np.cross(OMEGA, -LEVER)
        return np.concatenate([rot.T @ v, OMEGA])

    def imu_message(self, stamp_ns: int) -> Imu:
        """A 6-axis IMU message in the IMU's own axes: acc_lidar = extrinsicRot @ acc_imu."""
        t = (stamp_ns - T0_NS) * 1e-9
        rot = self.params.extrinsic_rot
        acc = rot.T @ self.runner.actualSpecificForce(t)
        gyr = rot.T @ self.runner.actualAngularVelocity(t)
        msg = Imu()
        msg.header.stamp = ns_to_stamp(stamp_ns)
        msg.header.frame_id = "imu_link"
        la, av = msg.linear_acceleration, msg.angular_velocity
        la.x, la.y, la.z = (float(v) for v in acc)
        av.x, av.y, av.z = (float(v) for v in gyr)
        msg.orientation.w = 0.0  # no orientation: a 6-axis IMU (REP 145)
        cov = [0.0] * 9
        cov[0] = -1.0
        msg.orientation_covariance = cov
        return msg

    def send_imu(self, msg: Imu) -> None:
        self.imu_sent += 1
        self.imu_pub.publish(msg)

    def play(self, n_scans: int) -> None:
        """IMU up to each scan time + latency, then that scan's mapping odometries."""
        k_imu = 0
        for k in range(n_scans):
            scan_ns = T0_NS + k * SCAN_DT_NS
            while (stamp := T0_NS + IMU_OFFSET_NS + k_imu * IMU_DT_NS) <= scan_ns + LATENCY_NS:
                self.send_imu(self.imu_message(stamp))
                self.imu_stamps.append(stamp)
                k_imu += 1
            self.spin_until(lambda: self.node.imu_messages == self.imu_sent)
            truth = self.lidar_pose(scan_ns)
            self.map_pub.publish(odometry_msg(scan_ns, "odom", "base_link", LOOP_CORRECTION @ truth))
            self.inc_pub.publish(odometry_msg(scan_ns, "odom", "base_link", truth))
            self.spin_until(lambda n=k + 1: self.node.corrections_received == n
                            and self.node.mapping_odometries_received == n)
        # the outputs of the last IMU messages may still be in transit (the thinned
        # incremental odometry need not carry the last stamp)
        self.spin_until(lambda: bool(self.incremental) and bool(self.fused)
                        and stamp_to_ns(self.fused[-1].header.stamp) == self.imu_stamps[-1]
                        and stamp_to_ns(self.incremental[-1].header.stamp)
                        >= self.imu_stamps[-1 if self.incremental_rate == 0 else -2])

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        self.probe.destroy_node()
        rclpy.try_shutdown(context=self.context)


@pytest.fixture
def harness():
    h = Harness()
    try:
        h.connect()
        yield h
    finally:
        h.close()


def test_node_publishes_imu_rate_odometry_of_the_known_motion(harness):
    h = harness
    h.play(25)  # 2.5 s
    # One IMU-rate odometry per IMU message from the first optimized correction on (the scan at
    # 0.1 s, handled once the IMU up to 0.15 s was in), at the IMU's stamps
    ready_ns = T0_NS + SCAN_DT_NS + LATENCY_NS
    expected = [s for s in h.imu_stamps if s > ready_ns]
    assert [stamp_to_ns(m.header.stamp) for m in h.incremental] == expected
    assert [stamp_to_ns(m.header.stamp) for m in h.fused] == expected
    assert h.incremental[0].header.frame_id == h.params.odometryFrame
    assert h.incremental[0].child_frame_id == h.params.lidarFrame

    # From 1 s on, the bounds of the core's exactness test
    late = [m for m in h.incremental if stamp_to_ns(m.header.stamp) >= T0_NS + 1_000_000_000]
    pos_err = [np.linalg.norm(msg_to_pose(m.pose.pose)[:3, 3]
                              - h.lidar_pose(stamp_to_ns(m.header.stamp))[:3, 3]) for m in late]
    assert max(pos_err) < 3e-3, f"IMU odometry {max(pos_err):.2e} m from the truth"
    twist_err = []
    for m in late:
        tw = m.twist.twist
        got = np.array([tw.linear.x, tw.linear.y, tw.linear.z, tw.angular.x, tw.angular.y, tw.angular.z])
        twist_err.append(np.abs(got - h.lidar_twist(stamp_to_ns(m.header.stamp))))
    twist_err = np.array(twist_err)
    assert twist_err[:, :3].max() < 4 * EPS, "body velocity of the lidar (ROS twist convention)"
    assert twist_err[:, 3:].max() < 2e-4, "bias-corrected angular rate"

    # The fused odometry is the global mapping pose composed with the IMU increment: here the
    # truth moved by the loop correction
    fused_err = [np.linalg.norm(msg_to_pose(m.pose.pose)[:3, 3]
                                - (LOOP_CORRECTION @ h.lidar_pose(stamp_to_ns(m.header.stamp)))[:3, 3])
                 for m in h.fused if stamp_to_ns(m.header.stamp) >= T0_NS + 1_000_000_000]
    assert max(fused_err) < 3e-3, f"fused odometry {max(fused_err):.2e} m from the truth"

    # Cheap enough for 500 Hz: 2 ms per message would saturate a core (measured: ~0.2-0.4 ms)
    cpu = h.node.cpu_per_imu_message
    print(f"CPU per IMU message: {cpu * 1e6:.0f} us over {h.node.imu_messages} messages")
    assert cpu < 2e-3


def test_incremental_odometry_is_thinned_to_its_rate_and_the_fused_one_is_not():
    h = Harness(incremental_rate=100.0)
    try:
        h.connect()
        h.play(15)
        inc = np.array([stamp_to_ns(m.header.stamp) for m in h.incremental])
        fused = [stamp_to_ns(m.header.stamp) for m in h.fused]
        ready_ns = T0_NS + SCAN_DT_NS + LATENCY_NS
        assert fused == [s for s in h.imu_stamps if s > ready_ns]      # IMU rate, 200 Hz
        # 100 Hz from a 200 Hz IMU: every other sample, never closer than 10 ms
        assert np.diff(inc).min() >= 10_000_000 - 100_000
        assert abs(len(inc) - len(fused) / 2) <= 2
        # the first odometry of each 10 ms bin of stamp time, a grid that does not depend on
        # the sample the integration started at (what keeps the node graph and the offline
        # pipeline on the same stamps)
        bins = np.array(fused) // 10_000_000
        assert inc.tolist() == [s for k, s in enumerate(fused) if k == 0 or bins[k] != bins[k - 1]]
    finally:
        h.close()


def test_node_rejects_and_counts_imu_stamps_that_go_backwards(harness):
    h = harness
    h.play(5)
    n_out = len(h.incremental)
    last = h.imu_stamps[-1]
    # a repeated stamp and one 20 ms in the past: dropped, counted, no output, no crash
    for stamp in (last, last - 20_000_000):
        h.send_imu(h.imu_message(stamp))
    h.spin_until(lambda: h.node.imu_messages == h.imu_sent)
    assert h.node.core.stats["imu_rejected"] == 2
    # the node goes on with the next good message
    h.send_imu(h.imu_message(last + IMU_DT_NS))
    h.spin_until(lambda: len(h.incremental) == n_out + 1)
    assert stamp_to_ns(h.incremental[-1].header.stamp) == last + IMU_DT_NS
    assert h.node.core.stats["imu_rejected"] == 2


@pytest.mark.parametrize("override, names", [
    ("imuAccNoise:=-1.0", "imuAccNoise"),
    ("extrinsicTrans:=[0.0, 1.0]", "extrinsicTrans"),
])
def test_bad_parameter_stops_main_with_a_message_naming_it(override, names):
    env = dict(os.environ, ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST")
    proc = subprocess.run(
        [sys.executable, "-m", "adaptive_lio_sam.nodes.imu_preintegration", "--ros-args", "-p", override],
        capture_output=True, text=True, timeout=60, env=env)
    assert proc.returncode == 2, proc.stderr
    assert "configuration error" in proc.stderr and names in proc.stderr
    assert "Traceback" not in proc.stderr
