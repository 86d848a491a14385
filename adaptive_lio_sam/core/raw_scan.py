"""A raw lidar cloud as read from the sensor, without ROS: which fields carry the ring, the
per-point time and the intensity (:func:`detect_fields`: Velodyne ``ring``/``time``, Ouster
``t`` in ns, Hesai/Robosense/Livox ``timestamp``, Livox ``line``...), the per-point times
relative to the header stamp whatever their unit (:func:`relative_point_times`), and the
:class:`RawScan` that image projection completes and projects (:mod:`.projection`).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = [
    "CloudFormatError",
    "PointFields",
    "RawScan",
    "detect_fields",
    "relative_point_times",
    "scan_from_points",
    "MAX_SWEEP",
]

# Field names by lidar driver, in order of preference
_RING_FIELDS = ("ring", "line", "laser_id", "channel")
_TIME_FIELDS = ("time", "t", "timestamp", "offset_time", "time_offset", "time_stamp")
_INTENSITY_FIELDS = ("intensity", "reflectivity")

# A sweep lasts well under a second for every spinning or solid-state lidar LIO-SAM supports:
# per-point times spanning more than this are misread, not slow.
MAX_SWEEP = 1.0
# m/s^2: how far the mean specific force over a sweep may be from g for its direction to be

class CloudFormatError(ValueError):
    """The cloud cannot be used; the message says what is wrong and what to do."""


# --------------------------------------------------------------------------------------------
# Fields and raw scans
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PointFields:
    """Which fields of a cloud carry the ring, the per-point time and the intensity."""

    ring: str | None
    time: str | None
    intensity: str | None

    def describe(self) -> str:
        return (f"ring={self.ring or 'none'}, time={self.time or 'none'}, "
                f"intensity={self.intensity or 'none'}")


def detect_fields(dtype: np.dtype) -> PointFields:
    """Recognize the point layout; raises CloudFormatError when x, y or z is missing."""
    names = tuple(dtype.names or ())
    missing = [c for c in ("x", "y", "z") if c not in names]
    if missing:
        raise CloudFormatError(
            f"the cloud has no {'/'.join(missing)} field (fields: {', '.join(names) or 'none'}); "
            "image projection needs x, y, z per point: check pointCloudTopic")

    def first(options: tuple[str, ...]) -> str | None:
        return next((n for n in options if n in names and dtype.fields[n][0].shape == ()), None)

    return PointFields(ring=first(_RING_FIELDS), time=first(_TIME_FIELDS),
                       intensity=first(_INTENSITY_FIELDS))


def relative_point_times(values: np.ndarray, stamp: float) -> tuple[np.ndarray, str]:
    """Per-point times in seconds relative to ``stamp`` (header stamp, s), and how they were
    read. Drivers write seconds or nanoseconds, relative to the stamp or absolute; the first
    reading whose times lie within a plausible sweep around the stamp is taken.

    Raises CloudFormatError when no reading fits (the message gives the observed values).
    """
    v = np.asarray(values)
    integer = v.dtype.kind in "iu"
    x = v.astype(np.float64)
    finite = np.isfinite(x)
    if not finite.all():
        if not finite.any():
            raise CloudFormatError("every per-point time is NaN or inf")
        lo, hi = float(x[finite].min()), float(x[finite].max())
    else:   # the usual cloud: no copy of the finite times
        lo, hi = float(x.min()), float(x.max())
    # integers: Ouster/Livox offsets in ns, or absolute ns; floats: Velodyne's relative s,
    # Hesai/Robosense absolute s, livox_ros_driver2's absolute ns in a double
    readings = ([(1e-9, 0.0, "relative ns"), (1e-9, stamp, "absolute ns"),
                 (1e-6, 0.0, "relative us"), (1.0, stamp, "absolute s")] if integer else
                [(1.0, 0.0, "relative s"), (1.0, stamp, "absolute s"), (1e-9, stamp, "absolute ns")])
    for scale, offset, kind in readings:
        a, b = lo * scale - offset, hi * scale - offset
        if b - a <= MAX_SWEEP and -MAX_SWEEP <= a and b <= MAX_SWEEP:
            if b - a <= 0.0:
                raise CloudFormatError(f"every per-point time is the same ({kind} {a:+.6f} s)")
            x *= scale      # in place on the float64 copy: x * scale - offset
            x -= offset
            return x, kind
    raise CloudFormatError(
        f"per-point times from {lo:.9g} to {hi:.9g} fit no known unit around the stamp "
        f"{stamp:.6f} s (tried s and ns, relative and absolute)")


@dataclass
class RawScan:
    """One cloud as read from the sensor: coordinates (N, 3) float64, intensity (N,), ring
    (N,) int or None, time (N,) s relative to the stamp or None (fallbacks fill them)."""

    stamp_ns: int
    xyz: np.ndarray
    intensity: np.ndarray
    ring: np.ndarray | None = None
    time: np.ndarray | None = None
    frame_id: str = ""
    time_kind: str = ""
    # one line per fallback or oddity of this scan; the node logs each kind once
    notes: list[str] = field(default_factory=list)
    n_raw: int = 0
    n_nonfinite: int = 0

    @property
    def stamp(self) -> float:
        return self.stamp_ns * 1e-9

    @property
    def time_span(self) -> tuple[float, float]:
        if self.time is None or self.time.shape[0] == 0:
            return 0.0, 0.0
        return float(self.time.min()), float(self.time.max())


def scan_from_points(points: np.ndarray, stamp_ns: int, frame_id: str = "",
                     fields: PointFields | None = None) -> RawScan:
    """Read a structured point array (a PointCloud2's view) into a :class:`RawScan`.
    Raises CloudFormatError for clouds without x/y/z; an unusable time field is noted and left
    for the azimuth fallback."""
    fields = fields or detect_fields(points.dtype)
    n = points.shape[0]
    xyz = np.empty((n, 3))
    xyz[:, 0], xyz[:, 1], xyz[:, 2] = points["x"], points["y"], points["z"]
    intensity = (points[fields.intensity].astype(np.float32) if fields.intensity
                 else np.zeros(n, np.float32))
    scan = RawScan(stamp_ns=int(stamp_ns), xyz=xyz, intensity=intensity, frame_id=frame_id, n_raw=n)
    if fields.ring is not None:
        scan.ring = points[fields.ring].astype(np.int64)
    else:
        scan.notes.append("the cloud has no ring field: rings are estimated from elevation angles "
                          "(1D clustering into N_SCAN rows); rows may mix beams at short range")
    if fields.time is not None and n:
        try:
            scan.time, kind = relative_point_times(points[fields.time], scan.stamp)
            scan.time_kind = f"{fields.time} ({kind})"
        except CloudFormatError as exc:
            scan.notes.append(f"the time field {fields.time!r} is unusable ({exc}): point times are "
                              "estimated from azimuth instead, assuming a uniform spin")
    elif fields.time is None:
        scan.notes.append("the cloud has no per-point time field: times are estimated from azimuth "
                          "assuming a uniform spin over the sweep; deskew is approximate")
    return scan
