"""Image projection: from a raw lidar cloud to a deskewed, range-image-ordered cloud info
(LIO-SAM's ``imageProjection``), without ROS.

Steps, per scan:

1. :func:`~.raw_scan.detect_fields` recognizes the lidar's point layout and
   :func:`~.raw_scan.scan_from_points` reads it into a :class:`~.raw_scan.RawScan` with
   per-point times relative to the header stamp.
2. :meth:`ImageProjector.complete` fills what the cloud lacks (:mod:`.scan_geometry`): rings
   from elevation angles and times from azimuth and the spin direction over the sweep length
   (the spacing of every cloud's stamp); non-finite points are removed and counted.
3. :meth:`ImageProjector.project` builds the ``N_SCAN x Horizon_SCAN`` range image as LIO-SAM
   does (range limits, ``downsampleRate``, column from azimuth or sequential for Livox, first
   point wins per cell) and deskews the kept points with a :class:`~.deskew.SweepMotion`.
4. :class:`ImageProjectionPipeline` buffers scans until the IMU covers their sweep (a wait
   derived from the streams, see :meth:`ImageProjectionPipeline.poll`), computes the motion
   and the per-scan meta (IMU attitude, initial guess) and returns one :class:`ScanOutcome`
   per scan: published (deskewed or flagged as not) or dropped, with the reason. The ROS node
   only converts messages and publishes these outcomes.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from .cloud_info import CLOUD_INFO_DTYPE, CloudInfo, ScanMeta
from .deskew import (
    DESKEW_NONE,
    ImuBuffer,
    PoseBuffer,
    Scratch,
    SweepMotion,
    compute_deskew_info,
    deskew_columns,
    gravity_roll_pitch,
)
from .geometry import rot_to_rpy
from .imu_frame import ImuExtrinsics, get_imu_extrinsics, imu_to_lidar
from .raw_scan import (
    CloudFormatError,
    PointFields,
    RawScan,
    detect_fields,
    relative_point_times,
    scan_from_points,
)
from .scan_geometry import (
    DEFAULT_SWEEP,
    ElevationRings,
    StampPeriod,
    azimuth_columns,
    azimuth_columns_xy,
    point_ranges,
    sequential_columns,
    times_from_azimuth,
)
from .sensors import ImuSample

__all__ = [
    "CloudFormatError",
    "PointFields",
    "RawScan",
    "ProjectionStats",
    "ElevationRings",
    "ImageProjector",
    "ImageProjectionPipeline",
    "ScanOutcome",
    "detect_fields",
    "relative_point_times",
    "scan_from_points",
    "times_from_azimuth",
    "azimuth_columns",
    "sequential_columns",
    "get_image_projector",
    "get_image_projection_pipeline",
    "OUTCOME_DESKEWED",
    "OUTCOME_NOT_DESKEWED",
    "OUTCOME_DROPPED",
]

OUTCOME_DESKEWED = "deskewed"
OUTCOME_NOT_DESKEWED = "not_deskewed"
OUTCOME_DROPPED = "dropped"

# m/s^2: how far the mean specific force over a sweep may be from g for its direction to be
# taken as gravity's (a 6-axis IMU's attitude); 0.3 m/s^2 of acceleration tilts it by ~2 deg
GRAVITY_ATTITUDE_TOLERANCE = 0.3


# --------------------------------------------------------------------------------------------
# Range image
# --------------------------------------------------------------------------------------------
def _first_per_cell(cells: np.ndarray, n_cells: int) -> np.ndarray:
    """Index of the first point (input order) in each occupied cell, in cell order (ring-major):
    LIO-SAM's "first point wins", without sorting."""
    n = cells.shape[0]
    order = np.arange(n, dtype=np.int64)
    owner = np.full(n_cells, n, np.int64)
    # one point per cell is the usual case: then any scatter is the answer, and a point that
    # does not find itself in its cell shows a shared one (the minimum then decides)
    owner[cells] = order
    if not np.array_equal(owner.take(cells), order):
        owner.fill(n)
        np.minimum.at(owner, cells, order)
    return owner[owner < n]


