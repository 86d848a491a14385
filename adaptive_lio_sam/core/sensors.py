"""Sensor samples as the core sees them (no ROS types)."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["ImuSample", "GpsFix", "imu_samples_to_arrays"]


@dataclass
class ImuSample:
    """One IMU message. ``quat`` is (x, y, z, w) or None when the IMU reports no orientation
    (ROS convention: ``orientation_covariance[0] == -1``, or an all-zero quaternion)."""

    t: float
    acc: np.ndarray
    gyr: np.ndarray
    quat: np.ndarray | None = None


@dataclass
class GpsFix:
    """One ``sensor_msgs/NavSatFix``: degrees, metres, ENU covariance in m^2 (3x3)."""

    t: float
    latitude: float
    longitude: float
    altitude: float
    covariance: np.ndarray
    status: int = 0  # NavSatStatus: -1 no fix, 0 fix, 1 SBAS, 2 GBAS

    @property
    def has_fix(self) -> bool:
        return self.status >= 0 and bool(np.isfinite([self.latitude, self.longitude]).all())


def imu_samples_to_arrays(samples: list[ImuSample]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Times (N,), accelerations (N, 3), angular velocities (N, 3)."""
    if not samples:
        return np.zeros(0), np.zeros((0, 3)), np.zeros((0, 3))
    t = np.fromiter((s.t for s in samples), dtype=float, count=len(samples))
    acc = np.stack([s.acc for s in samples])
    gyr = np.stack([s.gyr for s in samples])
    return t, acc, gyr
