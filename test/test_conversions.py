from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.core.cloud_info import (
    CLOUD_INFO_DTYPE,
    LABEL_EDGE,
    CloudInfo,
    ScanMeta,
    ring_index_ranges,
)
from adaptive_lio_sam.core.cloud_layout import VELODYNE_DTYPE, CloudLayoutError
from adaptive_lio_sam.core.geometry import pose_from_xyzrpy

conv = pytest.importorskip("adaptive_lio_sam.conversions", reason="needs the ROS 2 message packages")


def test_velodyne_cloud_round_trip_is_exact_and_zero_copy():
    pts = np.zeros(100, dtype=VELODYNE_DTYPE)
    pts["x"] = np.arange(100)
    pts["ring"] = np.arange(100) % 16
    pts["time"] = np.linspace(0, 0.1, 100)
    msg = conv.array_to_pointcloud2(pts, 1_700_000_000_123_456_789, "velodyne")
    assert msg.point_step == 22 and [f.name for f in msg.fields] == list(VELODYNE_DTYPE.names)
    back = conv.pointcloud2_to_array(msg)
    assert back.dtype == VELODYNE_DTYPE and np.array_equal(back, pts)
    assert conv.stamp_to_ns(msg.header.stamp) == 1_700_000_000_123_456_789


def test_truncated_cloud_is_a_clear_error():
    pts = np.zeros(10, dtype=VELODYNE_DTYPE)
    msg = conv.array_to_pointcloud2(pts, 0, "v")
    msg.width = 20
    with pytest.raises(CloudLayoutError, match="truncated"):
        conv.pointcloud2_to_array(msg)


def test_cloud_info_round_trip():
    pts = np.zeros(5, dtype=CLOUD_INFO_DTYPE)
    pts["ring"] = [0, 0, 2, 2, 3]
    pts["label"][1] = LABEL_EDGE
    meta = ScanMeta(imu_available=True, imu_roll_init=0.1, imu_yaw_init=-3.0, odom_available=False,
                    initial_guess_x=1.25, deskew="imu_rotation", n_points=5)
    ci = CloudInfo(stamp_ns=42_000_000_001, points=pts, meta=meta, frame_id="base_link")
    cloud, diag = conv.cloud_info_to_msgs(ci)
    assert cloud.header.stamp == diag.header.stamp
    back = conv.msgs_to_cloud_info(cloud, diag)
    assert back.stamp_ns == ci.stamp_ns and back.meta == meta and np.array_equal(back.points, pts)
    start, end = ring_index_ranges(back.points["ring"], 4)
    assert list(start) == [0, 2, 2, 4] and list(end) == [2, 2, 4, 5]


def test_pose_and_covariance_messages():
    t = pose_from_xyzrpy(1, 2, 3, 0.1, -0.2, 0.3)
    assert np.allclose(conv.msg_to_pose(conv.pose_to_msg(t)), t)
    odo = conv.odometry_msg(5, "odom", "base_link", t, twist=[1, 0, 0, 0, 0, 0.5])
    stamp, pose = conv.odometry_to_pose(odo)
    assert stamp == pytest.approx(5e-9) and np.allclose(pose, t)
    cov = np.diag(np.arange(1, 7, dtype=float))
    msg = conv.pose_covariance_msg(0, "map", t, cov)
    assert np.allclose(np.reshape(msg.pose.covariance, (6, 6)), cov)


# Frame ids of every length mod 8 (each shifts the alignment of what follows)
FRAME_IDS = ["", "a", "ab", "abc", "imu", "imu_l", "lidar_", "imu_lin", "imu_link", "velodyne_1"]


