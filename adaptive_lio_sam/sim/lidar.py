"""A Velodyne VLP-16 raycast in a :class:`~adaptive_lio_sam.sim.world.World` from a moving pose.

Geometry and timing of the VLP-16 (its manual): 16 lasers at -15..+15 deg every 2 deg, fired
one after the other 2.304 us apart in the interleaved order -15, +1, -13, +3, ... +15 deg (laser
ids 0..15); the head spins clockwise seen from above (the azimuth ``atan2(y, x)`` decreases).
Here a sweep has 1800 firing columns of 1/(rate*1800) s each (0.2 deg at 10 Hz; the real
sensor's 55.296 us cycle gives 1808). The sweep starts and ends facing backwards (-x) so the
front is seen in the middle of the sweep.

Every ray is cast from the sensor pose at its own firing time, so the cloud carries the real
motion distortion. Points are reported like the velodyne_pointcloud driver's: in the sensor
frame at the firing time, in firing order, without no-return points (``is_dense``), with
``time`` in seconds since the sweep start (the header stamp).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ..core.cloud_layout import VELODYNE_DTYPE
from .trajectory import Trajectory
from .world import World

__all__ = ["VLP16", "LidarSimulator"]

_FIRING_INTERVAL = 2.304e-6  # s between two lasers of one column


@dataclass(frozen=True)
class VLP16:
    rate: float = 10.0          # Hz
    columns: int = 1800
    start_azimuth: float = math.pi  # rad, atan2(y, x) of the first column (facing -x)

    @property
    def elevations_deg(self) -> np.ndarray:
        """Elevation of laser ids 0..15 (firing order)."""
        ids = np.arange(16)
        return np.where(ids % 2 == 1, ids, ids - 15).astype(float)

    @property
    def rings(self) -> np.ndarray:
        """Ring of laser ids 0..15: the velodyne driver numbers rings by elevation from the bottom."""
        return ((self.elevations_deg + 15.0) / 2.0).astype(np.uint16)

    @property
    def sweep_duration(self) -> float:
        return 1.0 / self.rate

    def firing_table(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Per ray in firing order (column-major): ``time`` since the sweep start (float32, as
        stored in the cloud), ``ring`` (uint16) and the unit direction in the sensor frame."""
        col_dt = self.sweep_duration / self.columns
        t = (np.arange(self.columns)[:, None] * col_dt + np.arange(16)[None] * _FIRING_INTERVAL).ravel()
        time32 = t.astype(np.float32)
        # the direction follows the spin at the stored time, so time and direction agree exactly
        az = self.start_azimuth - 2.0 * math.pi * self.rate * time32.astype(np.float64)
        el = np.radians(np.tile(self.elevations_deg, self.columns))
        d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], -1)
        return time32, np.tile(self.rings, self.columns), d


class LidarSimulator:
    """Sweeps of a VLP-16 moving along ``trajectory`` in ``world``."""

    def __init__(self, world: World, trajectory: Trajectory, *, rate: float = 10.0,
                 range_noise: float = 0.015, min_range: float = 0.9, max_range: float = 100.0,
                 dropout: float = 0.01, laser_gain: np.ndarray | None = None) -> None:
        self.world = world
        self.trajectory = trajectory
        self.model = VLP16(rate=rate)
        self.range_noise = range_noise
        self.min_range = min_range
        self.max_range = max_range
        self.dropout = dropout
        self.time32, self.ring, self.direction = self.model.firing_table()
        self._time64 = self.time32.astype(np.float64)
        # lasers differ slightly in their intensity calibration
        gain = np.ones(16) if laser_gain is None else np.asarray(laser_gain, dtype=float)
        self._gain = np.tile(gain, self.model.columns)

    def sweep(self, start_rel: float, rng: np.random.Generator) -> np.ndarray:
        """The cloud (``VELODYNE_DTYPE``) of the sweep starting ``start_rel`` s after the
        trajectory's start."""
        state = self.trajectory.state_rel(start_rel + self._time64, derivatives=0)
        rot, origin = state["rotation"], state["position"]
        dirs = np.einsum("nij,nj->ni", rot, self.direction)
        hit = self.world.cast(origin, dirs)
        true_range = hit["range"]
        n = true_range.shape[0]
        measured = true_range + self.range_noise * rng.standard_normal(n)
        cos_inc = hit["cos_incidence"]
        # lost returns: random, grazing incidence, foliage, and weak far echoes of dark surfaces
        grazing = np.clip((0.08 - cos_inc) / 0.08, 0.0, 1.0) * 0.7
        far = np.clip((true_range / self.max_range) ** 4 * (1.0 - hit["reflectivity"]), 0.0, 0.6)
        keep_p = (1.0 - self.dropout) * (1.0 - hit["porosity"]) * (1.0 - grazing) * (1.0 - np.nan_to_num(far))
        valid = (np.isfinite(true_range) & (true_range <= self.max_range)
                 & (measured >= self.min_range) & (rng.random(n) < keep_p))
        # calibrated intensity ~ 100 x reflectivity for diffuse targets, partly Lambertian
        intensity = (100.0 * hit["reflectivity"] * (0.35 + 0.65 * cos_inc) * self._gain
                     * (1.0 + 0.05 * rng.standard_normal(n)) + rng.normal(0.0, 1.0, n))
        intensity = np.clip(np.round(intensity), 0.0, 255.0)

        idx = np.flatnonzero(valid)
        out = np.zeros(idx.size, dtype=VELODYNE_DTYPE)
        xyz = self.direction[idx] * measured[idx, None]
        out["x"], out["y"], out["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        out["intensity"] = intensity[idx]
        out["ring"] = self.ring[idx]
        out["time"] = self.time32[idx]
        return out
