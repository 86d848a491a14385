"""LIO-SAM's transform fusion (its imuPreintegration.cpp's TransformFusion class): the IMU-rate
odometry of :mod:`adaptive_lio_sam.core.imu_preintegration` re-anchored on the latest mapping
odometry, for a smooth IMU-rate pose that includes loop closures; and the thinning of the IMU
odometry published for image projection.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np

from .geometry import make_pose, pose_inverse, rot_slerp

if TYPE_CHECKING:
    from .imu_preintegration import ImuOdometry

__all__ = ["TransformFusion", "OdometryThinning"]


class TransformFusion:
    """LIO-SAM's transform fusion: the latest mapping odometry composed with the IMU odometry's
    increment since its time, giving a smooth, IMU-rate pose that includes loop closures.

    The increment is taken between the IMU odometry interpolated at the mapping odometry's time
    and the newest IMU odometry. :meth:`rebase` replaces the IMU odometry history after a
    correction, so that the increment does not contain the correction's jump.
    """

    def __init__(self, history: float = 5.0) -> None:
        self.history = float(history)
        self._times: deque[float] = deque()
        self._poses: deque[np.ndarray] = deque()
        self._lidar_t: float | None = None
        self._lidar_pose: np.ndarray | None = None
        # mapping pose @ inv(IMU odometry at its time): fixed until either side changes
        self._offset: np.ndarray | None = None

    def set_lidar_odometry(self, t: float, pose: np.ndarray) -> None:
        """The latest mapping odometry ``T_odom_lidar`` at ``t`` (with loop closures)."""
        self._lidar_t = float(t)
        self._lidar_pose = np.asarray(pose, dtype=float)
        self._offset = None

    def rebase(self, odometry: Sequence[ImuOdometry]) -> None:
        """Replace the history from ``odometry[0].t`` on by the re-propagated IMU odometry."""
        if not odometry:
            return
        self._offset = None
        t0 = odometry[0].t
        while self._times and self._times[-1] >= t0:
            self._times.pop()
            self._poses.pop()
        for o in odometry:
            self._times.append(o.t)
            self._poses.append(o.pose)

    def add(self, odom: ImuOdometry) -> np.ndarray | None:
        """Record one IMU odometry and return the fused pose at its time (None until a mapping
        odometry arrived)."""
        if self._times and odom.t <= self._times[-1]:
            return None
        self._times.append(odom.t)
        self._poses.append(odom.pose)
        # keep one pose at or before the mapping odometry's time, and at most `history` seconds
        lidar_t = -math.inf if self._lidar_t is None else self._lidar_t
        oldest = odom.t - self.history
        while len(self._times) > 2 and (self._times[1] <= lidar_t or self._times[0] < oldest):
            self._times.popleft()
            self._poses.popleft()
        if self._lidar_pose is None:
            return None
        if self._times[-1] <= self._lidar_t:
            # the IMU odometry has not reached the mapping odometry's time yet
            return self._lidar_pose @ pose_inverse(self._poses[-1]) @ odom.pose
        if self._offset is None:
            self._offset = self._lidar_pose @ pose_inverse(self._pose_at(self._lidar_t))
        return self._offset @ odom.pose

    def _pose_at(self, t: float) -> np.ndarray:
        times = self._times
        if t <= times[0]:
            return self._poses[0]
        if t >= times[-1]:
            return self._poses[-1]
        # the pose of interest is near the old end: search from there
        i = 1
        while times[i] < t:
            i += 1
        t0, t1 = times[i - 1], times[i]
        p0, p1 = self._poses[i - 1], self._poses[i]
        s = (t - t0) / (t1 - t0)
        return make_pose(rot_slerp(p0[:3, :3], p1[:3, :3], s), (1 - s) * p0[:3, 3] + s * p1[:3, 3])


class OdometryThinning:
    """Which IMU-rate odometries go out on ``odometry/imu_incremental`` at ``rate`` Hz (0: all):
    the first of each ``1 / rate`` s bin of absolute stamp time. The bins do not depend on the
    sample the integration (re)started at, so the published stamps are the same in the node
    graph and the offline pipeline even when a correction reaches the node a message later
    than the lossless player's order (a phase counted from the first odometry made the whole
    run's odometry stamps depend on that race)."""

    def __init__(self, rate: float) -> None:
        self.period_ns = round(1e9 / rate) if rate > 0 else 0
        self._bin: int | None = None

    def keep(self, stamp_ns: int) -> bool:
        if not self.period_ns:
            return True
        b = int(stamp_ns) // self.period_ns
        if b == self._bin:
            return False
        self._bin = b
        return True