def _imu_msg(rng, frame_id: str, stamp_ns: int, *, orientation: bool = True):
    from sensor_msgs.msg import Imu

    msg = Imu()
    msg.header.stamp = conv.ns_to_stamp(stamp_ns)
    msg.header.frame_id = frame_id
    q, a, w = rng.normal(size=4), rng.normal(size=3) * 9, rng.normal(size=3)
    msg.orientation.x, msg.orientation.y, msg.orientation.z, msg.orientation.w = (float(v) for v in q)
    msg.linear_acceleration.x, msg.linear_acceleration.y, msg.linear_acceleration.z = (float(v) for v in a)
    msg.angular_velocity.x, msg.angular_velocity.y, msg.angular_velocity.z = (float(v) for v in w)
    cov = [float(v) for v in rng.normal(size=9)]
    if not orientation:
        cov[0] = -1.0
    msg.orientation_covariance = cov
    msg.angular_velocity_covariance = [float(v) for v in rng.normal(size=9)]
    msg.linear_acceleration_covariance = [float(v) for v in rng.normal(size=9)]
    return msg


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_imu_read_from_its_bytes_equals_the_message_path(frame_id):
    """imu_from_cdr must give exactly imu_to_sample of rclpy's message (same floats: lossless
    runs stay byte-identical), whatever the frame id's length does to the alignment."""
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(len(frame_id))
    for orientation in (True, False):
        stamp_ns = int(rng.integers(0, 2**31)) * 1_000_000_000 + int(rng.integers(0, 10**9))
        msg = _imu_msg(rng, frame_id, stamp_ns, orientation=orientation)
        got_ns, got = conv.imu_from_cdr(serialize_message(msg))
        want = conv.imu_to_sample(msg)
        assert got_ns == stamp_ns and got.t == want.t
        assert got.acc.tobytes() == want.acc.tobytes() and got.gyr.tobytes() == want.gyr.tobytes()
        assert (got.quat is None) == (want.quat is None) == (not orientation)
        if orientation:
            assert got.quat.tobytes() == want.quat.tobytes()


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_odometry_bytes_round_trip_against_rclpy(frame_id):
    """OdometryEncoder writes what rclpy deserializes into odometry_msg's message, and
    odometry_from_cdr reads rclpy's bytes into odometry_to_pose's numbers."""
    from nav_msgs.msg import Odometry
    from rclpy.serialization import deserialize_message, serialize_message

    rng = np.random.default_rng(7 + len(frame_id))
    child = frame_id[::-1] + "x" * int(rng.integers(0, 8))
    pose = pose_from_xyzrpy(*(rng.normal(size=3) * 50), *rng.uniform(-3, 3, size=3))
    twist = rng.normal(size=6)
    stamp_ns = int(rng.integers(0, 2**31)) * 1_000_000_000 + int(rng.integers(0, 10**9))
    msg = conv.odometry_msg(stamp_ns, frame_id, child, pose, twist)
    data = conv.OdometryEncoder(frame_id, child).encode(stamp_ns, pose, twist)
    assert deserialize_message(data, Odometry) == msg

    cov = rng.normal(size=36)
    msg = conv.odometry_msg(stamp_ns, frame_id, child, pose, twist, pose_covariance=cov)
    t, got, got_cov = conv.odometry_from_cdr(serialize_message(msg))
    want_t, want = conv.odometry_to_pose(msg)
    assert t == want_t and got.tobytes() == want.tobytes()
    assert np.array_equal(got_cov, cov)


def test_big_endian_imu_bytes_are_read_too():
    """CDR's encapsulation header names the byte order: a big-endian writer's bytes (the
    little-endian ones with every field swapped) give the same sample."""
    import struct

    from rclpy.serialization import serialize_message

    msg = _imu_msg(np.random.default_rng(3), "imu", 1_700_000_000_123_456_789)
    le = serialize_message(msg)
    sec, nanosec, n = struct.unpack_from("<iII", le, 4)
    pos = 12 + n
    doubles_at = 4 + pos + (-pos % 8)
    be = (b"\x00\x00\x00\x00" + struct.pack(">iII", sec, nanosec, n) + le[16:16 + n]
          + bytes(doubles_at - 16 - n) + struct.pack(">37d", *struct.unpack_from("<37d", le, doubles_at)))
    assert conv.imu_from_cdr(be)[1].acc.tobytes() == conv.imu_from_cdr(le)[1].acc.tobytes()
    assert conv.imu_from_cdr(be)[0] == conv.imu_from_cdr(le)[0]


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_cloud_bytes_are_the_message_rclpy_serializes(frame_id):
    """array_to_pointcloud2_cdr (what image projection publishes) deserializes into exactly
    array_to_pointcloud2's message, for both layouts and any frame id length."""
    from rclpy.serialization import deserialize_message
    from sensor_msgs.msg import PointCloud2

    rng = np.random.default_rng(len(frame_id))
    for dtype, n in ((CLOUD_INFO_DTYPE, 257), (VELODYNE_DTYPE, 33), (VELODYNE_DTYPE, 0)):
        raw = rng.integers(0, 256, size=n * dtype.itemsize, dtype=np.uint8).tobytes()
        pts = np.frombuffer(raw, dtype=dtype)
        want = conv.array_to_pointcloud2(pts, 1_700_000_000_123_456_789, frame_id)
        got = deserialize_message(conv.array_to_pointcloud2_cdr(pts, 1_700_000_000_123_456_789,
                                                                frame_id), PointCloud2)
        assert got == want


