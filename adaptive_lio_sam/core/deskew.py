"""Motion of the lidar during one sweep, and per-point deskew (LIO-SAM's ``imageProjection``
``imuDeskewInfo`` / ``odomDeskewInfo`` / ``deskewPoint``).

Every point of a sweep is measured from a different pose. Deskew moves each point into the
lidar frame at the scan's reference time, the header stamp, which is ``t = 0`` of the per-point
times (drivers that stamp the end of the sweep write negative times; both signs work):

    p_ref = R(t) @ p + d(t)

``R(t)`` is the rotation of the lidar at time ``t`` relative to the reference time, integrated
on SO(3) from the gyroscope (already in the lidar frame, see :mod:`.imu_frame`); ``d(t)`` is the
translation, linear in time from the IMU-odometry increment over the sweep when that odometry
is available (LIO-SAM computes this increment but leaves it unused), else zero.
A :class:`SweepMotion` holds both at knot times and interpolates between knots (geodesic for the
rotation, linear for the translation); :func:`deskew_points` applies it to all points at once.
"""
from __future__ import annotations

import copy
import math
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from .geometry import make_pose, quat_slerp, quat_to_rot, rot_to_quat, rot_to_rpy, so3_exp, so3_log
from .sensors import ImuSample

__all__ = [
    "SweepMotion",
    "ImuBuffer",
    "PoseBuffer",
    "DeskewInfo",
    "integrate_gyro",
    "deskew_points",
    "deskew_columns",
    "Scratch",
    "imu_attitude_at",
    "compute_deskew_info",
    "DESKEW_NONE",
    "DESKEW_ROTATION",
    "DESKEW_ROTATION_TRANSLATION",
]

DESKEW_NONE = "none"
DESKEW_ROTATION = "imu_rotation"
DESKEW_ROTATION_TRANSLATION = "imu_rotation+odom_translation"

# LIO-SAM's tolerance around the scan start when it picks IMU / odometry messages (0.01 s)
STAMP_TOLERANCE = 0.01
_SERIES_MAX_ANGLE = 0.05


