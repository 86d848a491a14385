"""The one place where ROS messages become numpy / core types and back.

Nodes call these functions and nothing else to read or build messages. The PointCloud2 readers
are zero-copy structured views (``np.frombuffer`` over ``msg.data``). The messages that arrive or
leave at IMU rate (``sensor_msgs/Imu`` in, ``nav_msgs/Odometry`` in and out) can also be read from
and written to their serialized (CDR) bytes directly, as raw subscriptions receive them and
``Publisher.publish`` accepts them: rclpy's own conversion costs ~0.1 ms per Imu and ~0.23 ms per
Odometry taken, ~0.14 ms per Odometry built and published; these take a few microseconds and give
the same numbers (tested field for field against rclpy's serializer).
"""
from __future__ import annotations

import array
import struct
from collections.abc import Sequence
from typing import TYPE_CHECKING, NamedTuple

import numpy as np
from builtin_interfaces.msg import Time
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus, KeyValue
from geometry_msgs.msg import Pose, PoseStamped, PoseWithCovarianceStamped
from nav_msgs.msg import Odometry, Path
from rclpy.serialization import deserialize_message
from sensor_msgs.msg import Imu, NavSatFix, PointCloud2, PointField, TimeReference
from std_msgs.msg import Header

from .core.cloud_info import CLOUD_INFO_DTYPE, META_STATUS_NAME, CloudInfo, ScanMeta
from .core.cloud_layout import (
    CloudLayoutError,
    FieldSpec,
    dtype_from_fields,
    fields_from_dtype,
    structured_view,
)
from .core.geometry import make_pose, quat_to_rot, rot_to_quat
from .core.sensors import GpsFix, ImuSample

if TYPE_CHECKING:
    from .core.interval_policy import CycleSignals

__all__ = [
    "stamp_to_ns",
    "ns_to_stamp",
    "stamp_to_sec",
    "make_header",
    "pointcloud2_to_array",
    "array_to_pointcloud2",
    "array_to_pointcloud2_cdr",
    "pointcloud2_from_cdr",
    "stamp_from_cdr",
    "CloudView",
    "xyz_to_pointcloud2",
    "cloud_fields",
    "imu_to_sample",
    "imu_from_cdr",
    "odometry_from_cdr",
    "OdometryEncoder",
    "navsatfix_to_fix",
    "cloud_info_to_msgs",
    "msgs_to_cloud_info",
    "pose_to_msg",
    "msg_to_pose",
    "odometry_msg",
    "odometry_to_pose",
    "pose_covariance_msg",
    "gate_horizon_msg",
    "gate_horizon_from_msg",
    "path_msg",
    "msg_to_pose_covariance",
    "diagnostic_array_msg",
    "diagnostic_values",
    "cycle_signals_msg",
    "msg_to_cycle_signals",
    "CloudLayoutError",
]


# ---------------------------------------------------------------------------- stamps / headers
def stamp_to_ns(stamp: Time) -> int:
    return int(stamp.sec) * 1_000_000_000 + int(stamp.nanosec)


def stamp_to_sec(stamp: Time) -> float:
    return stamp.sec + stamp.nanosec * 1e-9