@pytest.mark.parametrize("frame_id", FRAME_IDS)
def test_cloud_read_from_its_bytes_is_the_message_rclpy_deserializes(frame_id):
    """pointcloud2_from_cdr (how feature extraction and map optimization read a cloud info)
    gives the stamp, frame and points of rclpy's deserialized message, for the bytes rclpy
    serializes and for the ones image projection writes, packed and row-padded, both layouts."""
    from rclpy.serialization import serialize_message

    rng = np.random.default_rng(len(frame_id) + 7)
    stamp = 1_700_000_000_987_654_321
    for dtype, n in ((CLOUD_INFO_DTYPE, 129), (VELODYNE_DTYPE, 17), (CLOUD_INFO_DTYPE, 0)):
        pts = np.frombuffer(rng.integers(0, 256, size=n * dtype.itemsize, dtype=np.uint8).tobytes(),
                            dtype=dtype)
        msg = conv.array_to_pointcloud2(pts, stamp, frame_id)
        for data in (serialize_message(msg), conv.array_to_pointcloud2_cdr(pts, stamp, frame_id)):
            view = conv.pointcloud2_from_cdr(data)
            assert (view.stamp_ns, view.frame_id) == (stamp, frame_id)
            assert conv.stamp_from_cdr(data) == stamp
            assert view.points.dtype == conv.pointcloud2_to_array(msg).dtype
            assert view.points.tobytes() == pts.tobytes()
    # an organized cloud with padded rows (row_step > width * point_step)
    pts = np.frombuffer(rng.integers(0, 256, size=6 * 22, dtype=np.uint8).tobytes(), dtype=VELODYNE_DTYPE)
    msg = conv.array_to_pointcloud2(pts, stamp, frame_id)
    msg.height, msg.width, msg.row_step = 2, 3, 3 * 22 + 5
    raw = pts.tobytes()
    msg.data = raw[:66] + bytes(5) + raw[66:] + bytes(5)
    assert conv.pointcloud2_from_cdr(serialize_message(msg)).points.tobytes() == raw


def test_unreadable_cloud_bytes_are_a_layout_error():
    pts = np.zeros(10, dtype=CLOUD_INFO_DTYPE)
    data = conv.array_to_pointcloud2_cdr(pts, 1, "lidar")
    with pytest.raises(CloudLayoutError):
        conv.pointcloud2_from_cdr(data[:60])
    with pytest.raises(CloudLayoutError):
        conv.pointcloud2_from_cdr(data[:-40])   # the points cut short


def test_cloud_info_from_its_bytes_is_the_one_from_its_message():
    """msgs_to_cloud_info takes the cloud half as a message or as its serialized bytes (how the
    nodes receive it) and gives the same cloud info; bytes of another layout are refused."""
    from rclpy.serialization import serialize_message

    pts = np.zeros(50, dtype=CLOUD_INFO_DTYPE)
    pts["x"] = np.arange(50)
    pts["label"] = 2
    ci = CloudInfo(stamp_ns=1_700_000_000_500_000_000, points=pts, frame_id="lidar",
                   meta=ScanMeta(imu_available=True, imu_roll_init=0.125, deskew="imu_rotation"))
    cloud, meta = conv.cloud_info_to_msgs(ci)
    from_msg = conv.msgs_to_cloud_info(cloud, meta)
    for data in (serialize_message(cloud), conv.cloud_info_to_msgs(ci, serialized=True)[0]):
        got = conv.msgs_to_cloud_info(data, meta)
        assert (got.stamp_ns, got.frame_id, got.meta) == (from_msg.stamp_ns, from_msg.frame_id, from_msg.meta)
        assert got.points.tobytes() == from_msg.points.tobytes()
    velodyne = conv.array_to_pointcloud2_cdr(np.zeros(5, dtype=VELODYNE_DTYPE), ci.stamp_ns, "lidar")
    with pytest.raises(CloudLayoutError, match="not a cloud info"):
        conv.msgs_to_cloud_info(velodyne, meta)