class Scratch:
    """Named per-point buffers reused from scan to scan (one scan at a time): a fresh array of a
    20k-point scan costs as much as its arithmetic, most of it page faults of memory the
    allocator gave back after the previous scan. ``get`` returns the first ``n`` entries of the
    named buffer, grown when a scan is larger; a buffer's content is only valid until the next
    ``get`` of the same name."""

    def __init__(self) -> None:
        self._buffers: dict[str, np.ndarray] = {}

    def get(self, name: str, n: int, dtype: type = np.float64) -> np.ndarray:
        buf = self._buffers.get(name)
        if buf is None or buf.shape[0] < n or buf.dtype != dtype:
            buf = np.empty(n + n // 4, dtype)   # room for slightly larger scans
            self._buffers[name] = buf
        return buf[:n]


def _rotate_by_rotvec(wx: np.ndarray, wy: np.ndarray, wz: np.ndarray, px: np.ndarray,
                      py: np.ndarray, pz: np.ndarray, ws: Scratch | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``exp(w) @ p`` point by point, Rodrigues on coordinate columns (no (N, 3, 3) matrices,
    no generic cross products: this is the per-scan hot path). ``p + a (w x p) + b (w x (w x
    p))``, evaluated in place into the buffers of ``ws`` (names ``rv_*``; the results are
    ``rv_qx``, ``rv_qy``, ``rv_qz``, valid until the next call); the inputs are not changed."""
    ws = ws or Scratch()
    n = wx.shape[0]
    tmp = ws.get("rv_tmp", n)
    theta2 = ws.get("rv_theta2", n)
    np.multiply(wy, wy, out=tmp)
    np.multiply(wx, wx, out=theta2)
    theta2 += tmp
    np.multiply(wz, wz, out=tmp)
    theta2 += tmp
    if theta2.size and theta2.max() < _SERIES_MAX_ANGLE ** 2:
        # sin(t)/t and (1-cos(t))/t^2 to t^4: the next terms are below 1e-12 for t < 0.05 rad,
        # which covers 10 rad/s between two 200 Hz IMU samples; no trigonometry per point
        a = np.divide(theta2, 120.0, out=ws.get("rv_a", n))
        np.subtract(1.0 / 6.0, a, out=a)
        a *= theta2
        np.subtract(1.0, a, out=a)
        b = np.divide(theta2, 720.0, out=ws.get("rv_b", n))
        np.subtract(1.0 / 24.0, b, out=b)
        b *= theta2
        np.subtract(0.5, b, out=b)
    else:
        small = theta2 < 1e-12
        theta = np.sqrt(np.where(small, 1.0, theta2))
        a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
        b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / (theta * theta))
    # c = w x p
    cx = np.multiply(wy, pz, out=ws.get("rv_cx", n))
    np.multiply(wz, py, out=tmp)
    cx -= tmp
    cy = np.multiply(wz, px, out=ws.get("rv_cy", n))
    np.multiply(wx, pz, out=tmp)
    cy -= tmp
    cz = np.multiply(wx, py, out=ws.get("rv_cz", n))
    np.multiply(wy, px, out=tmp)
    cz -= tmp
    d = ws.get("rv_d", n)

    def row(p: np.ndarray, c: np.ndarray, u1: np.ndarray, v1: np.ndarray, u2: np.ndarray,
            v2: np.ndarray, name: str) -> np.ndarray:
        # p + a * c + b * (u1 * v1 - u2 * v2), in that order of operations
        out = np.multiply(a, c, out=ws.get(name, n))
        np.add(p, out, out=out)
        np.multiply(u1, v1, out=d)
        np.multiply(u2, v2, out=tmp)
        np.subtract(d, tmp, out=d)
        np.multiply(d, b, out=d)
        out += d
        return out

    return (row(px, cx, wy, cz, wz, cy, "rv_qx"), row(py, cy, wz, cx, wx, cz, "rv_qy"),
            row(pz, cz, wx, cy, wy, cx, "rv_qz"))


@dataclass
class SweepMotion:
    """Pose of the lidar during a sweep relative to its pose at the reference time.

    ``times`` (K,) are seconds relative to the reference time, increasing, K >= 2;
    ``rotations`` (K, 3, 3) and ``translations`` (K, 3) are the lidar pose at those times in the
    reference frame (so the pose at ``t = 0`` is the identity when 0 lies in the knots' span).
    Between knots the rotation is interpolated along the geodesic (constant rate) and the
    translation linearly; outside the span the end pose is held.
    """

    times: np.ndarray
    rotations: np.ndarray
    translations: np.ndarray = None  # type: ignore[assignment]

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=float)
        self.rotations = np.asarray(self.rotations, dtype=float)
        k = self.times.shape[0]
        if self.translations is None:
            self.translations = np.zeros((k, 3))
        self.translations = np.asarray(self.translations, dtype=float)
        if k < 2 or self.rotations.shape != (k, 3, 3) or self.translations.shape != (k, 3):
            raise ValueError("SweepMotion needs K >= 2 knot times with (K, 3, 3) rotations and "
                             f"(K, 3) translations; got {k} times, rotations {self.rotations.shape}, "
                             f"translations {self.translations.shape}")
        if not np.all(np.diff(self.times) > 0):
            raise ValueError("SweepMotion knot times must be strictly increasing")
        self._segment_dt = np.diff(self.times)

    # Derived from the rotations when first needed (a motion that is only rebased never needs
    # its entries), and shared by :meth:`with_translations`
    @cached_property
    def _segment_rotvec(self) -> np.ndarray:
        """Rotation vector of each segment, reused for every point."""
        return np.ascontiguousarray(
            so3_log(np.swapaxes(self.rotations[:-1], -1, -2) @ self.rotations[1:]))

    @cached_property
    def _rotation_entries(self) -> list[np.ndarray]:
        """The knots' rotation entries as contiguous columns (gathering them per point is
        cheaper than (N, 3, 3) matrices)."""
        return [np.ascontiguousarray(self.rotations[:, i, j]) for i in range(3) for j in range(3)]

    @cached_property
    def _rotvec_columns(self) -> list[np.ndarray]:
        """The segments' rotation vectors, one contiguous column per axis."""
        w = self._segment_rotvec
        return [np.ascontiguousarray(w[:, i]) for i in range(3)]

    def with_translations(self, translations: np.ndarray) -> SweepMotion:
        """The same rotations with other translations (K, 3), without recomputing what
        depends on the rotations."""
        out = copy.copy(self)
        out.translations = np.asarray(translations, dtype=float)
        if out.translations.shape != self.times.shape + (3,):
            raise ValueError(f"SweepMotion translations must be (K, 3), got {out.translations.shape}")
        return out

    @classmethod
    def from_twist(cls, angular_velocity: np.ndarray, linear_velocity: np.ndarray,
                   t_min: float, t_max: float) -> SweepMotion:
        """Constant body rates over ``[t_min, t_max]``: ``R(t) = exp(t * w)``, ``d(t) = t * v``
        (the translation linear in time, as the IMU-odometry model). Two knots represent it
        exactly, because a constant rate is a geodesic."""
        w = np.asarray(angular_velocity, dtype=float)
        v = np.asarray(linear_velocity, dtype=float)
        times = np.array([t_min, t_max], dtype=float)
        return cls(times, so3_exp(times[:, None] * w), times[:, None] * v)

    @property
    def has_translation(self) -> bool:
        return bool(np.any(self.translations != 0.0))

    def _segments(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        times = self.times
        seg = np.searchsorted(times, t, side="right")
        seg -= 1
        np.clip(seg, 0, times.shape[0] - 2, out=seg)
        frac = t - times[:-1].take(seg)
        frac /= self._segment_dt.take(seg)     # times[seg + 1] - times[seg]
        np.clip(frac, 0.0, 1.0, out=frac)
        return seg, frac

    def _segments_into(self, t: np.ndarray, ws: Scratch) -> tuple[np.ndarray, np.ndarray]:
        """:meth:`_segments` with the fraction evaluated into ``ws`` (the same operations)."""
        n = t.shape[0]
        seg = np.searchsorted(self.times, t, side="right")
        seg -= 1
        np.clip(seg, 0, self.times.shape[0] - 2, out=seg)
        frac = np.take(self.times[:-1], seg, out=ws.get("sm_frac", n), mode="clip")
        np.subtract(t, frac, out=frac)
        frac /= np.take(self._segment_dt, seg, out=ws.get("sm_tmp", n), mode="clip")
        np.clip(frac, 0.0, 1.0, out=frac)
        return seg, frac

    def apply(self, xyz: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Points measured at times ``t`` (N,) mapped into the reference frame."""
        xyz = np.asarray(xyz, dtype=float)
        t = np.asarray(t, dtype=float)
        out = np.empty_like(xyz)
        columns = self.apply_columns(xyz[:, 0], xyz[:, 1], xyz[:, 2], t, Scratch())
        for i in range(3):
            out[:, i] = columns[i]
        return out

    def apply_columns(self, px: np.ndarray, py: np.ndarray, pz: np.ndarray, t: np.ndarray,
                      ws: Scratch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """:meth:`apply` on coordinate columns (N,) float64, evaluated in the buffers of ``ws``:
        the results are its ``sm_x``, ``sm_y``, ``sm_z`` (valid until the next call)."""
        n = t.shape[0]
        seg, frac = self._segments_into(t, ws)
        wx, wy, wz = (np.take(c, seg, out=ws.get(name, n), mode="clip")
                      for c, name in zip(self._rotvec_columns, ("sm_wx", "sm_wy", "sm_wz"), strict=True))
        wx *= frac
        wy *= frac
        wz *= frac
        qx, qy, qz = _rotate_by_rotvec(wx, wy, wz, px, py, pz, ws)
        r = self._rotation_entries
        tmp = ws.get("sm_tmp", n)
        translation = self._translation_columns if self.has_translation else None
        out = []
        for i, name in enumerate(("sm_x", "sm_y", "sm_z")):
            o = np.take(r[3 * i], seg, out=ws.get(name, n), mode="clip")
            o *= qx
            np.take(r[3 * i + 1], seg, out=tmp, mode="clip")
            tmp *= qy
            o += tmp
            np.take(r[3 * i + 2], seg, out=tmp, mode="clip")
            tmp *= qz
            o += tmp
            if translation is not None:
                # tr0 + frac * (tr1 - tr0), added to the rotated point
                step, start = translation[i]
                np.take(step, seg, out=tmp, mode="clip")
                tmp *= frac
                tmp += np.take(start, seg, out=ws.get("sm_start", n), mode="clip")
                o += tmp
            out.append(o)
        return out[0], out[1], out[2]

    @property
    def _translation_columns(self) -> list[tuple[np.ndarray, np.ndarray]]:
        """Per axis: the translation step of each segment and its start, contiguous."""
        tr = self.translations
        return [(np.ascontiguousarray(tr[1:, i] - tr[:-1, i]), np.ascontiguousarray(tr[:-1, i]))
                for i in range(3)]

    def pose_at(self, t: float) -> np.ndarray:
        """4x4 pose at one time (reference frame)."""
        seg, frac = self._segments(np.array([t], dtype=float))
        k = int(seg[0])
        if "_segment_rotvec" in self.__dict__:
            rotvec = self._segment_rotvec[k]
        else:   # this segment only (a motion that is only rebased needs no other): the same
            # batched formula on a batch of one, so the same numbers
            rotvec = so3_log(np.swapaxes(self.rotations[k:k + 1], -1, -2) @ self.rotations[k + 1:k + 2])[0]
        r = self.rotations[k] @ so3_exp(frac[0] * rotvec)
        tr0 = self.translations[k]
        return make_pose(r, tr0 + frac[0] * (self.translations[k + 1] - tr0))

    def rebased(self, t_ref: float) -> SweepMotion:
        """The same motion relative to the pose at ``t_ref`` instead."""
        inv = np.linalg.inv(self.pose_at(t_ref))
        rot = inv[:3, :3] @ self.rotations
        trans = self.translations @ inv[:3, :3].T + inv[:3, 3]
        return SweepMotion(self.times - t_ref, rot, trans)


def deskew_points(xyz: np.ndarray, t_rel: np.ndarray, motion: SweepMotion | None) -> np.ndarray:
    """Move points (N, 3) measured at ``t_rel`` (N,) seconds from the reference time into the
    lidar frame at the reference time; ``motion=None`` returns them unchanged (float64)."""
    xyz = np.asarray(xyz, dtype=float)
    if motion is None or xyz.shape[0] == 0:
        return xyz.copy()
    t_rel = np.asarray(t_rel, dtype=float)
    if t_rel.shape != (xyz.shape[0],):
        raise ValueError(f"deskew_points: {xyz.shape[0]} points but {t_rel.shape} times")
    return motion.apply(xyz, t_rel)


def deskew_columns(px: np.ndarray, py: np.ndarray, pz: np.ndarray, t_rel: np.ndarray,
                   motion: SweepMotion | None, ws: Scratch) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`deskew_points` on coordinate columns (N,) float64, in the buffers of ``ws`` (the
    inputs themselves when ``motion`` is None)."""
    if motion is None or px.shape[0] == 0:
        return px, py, pz
    return motion.apply_columns(px, py, pz, t_rel, ws)


def integrate_gyro(t_imu: np.ndarray, gyr: np.ndarray) -> np.ndarray:
    """Orientation at each IMU time relative to the first sample, (K, 3, 3), integrated on SO(3):
    ``R_{k+1} = R_k exp(w_mid dt)`` with the rate averaged over each interval (exact to second
    order for a rate that changes linearly between samples)."""
    t_imu = np.asarray(t_imu, dtype=float)
    gyr = np.asarray(gyr, dtype=float)
    dt = np.diff(t_imu)
    increments = so3_exp(0.5 * (gyr[1:] + gyr[:-1]) * dt[:, None])
    out = np.empty((t_imu.shape[0], 3, 3))
    out[0] = np.eye(3)
    # a running product: K ~ 20-100 IMU samples a sweep, never one per point
    for k in range(increments.shape[0]):
        out[k + 1] = out[k] @ increments[k]
    return out


def imu_attitude_at(t_imu: np.ndarray, quat: np.ndarray, t: float) -> np.ndarray | None:
    """Roll, pitch, yaw of the IMU orientation (lidar frame) slerped to time ``t``; None when
    no sample with an orientation lies within ``STAMP_TOLERANCE`` of the bracket around ``t``."""
    t_imu = np.asarray(t_imu, dtype=float)
    quat = np.asarray(quat, dtype=float)
    valid = np.isfinite(quat).all(axis=1) if quat.size else np.zeros(0, bool)
    if not valid.any():
        return None
    tv, qv = t_imu[valid], quat[valid]
    i = int(np.searchsorted(tv, t, side="right"))
    if 0 < i < tv.shape[0]:
        s = (t - tv[i - 1]) / (tv[i] - tv[i - 1])
        q = quat_slerp(qv[i - 1], qv[i], np.array(s))
    else:
        j = 0 if i == 0 else tv.shape[0] - 1
        if abs(tv[j] - t) > STAMP_TOLERANCE:
            return None
        q = qv[j]
    return rot_to_rpy(quat_to_rot(q))


# --------------------------------------------------------------------------------------------
# Buffers of time-ordered samples (bounded, numpy-backed, no ROS)
# --------------------------------------------------------------------------------------------
class _TimeSeries:
    """Append-only time series in a numpy ring; rejects samples whose time does not increase."""

    def __init__(self, width: int, capacity: int) -> None:
        self._t = np.empty(capacity)
        self._v = np.empty((capacity, width))
        self._start = 0
        self._end = 0
        self.rejected = 0

    def __len__(self) -> int:
        return self._end - self._start

    @property
    def last_time(self) -> float | None:
        return float(self._t[self._end - 1]) if self._end > self._start else None

    @property
    def first_time(self) -> float | None:
        return float(self._t[self._start]) if self._end > self._start else None

    def _append(self, t: float, values: np.ndarray) -> bool:
        if not np.isfinite(t) or (self._end > self._start and t <= self._t[self._end - 1]):
            self.rejected += 1
            return False
        if self._end == self._t.shape[0]:
            n = self._end - self._start
            if n > self._t.shape[0] // 2:
                # keep the newest half: the buffer is bounded even if nobody prunes it
                drop = n - self._t.shape[0] // 2
                self._start += drop
                n -= drop
            self._t[:n] = self._t[self._start:self._end]
            self._v[:n] = self._v[self._start:self._end]
            self._start, self._end = 0, n
        self._t[self._end] = t
        self._v[self._end] = values
        self._end += 1
        return True

    def discard_before(self, t: float) -> None:
        """Drop samples older than ``t`` but keep the last one before it (it brackets ``t``)."""
        i = int(np.searchsorted(self._t[self._start:self._end], t, side="left"))
        self._start += max(i - 1, 0)

    def window(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray]:
        """Samples from the last one at or before ``t0`` to the first one at or after ``t1``."""
        ts = self._t[self._start:self._end]
        i0 = max(int(np.searchsorted(ts, t0, side="right")) - 1, 0)
        i1 = min(int(np.searchsorted(ts, t1, side="left")) + 1, ts.shape[0])
        sl = slice(self._start + i0, self._start + i1)
        return self._t[sl].copy(), self._v[sl].copy()


class ImuBuffer(_TimeSeries):
    """Lidar-frame IMU samples in time order. Stores gyro, acc and the orientation (NaN for a
    6-axis IMU). ``add`` returns False (and counts ``rejected``) when time does not increase."""

    def __init__(self, capacity: int = 8000) -> None:
        super().__init__(10, capacity)

    def add(self, sample: ImuSample) -> bool:
        q = np.full(4, np.nan) if sample.quat is None else np.asarray(sample.quat, dtype=float)
        return self._append(float(sample.t), np.concatenate([sample.gyr, sample.acc, q]))

    def arrays(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Times, gyro (K, 3), quaternions (K, 4, NaN rows without orientation) around [t0, t1]."""
        t, v = self.window(t0, t1)
        return t, v[:, 0:3], v[:, 6:10]

    def median_interval(self, n: int = 50) -> float | None:
        """Median spacing of the newest ``n`` samples (the IMU's own rate), None below 3."""
        k = min(n, len(self))
        if k < 3:
            return None
        return float(np.median(np.diff(self._t[self._end - k:self._end])))

    def mean_acc(self, t0: float, t1: float) -> np.ndarray | None:
        """Mean specific force (3,) of the samples around [t0, t1], None without samples."""
        t, v = self.window(t0, t1)
        return v[:, 3:6].mean(axis=0) if t.shape[0] else None


def gravity_roll_pitch(specific_force: np.ndarray) -> tuple[float, float]:
    """Roll and pitch (LIO-SAM's convention, R = Rz Ry Rx) of a sensor at rest whose
    accelerometer reads ``specific_force`` (the gravity reaction, +g along the world's up axis
    expressed in the sensor frame: g * (-sin p, cos p sin r, cos p cos r))."""
    fx, fy, fz = (float(v) for v in specific_force)
    return math.atan2(fy, fz), math.atan2(-fx, math.hypot(fy, fz))


class PoseBuffer(_TimeSeries):
    """IMU-rate odometry poses (position + quaternion) in time order."""

    def __init__(self, capacity: int = 8000) -> None:
        super().__init__(7, capacity)

    def add(self, t: float, pose: np.ndarray) -> bool:
        pose = np.asarray(pose, dtype=float)
        return self._append(float(t), np.concatenate([pose[:3, 3], rot_to_quat(pose[:3, :3])]))

    def _around(self, t: float) -> tuple[np.ndarray, np.ndarray | None, float] | None:
        """The samples that give the pose at ``t``: the two around it and the fraction between
        them, or one sample (and None) within ``STAMP_TOLERANCE`` at the buffer's ends; None
        when there are none."""
        ts, v = self.window(t, t)
        if ts.shape[0] == 0:
            return None
        if ts.shape[0] >= 2 and ts[0] <= t <= ts[-1]:
            i = min(max(int(np.searchsorted(ts, t, side="right")), 1), ts.shape[0] - 1)
            return v[i - 1], v[i], (t - ts[i - 1]) / (ts[i] - ts[i - 1])
        j = int(np.argmin(np.abs(ts - t)))
        if abs(ts[j] - t) > STAMP_TOLERANCE:
            return None
        return v[j], None, 0.0

    def pose_at(self, t: float) -> np.ndarray | None:
        """Pose interpolated at ``t`` (linear position, slerped rotation); None when no samples
        bracket ``t`` (or none lies within ``STAMP_TOLERANCE`` of it at the buffer's ends)."""
        around = self._around(t)
        if around is None:
            return None
        v0, v1, s = around
        if v1 is None:
            return make_pose(quat_to_rot(v0[3:]), v0[:3])
        pos = v0[:3] + s * (v1[:3] - v0[:3])
        return make_pose(quat_to_rot(quat_slerp(v0[3:], v1[3:], np.array(s))), pos)

    def position_at(self, t: float) -> np.ndarray | None:
        """The position of :meth:`pose_at` alone (the same numbers, without the rotation)."""
        around = self._around(t)
        if around is None:
            return None
        v0, v1, s = around
        return v0[:3].copy() if v1 is None else v0[:3] + s * (v1[:3] - v0[:3])


# --------------------------------------------------------------------------------------------
# What a scan gets from the IMU and the IMU odometry
# --------------------------------------------------------------------------------------------
@dataclass
class DeskewInfo:
    """Outcome of :func:`compute_deskew_info` for one sweep."""

    motion: SweepMotion | None = None
    mode: str = DESKEW_NONE
    # why the sweep is not (fully) deskewed, "" when it is
    reason: str = ""
    imu_rpy: np.ndarray | None = None            # attitude at the reference time (9-axis IMU)
    initial_guess: np.ndarray | None = None       # 4x4 IMU-odometry pose at the reference time
    max_imu_gap: float = 0.0                      # largest IMU interval over the sweep, s


def compute_deskew_info(imu: ImuBuffer, odom: PoseBuffer | None, stamp: float,
                        t_first: float, t_last: float, *, max_imu_gap: float) -> DeskewInfo:
    """Rotation (and translation) of the lidar over the sweep ``[stamp + t_first, stamp + t_last]``.

    Needs IMU samples at or before the sweep start and at or after its end, no two of them
    more than ``max_imu_gap`` apart; otherwise returns ``mode == "none"`` with the reason.
    The reference time is ``stamp`` (``t = 0``), wherever it lies in the sweep.
    """
    a = stamp + min(t_first, 0.0)
    b = stamp + max(t_last, 0.0)
    info = DeskewInfo()
    t_imu, gyr, quat = imu.arrays(a, b)
    info.imu_rpy = imu_attitude_at(t_imu, quat, stamp) if t_imu.shape[0] else None
    if odom is not None and len(odom):
        info.initial_guess = odom.pose_at(stamp)

    if t_imu.shape[0] < 2 or t_imu[0] > a or t_imu[-1] < b:
        first = f"{t_imu[0] - a:+.3f}" if t_imu.shape[0] else "n/a"
        last = f"{t_imu[-1] - b:+.3f}" if t_imu.shape[0] else "n/a"
        info.reason = (f"IMU does not cover the sweep (first sample {first} s from its start, "
                       f"last {last} s from its end)")
        return info
    gaps = np.diff(t_imu)
    info.max_imu_gap = float(gaps.max())
    if info.max_imu_gap > max_imu_gap:
        info.reason = (f"IMU gap of {info.max_imu_gap:.3f} s inside the sweep (more than "
                       f"{max_imu_gap:.3f} s)")
        return info

    rot = integrate_gyro(t_imu, gyr)
    motion = SweepMotion(t_imu - stamp, rot).rebased(0.0)
    info.mode = DESKEW_ROTATION
    if odom is not None and len(odom):
        start, end = odom.position_at(a), odom.position_at(b)
        if start is not None and end is not None and info.initial_guess is not None and b > a:
            # velocity over the sweep in the reference frame; translation linear in time
            velocity = info.initial_guess[:3, :3].T @ (end - start) / (b - a)
            motion = motion.with_translations(motion.translations + motion.times[:, None] * velocity)
            info.mode = DESKEW_ROTATION_TRANSLATION
    info.motion = motion
    return info