def ns_to_stamp(ns: int) -> Time:
    ns = int(ns)
    return Time(sec=ns // 1_000_000_000, nanosec=ns % 1_000_000_000)


def make_header(stamp_ns: int, frame_id: str) -> Header:
    return Header(stamp=ns_to_stamp(stamp_ns), frame_id=frame_id)


# ---------------------------------------------------------------------------- point clouds
def cloud_fields(msg: PointCloud2) -> set[str]:
    return {f.name for f in msg.fields}


def pointcloud2_to_array(msg: PointCloud2) -> np.ndarray:
    """Structured view of the cloud's points (flat, height * width). Raises CloudLayoutError
    with a readable message for malformed clouds."""
    n = int(msg.width) * int(msg.height)
    if n == 0:
        return np.zeros(0, dtype=dtype_from_fields(msg.fields, max(int(msg.point_step), 1)))
    if msg.point_step <= 0:
        raise CloudLayoutError(f"point_step is {msg.point_step}")
    if msg.height > 1 and msg.row_step != msg.width * msg.point_step:
        # padded rows: copy row by row into a packed buffer
        raw = np.frombuffer(msg.data, dtype=np.uint8)
        rows = raw[: msg.height * msg.row_step].reshape(msg.height, msg.row_step)
        packed = np.ascontiguousarray(rows[:, : msg.width * msg.point_step]).reshape(-1)
        return structured_view(packed, dtype_from_fields(msg.fields, msg.point_step,
                                                         big_endian=msg.is_bigendian), n)
    dtype = dtype_from_fields(msg.fields, msg.point_step, big_endian=msg.is_bigendian)
    return structured_view(msg.data, dtype, n)


def _bytes_to_uint8_array(data: bytes) -> array.array:
    out = array.array("B")
    out.frombytes(data)
    return out


def array_to_pointcloud2(points: np.ndarray, stamp_ns: int, frame_id: str) -> PointCloud2:
    """A dense, unorganized (height 1) cloud of a structured array."""
    points = np.ascontiguousarray(points)
    msg = PointCloud2()
    msg.header = make_header(stamp_ns, frame_id)
    msg.height = 1
    msg.width = int(points.shape[0])
    msg.fields = [PointField(name=f.name, offset=f.offset, datatype=f.datatype, count=f.count)
                  for f in fields_from_dtype(points.dtype)]
    msg.is_bigendian = False
    msg.point_step = points.dtype.itemsize
    msg.row_step = msg.point_step * msg.width
    msg.data = _bytes_to_uint8_array(points.tobytes())
    msg.is_dense = True
    return msg


_XYZI = np.dtype({"names": ["x", "y", "z", "intensity"], "formats": ["<f4"] * 4,
                  "offsets": [0, 4, 8, 12], "itemsize": 16})


def xyz_to_pointcloud2(xyz: np.ndarray, stamp_ns: int, frame_id: str,
                       intensity: np.ndarray | None = None) -> PointCloud2:
    """x, y, z (and intensity) float32 cloud, for viewing (maps, features, registered scans)."""
    xyz = np.asarray(xyz)
    arr = np.zeros(xyz.shape[0], dtype=_XYZI)
    arr["x"], arr["y"], arr["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    if intensity is not None:
        arr["intensity"] = intensity
    return array_to_pointcloud2(arr, stamp_ns, frame_id)


# ---------------------------------------------------------------------------- IMU / GPS
def _imu_sample(t: float, quat: np.ndarray, orientation_cov0: float, acc: np.ndarray,
                gyr: np.ndarray) -> ImuSample:
    no_orientation = orientation_cov0 == -1.0 or not np.isfinite(quat).all() \
        or float(np.dot(quat, quat)) < 0.01
    return ImuSample(t=t, acc=acc, gyr=gyr,
                     quat=None if no_orientation else quat / np.linalg.norm(quat))


def imu_to_sample(msg: Imu) -> ImuSample:
    q = msg.orientation
    a, w = msg.linear_acceleration, msg.angular_velocity
    return _imu_sample(stamp_to_sec(msg.header.stamp), np.array([q.x, q.y, q.z, q.w]),
                       msg.orientation_covariance[0], np.array([a.x, a.y, a.z]),
                       np.array([w.x, w.y, w.z]))


# ---------------------------------------------------------------------------- serialized (CDR)
# Plain CDR (XCDR1, what rmw_fastrtps writes): a 4-byte encapsulation header (byte 1: 1 little,
# 0 big endian), then the fields in order, each aligned to its own size counted from the end of
# that header; a string is a uint32 length (with the terminating NUL) and its bytes.
_CDR_BYTE_ORDER = {b"\x00\x01": "<", b"\x00\x00": ">"}


def _cdr_start(data: bytes) -> str | None:
    """Byte order of plain-CDR ``data``; None for another encoding (the caller then lets rclpy
    deserialize it)."""
    return _CDR_BYTE_ORDER.get(bytes(data[:2])) if len(data) >= 4 else None


def _cdr_skip_string(data: bytes, order: str, pos: int) -> int:
    """Position after the string at ``pos`` (relative to the encapsulation header)."""
    pos += -pos % 4
    (length,) = struct.unpack_from(order + "I", data, 4 + pos)
    return pos + 4 + length


def _cdr_header(data: bytes, order: str) -> tuple[int, int]:
    """Stamp (ns) of the std_msgs/Header that starts the message, and the position after it."""
    sec, nanosec = struct.unpack_from(order + "iI", data, 4)
    return sec * 1_000_000_000 + nanosec, _cdr_skip_string(data, order, 8)


def imu_from_cdr(data: bytes) -> tuple[int, ImuSample]:
    """Header stamp (ns) and :func:`imu_to_sample` of a serialized sensor_msgs/Imu (the bytes a
    raw subscription receives)."""
    order = _cdr_start(data)
    if order is None:
        msg = deserialize_message(bytes(data), Imu)
        return stamp_to_ns(msg.header.stamp), imu_to_sample(msg)
    stamp_ns, pos = _cdr_header(data, order)
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    pos += -pos % 8
    # orientation (4), its covariance (9), angular velocity (3), its covariance (9), linear
    # acceleration (3), its covariance (9)
    v = struct.unpack_from(order + "37d", data, 4 + pos)
    return stamp_ns, _imu_sample(sec + nanosec * 1e-9, np.array(v[0:4]), v[4],
                                 np.array(v[25:28]), np.array(v[13:16]))


def odometry_from_cdr(data: bytes) -> tuple[float, np.ndarray, np.ndarray]:
    """:func:`odometry_to_pose` of a serialized nav_msgs/Odometry, and its pose covariance (36,)."""
    order = _cdr_start(data)
    if order is None:
        msg = deserialize_message(bytes(data), Odometry)
        return (*odometry_to_pose(msg), np.asarray(msg.pose.covariance, dtype=float))
    stamp_ns, pos = _cdr_header(data, order)
    sec, nanosec = divmod(stamp_ns, 1_000_000_000)
    pos = _cdr_skip_string(data, order, pos)  # child_frame_id
    pos += -pos % 8
    v = struct.unpack_from(order + "43d", data, 4 + pos)  # position, orientation, covariance
    return (sec + nanosec * 1e-9,
            make_pose(quat_to_rot(np.array(v[3:7])), np.array(v[0:3])), np.array(v[7:43]))


def _cdr_string(text: str, pos: int) -> tuple[bytes, int]:
    raw = text.encode() + b"\x00"
    pad = b"\x00" * (-pos % 4)
    return pad + struct.pack("<I", len(raw)) + raw, pos + len(pad) + 4 + len(raw)


class OdometryEncoder:
    """Serialized nav_msgs/Odometry of a fixed ``frame_id`` / ``child_frame_id`` pair: the bytes of
    ``serialize_message(odometry_msg(stamp_ns, frame_id, child_frame_id, pose, twist))`` (zero
    covariances), for ``Publisher.publish``."""

    def __init__(self, frame_id: str, child_frame_id: str) -> None:
        frame, pos = _cdr_string(frame_id, 8)
        child, pos = _cdr_string(child_frame_id, pos)
        self._frames = frame + child + b"\x00" * (-pos % 8)
        self._stamp = struct.Struct("<iI")
        self._pose = struct.Struct("<7d")
        self._twist = struct.Struct("<6d")
        self._zeros = bytes(36 * 8)

    def encode(self, stamp_ns: int, pose: np.ndarray, twist: Sequence[float]) -> bytes:
        sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
        q = rot_to_quat(pose[:3, :3])
        p = pose[:3, 3]
        return b"".join((b"\x00\x01\x00\x00", self._stamp.pack(sec, nanosec), self._frames,
                         self._pose.pack(float(p[0]), float(p[1]), float(p[2]), float(q[0]),
                                         float(q[1]), float(q[2]), float(q[3])),
                         self._zeros, self._twist.pack(*(float(x) for x in twist)), self._zeros))


def navsatfix_to_fix(msg: NavSatFix) -> GpsFix:
    cov = np.asarray(msg.position_covariance, dtype=float).reshape(3, 3)
    return GpsFix(
        t=stamp_to_sec(msg.header.stamp),
        latitude=msg.latitude,
        longitude=msg.longitude,
        altitude=msg.altitude,
        covariance=cov,
        status=int(msg.status.status),
    )


def array_to_pointcloud2_cdr(points: np.ndarray, stamp_ns: int, frame_id: str) -> bytes:
    """``serialize_message(array_to_pointcloud2(points, stamp_ns, frame_id))``, written directly
    (one copy of the points instead of rclpy's message conversion and serialization)."""
    points = np.ascontiguousarray(points)
    sec, nanosec = divmod(int(stamp_ns), 1_000_000_000)
    parts = [b"\x00\x01\x00\x00", struct.pack("<iI", sec, nanosec)]
    frame, pos = _cdr_string(frame_id, 8)
    parts.append(frame)
    fields = fields_from_dtype(points.dtype)
    pad = b"\x00" * (-pos % 4)
    parts.append(pad + struct.pack("<III", 1, points.shape[0], len(fields)))
    pos += len(pad) + 12
    for f in fields:
        name, pos = _cdr_string(f.name, pos)
        pad = b"\x00" * (-pos % 4)
        parts.append(name + pad + struct.pack("<IBxxxI", f.offset, f.datatype, f.count))
        pos += len(pad) + 12
    step = points.dtype.itemsize
    pad = b"\x00" * (-(pos + 1) % 4)  # is_bigendian, then point_step aligned
    parts.append(b"\x00" + pad + struct.pack("<III", step, step * points.shape[0], points.nbytes))
    parts += [points.tobytes(), b"\x01"]
    return b"".join(parts)


class CloudView(NamedTuple):
    """A PointCloud2 read from its serialized bytes: header stamp (ns), frame id and the points
    as a structured view of the bytes (:func:`pointcloud2_from_cdr`)."""

    stamp_ns: int
    frame_id: str
    points: np.ndarray


def stamp_from_cdr(data: bytes) -> int:
    """Header stamp (ns) of a serialized message that starts with a std_msgs/Header (a cloud
    info half taken raw: the pairing key, read before the rest)."""
    order = _cdr_start(data)
    if order is None:
        return stamp_to_ns(deserialize_message(bytes(data), PointCloud2).header.stamp)
    return _cdr_header(data, order)[0]


def pointcloud2_from_cdr(data: bytes) -> CloudView:
    """The header and :func:`pointcloud2_to_array` of a serialized sensor_msgs/PointCloud2 (the
    bytes a raw subscription receives), without rclpy's message conversion: the points are a
    zero-copy view. Raises CloudLayoutError for bytes that are not a readable cloud."""
    order = _cdr_start(data)
    if order is None:
        msg = deserialize_message(bytes(data), PointCloud2)
        return CloudView(stamp_to_ns(msg.header.stamp), msg.header.frame_id, pointcloud2_to_array(msg))
    try:
        stamp_ns, _ = _cdr_header(data, order)
        (length,) = struct.unpack_from(order + "I", data, 12)
        frame_id = bytes(data[16:16 + length - 1]).decode()
        pos = 12 + length
        pos += -pos % 4
        height, width, n_fields = struct.unpack_from(order + "III", data, 4 + pos)
        pos += 12
        fields = []
        for _ in range(n_fields):
            (length,) = struct.unpack_from(order + "I", data, 4 + pos)
            name = bytes(data[8 + pos:8 + pos + length - 1]).decode()
            pos += 4 + length
            pos += -pos % 4
            offset, datatype, count = struct.unpack_from(order + "IBxxxI", data, 4 + pos)
            pos += 12
            fields.append(FieldSpec(name, offset, datatype, count))
        big_endian = bool(data[4 + pos])
        pos += 1
        pos += -pos % 4
        point_step, row_step, n_bytes = struct.unpack_from(order + "III", data, 4 + pos)
        start = 4 + pos + 12
    except (struct.error, UnicodeDecodeError) as exc:
        raise CloudLayoutError(f"not a serialized PointCloud2 ({exc})") from None
    if start + n_bytes > len(data):
        raise CloudLayoutError(f"PointCloud2 data of {n_bytes} bytes runs past the message's "
                               f"{len(data)} bytes")
    n = width * height
    dtype = dtype_from_fields(fields, max(point_step, 1), big_endian=big_endian)
    if n == 0:
        return CloudView(stamp_ns, frame_id, np.zeros(0, dtype=dtype))
    if point_step <= 0:
        raise CloudLayoutError(f"point_step is {point_step}")
    raw = np.frombuffer(data, dtype=np.uint8, count=n_bytes, offset=start)
    if height > 1 and row_step != width * point_step:
        rows = raw[: height * row_step].reshape(height, row_step)
        raw = np.ascontiguousarray(rows[:, : width * point_step]).reshape(-1)
    return CloudView(stamp_ns, frame_id, structured_view(raw, dtype, n))


# ---------------------------------------------------------------------------- cloud info
def cloud_info_to_msgs(ci: CloudInfo, *, serialized: bool = False
                       ) -> tuple[PointCloud2 | bytes, DiagnosticArray]:
    """The two messages of a cloud info (same header); see core.cloud_info. ``serialized``: the
    cloud as its CDR bytes (for ``Publisher.publish``; the same message)."""
    if ci.points.dtype != CLOUD_INFO_DTYPE:
        raise CloudLayoutError(f"cloud info points must have CLOUD_INFO_DTYPE, not {ci.points.dtype}")
    to_cloud = array_to_pointcloud2_cdr if serialized else array_to_pointcloud2
    cloud = to_cloud(ci.points, ci.stamp_ns, ci.frame_id)
    meta = DiagnosticArray()
    meta.header = make_header(ci.stamp_ns, ci.frame_id)
    meta.status = [DiagnosticStatus(
        level=DiagnosticStatus.OK, name=META_STATUS_NAME, hardware_id=ci.frame_id,
        message=ci.meta.deskew,
        values=[KeyValue(key=k, value=v) for k, v in ci.meta.to_key_values()])]
    return cloud, meta


def msgs_to_cloud_info(cloud: PointCloud2 | bytes, meta: DiagnosticArray) -> CloudInfo:
    """The cloud info of its two messages; the cloud as a message or as its serialized bytes
    (read as a view, :func:`pointcloud2_from_cdr`). Raises CloudLayoutError for a cloud that
    is not a readable cloud info."""
    if isinstance(cloud, bytes | bytearray | memoryview):
        stamp_ns, frame_id, pts = pointcloud2_from_cdr(cloud)
    else:
        stamp_ns, frame_id, pts = (stamp_to_ns(cloud.header.stamp), cloud.header.frame_id,
                                   pointcloud2_to_array(cloud))
    if pts.dtype.names != CLOUD_INFO_DTYPE.names:
        raise CloudLayoutError(f"not a cloud info: fields {pts.dtype.names}")
    status = next((s for s in meta.status if s.name == META_STATUS_NAME), None)
    scan_meta = ScanMeta() if status is None else ScanMeta.from_key_values(
        (kv.key, kv.value) for kv in status.values)
    return CloudInfo(stamp_ns=stamp_ns, points=pts, meta=scan_meta, frame_id=frame_id)


# ---------------------------------------------------------------------------- poses
def pose_to_msg(t: np.ndarray) -> Pose:
    q = rot_to_quat(t[:3, :3])
    p = Pose()
    p.position.x, p.position.y, p.position.z = (float(v) for v in t[:3, 3])
    p.orientation.x, p.orientation.y, p.orientation.z, p.orientation.w = (float(v) for v in q)
    return p


def msg_to_pose(p: Pose) -> np.ndarray:
    q = p.orientation
    return make_pose(quat_to_rot(np.array([q.x, q.y, q.z, q.w])),
                     np.array([p.position.x, p.position.y, p.position.z]))


def odometry_msg(stamp_ns: int, frame_id: str, child_frame_id: str, pose: np.ndarray,
                 twist: Sequence[float] | None = None,
                 pose_covariance: np.ndarray | None = None) -> Odometry:
    """Odometry of ``child_frame_id`` in ``frame_id``; ``twist`` is (vx, vy, vz, wx, wy, wz)
    in the child frame, as ROS defines it."""
    msg = Odometry()
    msg.header = make_header(stamp_ns, frame_id)
    msg.child_frame_id = child_frame_id
    msg.pose.pose = pose_to_msg(pose)
    if pose_covariance is not None:
        msg.pose.covariance = [float(v) for v in np.asarray(pose_covariance).reshape(36)]
    if twist is not None:
        v = [float(x) for x in twist]
        msg.twist.twist.linear.x, msg.twist.twist.linear.y, msg.twist.twist.linear.z = v[:3]
        msg.twist.twist.angular.x, msg.twist.twist.angular.y, msg.twist.twist.angular.z = v[3:]
    return msg


def odometry_to_pose(msg: Odometry) -> tuple[float, np.ndarray]:
    return stamp_to_sec(msg.header.stamp), msg_to_pose(msg.pose.pose)


def pose_covariance_msg(stamp_ns: int, frame_id: str, pose: np.ndarray,
                        covariance_ros: np.ndarray) -> PoseWithCovarianceStamped:
    """``covariance_ros`` is 6x6 in ROS order (x, y, z, roll, pitch, yaw)."""
    msg = PoseWithCovarianceStamped()
    msg.header = make_header(stamp_ns, frame_id)
    msg.pose.pose = pose_to_msg(pose)
    msg.pose.covariance = [float(v) for v in np.asarray(covariance_ros, dtype=float).reshape(36)]
    return msg


def gate_horizon_msg(last_open_ns: int, horizon_ns: int) -> TimeReference:
    """The mapping gate's announcement (topics.MAPPING_GATE_HORIZON): header.stamp = the scan
    that last opened the gate, time_ref = the stamp before which it will skip (0 = none)."""
    msg = TimeReference()
    msg.header.stamp = ns_to_stamp(last_open_ns)
    msg.time_ref = ns_to_stamp(max(0, horizon_ns))
    msg.source = "mapping_gate"
    return msg


def gate_horizon_from_msg(msg: TimeReference) -> tuple[int, int]:
    return stamp_to_ns(msg.header.stamp), stamp_to_ns(msg.time_ref)


def path_msg(stamp_ns: int, frame_id: str, stamps_ns: Sequence[int], poses: np.ndarray) -> Path:
    msg = Path()
    msg.header = make_header(stamp_ns, frame_id)
    out = []
    for s, t in zip(stamps_ns, poses, strict=True):
        ps = PoseStamped()
        ps.header = make_header(s, frame_id)
        ps.pose = pose_to_msg(t)
        out.append(ps)
    msg.poses = out
    return msg


def msg_to_pose_covariance(msg: PoseWithCovarianceStamped) -> tuple[int, np.ndarray, np.ndarray]:
    """``(stamp_ns, pose 4x4, covariance 6x6)``; the covariance in ROS order (x, y, z, roll,
    pitch, yaw), as the message carries it."""
    cov = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
    return stamp_to_ns(msg.header.stamp), msg_to_pose(msg.pose.pose), cov


# ---------------------------------------------------------------------------- diagnostics
def diagnostic_array_msg(stamp_ns: int, name: str, message: str,
                         values: Sequence[tuple[str, str]], *, level: int = DiagnosticStatus.OK,
                         frame_id: str = "") -> DiagnosticArray:
    """One DiagnosticStatus named ``name`` with ``values`` as key/value pairs."""
    msg = DiagnosticArray()
    msg.header = make_header(stamp_ns, frame_id)
    msg.status = [DiagnosticStatus(level=level, name=name, message=message,
                                   values=[KeyValue(key=str(k), value=str(v)) for k, v in values])]
    return msg


def diagnostic_values(msg: DiagnosticArray, name: str | None = None) -> dict[str, str]:
    """Key/values of the first status (named ``name`` when given); empty when absent."""
    status = next((s for s in msg.status if name is None or s.name == name), None)
    return {} if status is None else {kv.key: kv.value for kv in status.values}


_CYCLE_SIGNALS = "cycle_signals"


def cycle_signals_msg(stamp_ns: int, signals: CycleSignals) -> DiagnosticArray:
    """A mapping cycle's :class:`CycleSignals` as key/values (``ros2 topic echo`` shows them)."""
    return diagnostic_array_msg(stamp_ns, _CYCLE_SIGNALS, "", [
        ("dt", repr(float(signals.dt))), ("translation", repr(float(signals.translation))),
        ("rotation", repr(float(signals.rotation))), ("predicted", str(int(signals.predicted))),
        ("matched", str(int(signals.matched))), ("degenerate", str(int(signals.degenerate)))])


def msg_to_cycle_signals(msg: DiagnosticArray) -> CycleSignals:
    """The inverse of :func:`cycle_signals_msg`; raises ValueError on a malformed message."""
    # imported here: core.interval_policy imports scipy.special (~0.5 s of CPU at start), which
    # no node but the interval policy's needs
    from .core.interval_policy import CycleSignals

    kv = diagnostic_values(msg, _CYCLE_SIGNALS)
    try:
        return CycleSignals(stamp_to_ns(msg.header.stamp) * 1e-9, float(kv["dt"]),
                            float(kv["translation"]), float(kv["rotation"]),
                            predicted=kv["predicted"] == "1", matched=kv["matched"] == "1",
                            degenerate=kv["degenerate"] == "1")
    except KeyError as exc:
        raise ValueError(f"cycle signals without {exc}") from None