@dataclass
class ProjectionStats:
    """Where the points of one scan went."""

    n_raw: int = 0
    n_nonfinite: int = 0
    n_out_of_range: int = 0
    n_bad_ring: int = 0          # ring < 0 or >= N_SCAN
    max_ring: int = -1           # the largest ring of the in-range points
    n_downsampled: int = 0       # ring not a multiple of downsampleRate
    n_bad_column: int = 0        # column outside the image (Livox rings with too many points)
    n_duplicate_cell: int = 0    # a cell already had a point (first one wins)
    n_points: int = 0
    ring_source: str = "field"
    time_source: str = "field"

    def as_dict(self) -> dict:
        return dict(self.__dict__)


class ImageProjector:
    """Range-image projection with LIO-SAM's rules (see the module docstring)."""

    def __init__(self, n_scan: int, horizon_scan: int, *, downsample_rate: int = 1,
                 min_range: float = 1.0, max_range: float = 1000.0, sensor: str = "velodyne") -> None:
        if n_scan < 1 or horizon_scan < 1 or downsample_rate < 1:
            raise ValueError("N_SCAN, Horizon_SCAN and downsampleRate must be >= 1")
        if sensor not in ("velodyne", "ouster", "livox"):
            raise ValueError(f"sensor = {sensor!r}: must be velodyne, ouster or livox")
        self.n_scan = n_scan
        self.horizon_scan = horizon_scan
        self.downsample_rate = downsample_rate
        self.min_range = min_range
        self.max_range = max_range
        self.sensor = sensor
        self.ring_model = ElevationRings(n_scan, horizon_scan)
        self._scratch = Scratch()     # per-point buffers of :meth:`project`, reused per scan

    def complete(self, scan: RawScan, scan_period: float = 0.1) -> RawScan:
        """Remove non-finite points (counted in ``n_nonfinite``) and fill a missing ring or time
        from the geometry. Returns the same scan object, updated."""
        # column by column: the same mask as isfinite(xyz).all(axis=1), without its slow
        # boolean reduction over rows of three
        finite = np.isfinite(scan.xyz[:, 0])
        finite &= np.isfinite(scan.xyz[:, 1])
        finite &= np.isfinite(scan.xyz[:, 2])
        if scan.time is not None:
            finite &= np.isfinite(scan.time)
        if not finite.all():
            scan.n_nonfinite += int((~finite).sum())
            scan.xyz = scan.xyz[finite]
            scan.intensity = scan.intensity[finite]
            scan.ring = None if scan.ring is None else scan.ring[finite]
            scan.time = None if scan.time is None else scan.time[finite]
        if scan.time is None:
            scan.time, clockwise = times_from_azimuth(scan.xyz, scan_period)
            scan.time_kind = f"azimuth ({'clockwise' if clockwise else 'counter-clockwise'} spin, " \
                             f"{scan_period:.3f} s sweep)"
            # the note (logged once) says what was assumed
            scan.notes = [f"{n} [first scan: {scan.time_kind}]" if "from azimuth" in n else n
                          for n in scan.notes]
        return scan

    def project(self, scan: RawScan, motion: SweepMotion | None = None) -> tuple[np.ndarray, ProjectionStats]:
        """Points of the range image as a CLOUD_INFO_DTYPE array ordered by ring then column
        (deskewed with ``motion`` when given), and the statistics of the scan."""
        stats = ProjectionStats(n_raw=scan.n_raw or scan.xyz.shape[0], n_nonfinite=scan.n_nonfinite)
        if scan.time is None:
            self.complete(scan)
        stats.time_source = scan.time_kind or "field"
        xyz, t = scan.xyz, scan.time
        rng = _ranges(xyz)
        in_range = (rng >= self.min_range) & (rng <= self.max_range)
        idx = np.flatnonzero(in_range)
        stats.n_out_of_range = xyz.shape[0] - idx.shape[0]
        if scan.ring is None:
            ring = np.full(xyz.shape[0], -1, np.int64)
            if idx.shape[0] >= 2 * self.n_scan:
                ring[idx] = self.ring_model.assign(xyz[idx])
            stats.ring_source = f"elevation (vertical offset {self.ring_model.vertical_offset:+.2f} m)"
        else:
            ring = scan.ring
        # each filter below is applied only when it removes a point (the usual scan loses none)
        ring_i = ring.take(idx)
        good_ring = (ring_i >= 0) & (ring_i < self.n_scan)
        stats.n_bad_ring = ring_i.shape[0] - int(np.count_nonzero(good_ring))
        stats.max_ring = int(ring_i.max()) if ring_i.size else -1
        if stats.n_bad_ring:
            idx, ring_i = idx[good_ring], ring_i[good_ring]
        if self.downsample_rate > 1:
            kept = ring_i % self.downsample_rate == 0
            stats.n_downsampled = ring_i.shape[0] - int(np.count_nonzero(kept))
            idx, ring_i = idx[kept], ring_i[kept]
        if self.sensor == "livox":
            col = sequential_columns(ring_i)
        else:
            col = azimuth_columns_xy(xyz[:, 0].take(idx), xyz[:, 1].take(idx), self.horizon_scan)
        good_col = (col >= 0) & (col < self.horizon_scan)
        stats.n_bad_column = col.shape[0] - int(np.count_nonzero(good_col))
        if stats.n_bad_column:
            idx, ring_i, col = idx[good_col], ring_i[good_col], col[good_col]
        cells = ring_i * self.horizon_scan
        cells += col
        first = _first_per_cell(cells, self.n_scan * self.horizon_scan)
        stats.n_duplicate_cell = idx.shape[0] - first.shape[0]
        idx, ring_i, col = idx.take(first), ring_i.take(first), col.take(first)
        n = idx.shape[0]

        # every byte of a point is written below: the fields, and label + padding as one word
        out = np.empty(n, dtype=CLOUD_INFO_DTYPE)
        out.view(np.uint32).reshape(n, CLOUD_INFO_DTYPE.itemsize // 4)[:, -1] = 0
        ws = self._scratch
        t_kept = np.take(t, idx, out=ws.get("pj_t", n), mode="clip")
        px, py, pz = (np.take(xyz[:, i], idx, out=ws.get(name, n), mode="clip")
                      for i, name in enumerate(("pj_x", "pj_y", "pj_z")))
        out["x"], out["y"], out["z"] = deskew_columns(px, py, pz, t_kept, motion, ws)
        out["intensity"] = scan.intensity.take(idx)
        out["ring"] = ring_i
        out["column"] = col
        out["range"] = np.take(rng, idx, out=px, mode="clip")
        out["time"] = t_kept
        stats.n_points = n
        return out, stats


# the projector's ranges (np.linalg.norm's, bit for bit)
_ranges = point_ranges


def get_image_projector(params) -> ImageProjector:
    """The projector configured by LIO-SAM's parameters."""
    return ImageProjector(params.N_SCAN, params.Horizon_SCAN, downsample_rate=params.downsampleRate,
                          min_range=params.lidarMinRange, max_range=params.lidarMaxRange,
                          sensor=params.sensor)


# --------------------------------------------------------------------------------------------
# Scheduling: wait for the IMU, deskew, assemble the cloud info
# --------------------------------------------------------------------------------------------
@dataclass
class ScanOutcome:
    """What happened to one scan. ``cloud_info`` is None for a dropped scan."""

    stamp_ns: int
    status: str
    reason: str = ""
    cloud_info: CloudInfo | None = None
    stats: ProjectionStats | None = None
    deskew: str = DESKEW_NONE
    kind: str = ""           # a drop's kind (duplicate, empty...), its counter's suffix


# sentinel of ImageProjectionPipeline._given_up_at: no scan gave up waiting for the IMU
_NOT_GIVEN_UP = object()


@dataclass
class _Pending:
    scan: RawScan
    sweep_end: float
    arrival: float | None


class ImageProjectionPipeline:
    """Buffers IMU, IMU odometry and scans; turns each scan into a :class:`ScanOutcome`.

    A scan waits until the IMU (and, while it runs, the IMU odometry) covers its sweep, as
    LIO-SAM does; how long is derived from the streams (:meth:`poll`), never a fixed stall per
    scan. A scan whose IMU never comes is published without deskew and flagged
    (``not_deskewed``, with the reason), as is one whose IMU has a gap longer than the gap
    limit (``max_imu_gap``, or 2.5 intervals of the IMU's own measured rate when that is
    longer: a 20 Hz IMU is used as it is). Outcomes come out in stamp order. ``counters``
    counts every event (drops by kind: ``dropped_duplicate``, ``dropped_empty``...);
    ``notices`` collects one-line explanations of fallbacks (each kind once) for the node.
    """

    def __init__(self, projector: ImageProjector, extrinsics: ImuExtrinsics, *,
                 imu_wait: float = 0.3, wall_wait: float = 2.0, quiet_wait: float = 1.0,
                 max_imu_gap: float = 0.05, max_pending: int = 20,
                 default_scan_period: float = DEFAULT_SWEEP, frame_id: str = "",
                 deskew: bool = True, gravity: float = 9.80511) -> None:
        self.projector = projector
        # False only to measure what deskew buys: points stay where the sensor measured them
        self.deskew = deskew
        # IMU odometry counts as a running stream when its newest sample is this recent (s of
        # sensor time before a scan) or arrived this recently (s of wall time, ``now``
        # arguments): in lossless replay IMU preintegration may lag the IMU by more than half
        # a second of sensor time while it works through a burst, and a scan deskewed without
        # waiting for it would lose its initial guess (its translation over the interval)
        self.odom_active_window = 0.5
        self.odom_active_wall = 0.5
        self._odom_arrival: float | None = None
        self._imu_arrival: float | None = None
        # the IMU's newest time when a scan last gave up waiting for it ("never" = _NO_IMU):
        # while nothing newer arrives, later scans do not wait again
        self._given_up_at: float | None | object = _NOT_GIVEN_UP
        self.gravity = gravity
        self.extrinsics = extrinsics
        self.imu_wait = imu_wait
        self.wall_wait = wall_wait
        self.quiet_wait = quiet_wait
        self.max_imu_gap = max_imu_gap
        self.max_pending = max_pending
        self.frame_id = frame_id
        self.imu = ImuBuffer()
        self.odom = PoseBuffer()
        self._pending: deque[_Pending] = deque()
        self._last_stamp_ns: int | None = None      # the newest scan queued
        self._newest_ns: int | None = None          # the newest cloud received
        self._latest_stamp: float | None = None
        self.stamp_period = StampPeriod(default=default_scan_period)
        self._noticed: set[str] = set()
        self.notices: list[str] = []
        self.counters: dict[str, int] = {}

    # ---------------------------------------------------------------- inputs
    def _count(self, key: str, n: int = 1) -> None:
        self.counters[key] = self.counters.get(key, 0) + n

    def _notice(self, text: str) -> None:
        key = text.split(":")[0]
        if key not in self._noticed:
            self._noticed.add(key)
            self.notices.append(text)

    def pop_notices(self) -> list[str]:
        out, self.notices = self.notices, []
        return out

    @property
    def scan_period(self) -> float:
        """Sweep length for clouds without per-point time: the median spacing of the stamps of
        every cloud seen (:meth:`observe_stamp`, also the ones the mapping gate skips), else
        ``default_scan_period``."""
        return self.stamp_period.seconds

    def observe_stamp(self, stamp_ns: int) -> ScanOutcome | None:
        """Every cloud received, processed or not (the mapping gate skips some): its stamp
        counts into the sweep length, and a stamp not after the newest one (the same cloud
        again: two recorders, a driver that republishes; or a stamp going back) is dropped
        here, before anything else is done with it."""
        self.stamp_period.add(stamp_ns)
        if self._newest_ns is not None and stamp_ns <= self._newest_ns:
            return self._stale(stamp_ns, self._newest_ns)
        self._newest_ns = stamp_ns
        return None

    def _stale(self, stamp_ns: int, previous_ns: int) -> ScanOutcome:
        kind = "duplicate" if stamp_ns == previous_ns else "stamp_backwards"
        return self.drop(stamp_ns, f"stamp {stamp_ns * 1e-9:.6f} s is not after the previous "
                                   f"scan's {previous_ns * 1e-9:.6f} s"
                                   + (" (the same cloud again)" if kind == "duplicate" else ""),
                         kind=kind)

    @property
    def imu_gap_limit(self) -> float:
        """Longest IMU interval inside a sweep that still deskews: ``max_imu_gap``, or 2.5
        intervals of the IMU's measured rate when that is longer."""
        interval = self.imu.median_interval()
        return self.max_imu_gap if interval is None else max(self.max_imu_gap, 2.5 * interval)

    def add_imu(self, sample: ImuSample, now: float | None = None) -> bool:
        """False (counted as ``imu_rejected``) when the sample's time does not increase or its
        values are not finite."""
        if not (np.isfinite(sample.acc).all() and np.isfinite(sample.gyr).all()):
            self._count("imu_rejected")
            return False
        ok = self.imu.add(imu_to_lidar(sample, self.extrinsics))
        self._count("imu_in" if ok else "imu_rejected")
        if ok and now is not None:
            self._imu_arrival = now
        return ok

    def add_odometry(self, t: float, pose: np.ndarray, now: float | None = None) -> bool:
        ok = bool(np.isfinite(pose).all()) and self.odom.add(t, pose)
        self._count("odom_in" if ok else "odom_rejected")
        if ok and now is not None:
            self._odom_arrival = now
        return ok

    def _odom_running(self, stamp: float, now: float | None) -> bool:
        odom_last = self.odom.last_time
        if odom_last is None:
            return False  # not started: never waited for
        if odom_last >= stamp - self.odom_active_window:
            return True
        return (now is not None and self._odom_arrival is not None
                and now - self._odom_arrival <= self.odom_active_wall)

    def add_scan(self, points: np.ndarray, stamp_ns: int, frame_id: str = "",
                 now: float | None = None) -> list[ScanOutcome]:
        """Queue one cloud (a structured array with x, y, z and optional ring/time fields).
        Returns the outcomes that are decided now: an unusable scan is dropped at once, and a
        later scan may end the wait of earlier ones."""
        self._count("scans_in")
        out: list[ScanOutcome] = []
        frame_id = self.frame_id or frame_id
        self.stamp_period.add(stamp_ns)
        if self._last_stamp_ns is not None and stamp_ns <= self._last_stamp_ns:
            return [self._stale(stamp_ns, self._last_stamp_ns)]
        self._newest_ns = max(stamp_ns, self._newest_ns or stamp_ns)
        try:
            scan = scan_from_points(points, stamp_ns, frame_id)
        except CloudFormatError as exc:
            return [self.drop(stamp_ns, str(exc), kind="unreadable")]
        self._last_stamp_ns = stamp_ns
        if scan.n_raw == 0:
            return [self.drop(stamp_ns, "the cloud is empty (0 points)", kind="empty")]
        self.projector.complete(scan, self.scan_period)
        for note in scan.notes:
            self._notice(note)
        if scan.n_nonfinite:
            self._count("points_nonfinite", scan.n_nonfinite)
        if scan.xyz.shape[0] == 0:
            return [self.drop(stamp_ns, f"all {scan.n_raw} points are NaN or inf", kind="all_nonfinite")]
        t0, t1 = scan.time_span
        self._latest_stamp = scan.stamp
        self._pending.append(_Pending(scan, scan.stamp + max(t1, 0.0), now))
        if len(self._pending) > self.max_pending:
            old = self._pending.popleft()
            out.append(self.drop(old.scan.stamp_ns, f"more than {self.max_pending} scans waiting "
                                                     "for the IMU", kind="queue_full"))
        out.extend(self.poll(now))
        return out

    # ---------------------------------------------------------------- outputs
    def drop(self, stamp_ns: int, reason: str, kind: str = "other") -> ScanOutcome:
        """Count and describe a scan that will not be published (also for callers that cannot
        even read it); ``kind`` names the counter (``dropped_<kind>``)."""
        self._count("dropped")
        self._count(f"dropped_{kind}")
        return ScanOutcome(stamp_ns=stamp_ns, status=OUTCOME_DROPPED, reason=reason, kind=kind)

    def _imu_quiet(self, head: _Pending, now: float | None) -> bool:
        """The IMU (and IMU odometry) stream has stopped: nothing arrived for ``quiet_wait``
        s of wall time since the scan came, or nothing new since a scan last gave up on a
        silent stream."""
        last = self.imu.last_time
        if self._given_up_at is not _NOT_GIVEN_UP and self._given_up_at == last:
            return True
        if now is None or head.arrival is None:
            return False
        arrivals = [a for a in (self._imu_arrival, self._odom_arrival, head.arrival) if a is not None]
        return now - max(arrivals) >= self.quiet_wait

    def poll(self, now: float | None = None, *, flush: bool = False) -> list[ScanOutcome]:
        """Outcomes of the queued scans that can be decided now. A scan is decided when the IMU
        covers its sweep (and the IMU odometry, while that stream runs); or when it can no
        longer come: a later scan is ``imu_wait`` s of sensor time past the sweep's end, the
        IMU streams went quiet (:meth:`_imu_quiet`), ``wall_wait`` s passed, or on flush."""
        out = []
        while self._pending:
            head = self._pending[0]
            imu_last = self.imu.last_time
            imu_covered = imu_last is not None and imu_last >= head.sweep_end
            covered = imu_covered
            # While IMU preintegration is publishing, also wait for its odometry over the sweep:
            # it comes one process later than the IMU, and a scan deskewed before it arrives
            # loses its initial guess (lossless replay, which bursts the IMU, would then depend
            # on which process was faster). A stream that stopped (not started yet, or reset)
            # is not waited for.
            if covered and self._odom_running(head.scan.stamp, now):
                covered = self.odom.last_time >= head.sweep_end
            by_sensor_time = (self._latest_stamp is not None
                              and self._latest_stamp >= head.sweep_end + self.imu_wait)
            stopped = ((now is not None and head.arrival is not None
                        and now - head.arrival >= self.wall_wait)
                       or (not covered and self._imu_quiet(head, now)))
            if not (covered or flush or by_sensor_time or stopped):
                break
            self._pending.popleft()
            if imu_covered:
                self._given_up_at = _NOT_GIVEN_UP
            else:
                self._count("imu_wait_gave_up")
                # remembered only for a stream that went silent: a node that is behind on its
                # IMU queue (later scans first) must not give up on the scans after this one
                self._given_up_at = imu_last if stopped else _NOT_GIVEN_UP
            out.append(self._process(head.scan, waited_out=not covered))
        return out

    def flush(self) -> list[ScanOutcome]:
        """Decide every queued scan now (end of stream)."""
        return self.poll(flush=True)

    @property
    def n_pending(self) -> int:
        return len(self._pending)

    def _process(self, scan: RawScan, waited_out: bool) -> ScanOutcome:
        t0, t1 = scan.time_span
        info = compute_deskew_info(self.imu, self.odom, scan.stamp, t0, t1,
                                   max_imu_gap=self.imu_gap_limit)
        if waited_out and info.motion is None and not info.reason.startswith("IMU gap"):
            info.reason = ("no IMU up to the end of the sweep after waiting "
                           f"({info.reason})" if len(self.imu) else "no IMU data received")
        if not self.deskew and info.motion is not None:
            info.motion = None
            info.mode = DESKEW_NONE
            info.reason = "deskew disabled (image_projection.deskew: false)"
        points, stats = self.projector.project(scan, info.motion)
        if stats.n_bad_ring:
            self._count("points_bad_ring", stats.n_bad_ring)
            if stats.max_ring >= self.projector.n_scan:
                self._notice(f"the cloud has rings up to {stats.max_ring} but N_SCAN is "
                             f"{self.projector.n_scan}: the points of rings {self.projector.n_scan}.."
                             f"{stats.max_ring} are left out ({stats.n_bad_ring} of {stats.n_raw} in "
                             f"the first such scan); set N_SCAN: {stats.max_ring + 1} to use them")
        self.imu.discard_before(scan.stamp + min(t0, 0.0) - 0.1)
        self.odom.discard_before(scan.stamp + min(t0, 0.0) - 0.1)
        if points.shape[0] == 0:
            return self.drop(scan.stamp_ns, f"no point of {stats.n_raw} is usable "
                                             f"({_describe_losses(stats)})", kind="no_usable_point")
        meta = ScanMeta(deskew=info.mode, scan_duration=float(t1 - t0),
                        n_raw_points=stats.n_raw, n_points=stats.n_points)
        if info.imu_rpy is not None:
            meta.imu_available = True
            meta.imu_roll_init, meta.imu_pitch_init, meta.imu_yaw_init = (float(v) for v in info.imu_rpy)
        else:
            # a 6-axis IMU: the gravity direction still gives roll and pitch while the specific
            # force is close to g (near rest; LIO-SAM needs a 9-axis IMU for this)
            acc = self.imu.mean_acc(scan.stamp + min(t0, 0.0), scan.stamp + max(t1, 0.0))
            if acc is not None and \
                    abs(float(np.linalg.norm(acc)) - self.gravity) < GRAVITY_ATTITUDE_TOLERANCE:
                meta.gravity_attitude_available = True
                meta.gravity_roll, meta.gravity_pitch = gravity_roll_pitch(acc)
        if info.initial_guess is not None:
            meta.odom_available = True
            x, y, z = info.initial_guess[:3, 3]
            roll, pitch, yaw = rot_to_rpy(info.initial_guess[:3, :3])
            meta.initial_guess_x, meta.initial_guess_y, meta.initial_guess_z = float(x), float(y), float(z)
            meta.initial_guess_roll, meta.initial_guess_pitch, meta.initial_guess_yaw = (
                float(roll), float(pitch), float(yaw))
        ci = CloudInfo(stamp_ns=scan.stamp_ns, points=points, meta=meta, frame_id=scan.frame_id)
        if info.motion is None:
            self._count("not_deskewed")
            return ScanOutcome(scan.stamp_ns, OUTCOME_NOT_DESKEWED, info.reason, ci, stats, info.mode)
        self._count("deskewed")
        return ScanOutcome(scan.stamp_ns, OUTCOME_DESKEWED, "", ci, stats, info.mode)


def _describe_losses(stats: ProjectionStats) -> str:
    parts = [f"{v} {k[2:].replace('_', ' ')}" for k, v in stats.as_dict().items()
             if k.startswith("n_") and k not in ("n_raw", "n_points") and v]
    return ", ".join(parts) or "none kept"


def get_image_projection_pipeline(params, frame_id: str | None = None) -> ImageProjectionPipeline:
    """Pipeline configured by LIO-SAM's parameters (frame: ``lidarFrame`` unless given)."""
    return ImageProjectionPipeline(get_image_projector(params), get_imu_extrinsics(params),
                                   frame_id=params.lidarFrame if frame_id is None else frame_id,
                                   deskew=params.image_projection.deskew, gravity=params.imuGravity)

