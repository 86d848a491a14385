"""Image projection: lidar field layouts, ring/time fallbacks, LIO-SAM's range image, and the
scheduling of scans against the IMU (including bad input), plus real KITTI HDL-64 scans."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.core.cloud_info import CLOUD_INFO_DTYPE, ring_index_ranges
from adaptive_lio_sam.core.cloud_layout import OUSTER_DTYPE, VELODYNE_DTYPE, XYZ_DTYPE, XYZI_DTYPE
from adaptive_lio_sam.core.deskew import DESKEW_NONE, DESKEW_ROTATION
from adaptive_lio_sam.core.imu_frame import ImuExtrinsics
from adaptive_lio_sam.core.projection import (
    OUTCOME_DESKEWED,
    OUTCOME_DROPPED,
    OUTCOME_NOT_DESKEWED,
    CloudFormatError,
    ElevationRings,
    ImageProjectionPipeline,
    ImageProjector,
    azimuth_columns,
    detect_fields,
    relative_point_times,
    scan_from_points,
    sequential_columns,
    times_from_azimuth,
)
from adaptive_lio_sam.core.sensors import ImuSample

STAMP_NS = 1_700_000_000_000_000_000
STAMP = STAMP_NS * 1e-9
rng = np.random.default_rng(7)


VLP16_ELEVATIONS = np.arange(-15.0, 16.0, 2.0)


def spinning_scan(n_cols: int = 900, elevations_deg=VLP16_ELEVATIONS, period: float = 0.1,
                  dist: float = 10.0, clockwise: bool = True, dtype=VELODYNE_DTYPE) -> np.ndarray:
    """A static spinning lidar in a cylinder of radius ``dist``: firing order (column-major),
    starting behind the sensor, Velodyne's clockwise spin; time in s since the stamp."""
    k = len(elevations_deg)
    col = np.repeat(np.arange(n_cols), k)
    t = col * period / n_cols
    sign = -1.0 if clockwise else 1.0
    az = np.pi + sign * 2 * np.pi * col / n_cols
    el = np.radians(np.tile(elevations_deg, n_cols))
    pts = np.zeros(col.size, dtype)
    pts["x"] = dist * np.cos(az)
    pts["y"] = dist * np.sin(az)
    pts["z"] = dist * np.tan(el)
    if "ring" in dtype.names:
        pts["ring"] = np.tile(np.argsort(np.argsort(elevations_deg)), n_cols)
    if "time" in dtype.names:
        pts["time"] = t
    if "t" in dtype.names:
        pts["t"] = np.round(t * 1e9).astype(np.uint32)
    return pts


def imu(t: float, gyr=(0.0, 0.0, 0.0)) -> ImuSample:
    return ImuSample(t, np.array([0.0, 0.0, 9.8]), np.array(gyr, dtype=float), np.array([0.0, 0.0, 0.0, 1.0]))


def pipeline(**kw) -> ImageProjectionPipeline:
    return ImageProjectionPipeline(ImageProjector(16, 1800), ImuExtrinsics.identity(), **kw)


def feed_imu(p: ImageProjectionPipeline, t0: float, t1: float, dt: float = 0.005) -> None:
    """IMU samples from STAMP + t0 to STAMP + t1 (offsets, so that the steps stay exact)."""
    for k in range(int(round((t1 - t0) / dt)) + 1):
        p.add_imu(imu(STAMP + t0 + k * dt))


# ---------------------------------------------------------------------------- fields and times
def test_fields_of_common_lidars_are_recognized():
    assert detect_fields(VELODYNE_DTYPE).__dict__ == {"ring": "ring", "time": "time",
                                                      "intensity": "intensity"}
    assert detect_fields(OUSTER_DTYPE).__dict__ == {"ring": "ring", "time": "t", "intensity": "intensity"}
    hesai = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                      ("timestamp", "<f8"), ("ring", "<u2")])
    assert detect_fields(hesai).__dict__ == {"ring": "ring", "time": "timestamp", "intensity": "intensity"}
    livox = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"), ("tag", "u1"),
                      ("line", "u1"), ("timestamp", "<f8")])
    assert detect_fields(livox).__dict__ == {"ring": "line", "time": "timestamp", "intensity": "intensity"}
    assert detect_fields(XYZ_DTYPE).__dict__ == {"ring": None, "time": None, "intensity": None}


def test_a_cloud_without_xyz_is_refused_with_the_fields_it_has():
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("intensity", "<f4")])
    with pytest.raises(CloudFormatError, match=r"no z field \(fields: x, y, intensity\)"):
        detect_fields(dtype)


OFFSETS = np.array([0.0, 0.05, 0.0999])


@pytest.mark.parametrize("values,expected_kind,expected", [
    (OFFSETS.astype(np.float32), "relative s", OFFSETS),                                # Velodyne
    ((OFFSETS - 0.0999).astype(np.float32), "relative s", OFFSETS - 0.0999),            # stamped at the end
    (np.round(OFFSETS * 1e9).astype(np.uint32), "relative ns", OFFSETS),                # Ouster t
    (STAMP + OFFSETS, "absolute s", OFFSETS),                                           # Hesai / Robosense
    ((STAMP + OFFSETS) * 1e9, "absolute ns", OFFSETS),                                  # livox_ros_driver2
    (STAMP_NS + np.round(OFFSETS * 1e9).astype(np.uint64), "absolute ns", OFFSETS),
])
def test_point_times_are_read_relative_to_the_stamp(values, expected_kind, expected):
    t, kind = relative_point_times(values, STAMP)
    assert kind == expected_kind
    # 2 us: float32 seconds and float64 absolute stamps (~0.2 us at 1.7e9 s) both resolve it
    assert np.allclose(t, expected, atol=2e-6)


def test_unusable_times_say_why():
    with pytest.raises(CloudFormatError, match="the same"):
        relative_point_times(np.zeros(5, np.float32), STAMP)
    with pytest.raises(CloudFormatError, match="fit no known unit"):
        relative_point_times(np.array([3.0, 300.0]), STAMP)
    # an unusable time field is noted and left for the azimuth fallback, not fatal
    pts = spinning_scan(n_cols=10)
    pts["time"] = 0.0
    scan = scan_from_points(pts, STAMP_NS)
    assert scan.time is None and any("unusable" in n for n in scan.notes)


# ---------------------------------------------------------------------------- range image
def test_columns_follow_lio_sams_formula():
    # LIO-SAM: column 0 behind the sensor, then clockwise seen from above (right, front, left)
    pts = np.array([[-1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0]])
    assert azimuth_columns(pts, 1800).tolist() == [0, 450, 900, 1350]
    az = rng.uniform(-np.pi, np.pi, 1000)
    col = azimuth_columns(np.c_[np.cos(az), np.sin(az), np.zeros(1000)], 1800)
    assert col.min() >= 0 and col.max() < 1800


def test_sequential_columns_count_points_per_ring_in_arrival_order():
    assert sequential_columns(np.array([2, 0, 2, 2, 0, 1])).tolist() == [0, 0, 1, 2, 1, 0]


def test_first_point_per_cell_is_the_first_in_input_order_with_or_without_shared_cells():
    """The scatter-and-check shortcut gives what "the smallest index per cell" gives: with one
    point per cell (the usual scan) and with many points sharing cells."""
    from adaptive_lio_sam.core.projection import _first_per_cell

    gen = np.random.default_rng(3)
    for cells in (gen.permutation(5000)[:3000], gen.integers(0, 500, 3000), np.zeros(0, np.int64)):
        want = np.full(5000, cells.shape[0], np.int64)
        np.minimum.at(want, cells, np.arange(cells.shape[0]))
        assert _first_per_cell(cells, 5000).tolist() == want[want < cells.shape[0]].tolist()


def test_a_projector_reusing_its_buffers_gives_the_bytes_of_a_fresh_one():
    """The per-point buffers live from scan to scan: a larger, then a smaller, then a deskewed
    scan through one projector are byte for byte what fresh projectors give (padding zero)."""
    from adaptive_lio_sam.core.deskew import SweepMotion

    motion = SweepMotion.from_twist(np.array([0.1, -0.2, 1.5]), np.array([2.0, 0.1, 0.0]), 0.0, 0.1)
    used = ImageProjector(16, 1800)
    for n_cols, m in ((1800, None), (900, None), (1200, motion), (1800, motion)):
        scan = scan_from_points(spinning_scan(n_cols=n_cols, dist=7.0 + n_cols / 900), STAMP_NS)
        fresh_scan = scan_from_points(spinning_scan(n_cols=n_cols, dist=7.0 + n_cols / 900), STAMP_NS)
        out, _ = used.project(scan, m)
        want, _ = ImageProjector(16, 1800).project(fresh_scan, m)
        assert out.view(np.uint8).tobytes() == want.view(np.uint8).tobytes()
        assert not out.view(np.uint8).reshape(-1, 32)[:, 29:].any()


def test_range_image_keeps_lio_sams_rules_and_counts_every_loss():
    pts = spinning_scan(n_cols=1800)
    n = pts.size
    extra = np.zeros(6, VELODYNE_DTYPE)
    extra[0] = (0.5, 0.0, 0.0, 1.0, 3, 0.0)        # closer than lidarMinRange
    extra[1] = (2000.0, 0.0, 0.0, 1.0, 3, 0.0)     # farther than lidarMaxRange
    extra[2] = (10.0, 0.0, 0.0, 1.0, 16, 0.0)      # ring 16 of a 16-ring lidar
    extra[3] = (np.nan, 0.0, 0.0, 1.0, 3, 0.0)
    extra[4] = (-10.0, 0.0, 0.5, 7.0, 5, 0.0)      # duplicate of an existing cell (ring 5, col 0)
    extra[5] = (np.inf, 1.0, 0.0, 1.0, 3, 0.0)
    first_cell = pts[(pts["ring"] == 5)][0].copy()
    allp = np.concatenate([pts, extra])
    scan = scan_from_points(allp, STAMP_NS)
    proj = ImageProjector(16, 1800, min_range=1.0, max_range=1000.0)
    proj.complete(scan)
    out, stats = proj.project(scan)
    assert stats.n_raw == n + 6 and stats.n_nonfinite == 2 and stats.n_out_of_range == 2
    assert stats.n_bad_ring == 1 and stats.n_duplicate_cell == 1 and stats.n_points == n
    assert out.dtype == CLOUD_INFO_DTYPE and out.shape[0] == n
    # ordered by ring then column, every ring full, and the first point of a cell wins
    key = out["ring"].astype(np.int64) * 1800 + out["column"]
    assert np.all(np.diff(key) > 0)
    start, end = ring_index_ranges(out["ring"], 16)
    assert np.all(end - start == 1800)
    cell = out[(out["ring"] == 5) & (out["column"] == 0)][0]
    assert cell["intensity"] == first_cell["intensity"] != 7.0
    # range and time are the raw point's
    assert np.allclose(out["range"], np.linalg.norm(np.c_[out["x"], out["y"], out["z"]], axis=1), rtol=1e-6)
    assert out["time"].max() <= 0.1


def test_downsample_rate_keeps_rings_divisible_by_it():
    scan = scan_from_points(spinning_scan(n_cols=360), STAMP_NS)
    out, stats = ImageProjector(16, 360, downsample_rate=2).project(scan)
    assert set(np.unique(out["ring"]).tolist()) == set(range(0, 16, 2))
    assert stats.n_downsampled == 8 * 360


def test_livox_columns_are_sequential_per_line():
    dtype = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                      ("line", "u1"), ("timestamp", "<f8")])
    pts = np.zeros(40, dtype)
    pts["x"] = rng.uniform(5, 10, 40)
    pts["y"] = rng.uniform(-2, 2, 40)
    pts["line"] = np.arange(40) % 4
    pts["timestamp"] = STAMP + np.arange(40) * 0.0025
    scan = scan_from_points(pts, STAMP_NS)
    out, stats = ImageProjector(4, 8, sensor="livox").project(scan)
    # 10 points per line, 8 columns: the first 8 of each line are kept in arrival order
    assert stats.n_bad_column == 8 and stats.n_points == 32
    assert out["column"].tolist() == list(range(8)) * 4
    assert np.allclose(out["time"][:8], np.arange(0, 32, 4) * 0.0025, atol=1e-6)


# ---------------------------------------------------------------------------- fallbacks
def test_times_from_azimuth_recover_the_spin():
    pts = spinning_scan(n_cols=900, period=0.1)
    xyz = np.c_[pts["x"], pts["y"], pts["z"]].astype(float)
    t, clockwise = times_from_azimuth(xyz, 0.1)
    assert clockwise
    # exact up to float32 coordinates; a column is 0.11 ms
    assert np.abs(t - pts["time"]).max() < 1e-6
    ccw = spinning_scan(n_cols=900, clockwise=False)
    t2, clockwise2 = times_from_azimuth(np.c_[ccw["x"], ccw["y"], ccw["z"]].astype(float), 0.1)
    assert not clockwise2 and np.abs(t2 - ccw["time"]).max() < 1e-6


def test_rings_from_elevation_handle_non_uniform_beams_and_a_mount_offset():
    # HDL-64-like: 32 upper beams 1/3 deg apart, 32 lower ones 1/2 deg apart, seen from a
    # laser origin 0.2 m above the frame's origin, ranges 3-80 m. A plain elevation seen from
    # the origin would smear near points by up to 4 deg, over 8 beams.
    el = np.r_[np.linspace(2.0, 2.0 - 31 / 3, 32), np.linspace(-8.87, -8.87 - 31 * 0.5, 32)][::-1]
    n_cols = 1000
    beam = np.tile(np.arange(64), n_cols)
    az = np.repeat(np.linspace(-np.pi, np.pi, n_cols, endpoint=False), 64)
    r = rng.uniform(3.0, 80.0, beam.size)
    e = np.radians(el[beam])
    xyz = np.c_[r * np.cos(e) * np.cos(az), r * np.cos(e) * np.sin(az), r * np.sin(e) + 0.2]
    model = ElevationRings(64, n_cols).fit(xyz)
    assert model.vertical_offset == pytest.approx(0.2, abs=1e-9)
    ring = model.assign(xyz)
    assert (ring == beam).mean() > 0.999


def test_scan_without_ring_and_time_gets_both_with_a_note_each():
    pts = spinning_scan(n_cols=900, dtype=XYZI_DTYPE)
    scan = scan_from_points(pts, STAMP_NS)
    assert scan.ring is None and scan.time is None and len(scan.notes) == 2
    proj = ImageProjector(16, 900)
    proj.complete(scan, scan_period=0.1)
    out, stats = proj.project(scan)
    assert stats.ring_source.startswith("elevation") and stats.time_source.startswith("azimuth")
    truth = spinning_scan(n_cols=900)
    assert stats.n_points == truth.size
    # ring 0 is the lowest beam: each ring is one elevation
    z_by_ring = [np.unique(np.round(out["z"][out["ring"] == k], 3)) for k in range(16)]
    assert all(z.size == 1 for z in z_by_ring) and np.all(np.diff([z[0] for z in z_by_ring]) > 0)


# ---------------------------------------------------------------------------- scheduling against the IMU
def test_scan_waits_for_imu_then_is_deskewed():
    p = pipeline()
    feed_imu(p, -0.02, 0.05)
    assert p.add_scan(spinning_scan(), STAMP_NS) == [] and p.n_pending == 1
    feed_imu(p, 0.055, 0.12)
    out = p.poll()
    assert [o.status for o in out] == [OUTCOME_DESKEWED]
    ci = out[0].cloud_info
    assert ci.stamp_ns == STAMP_NS and ci.meta.deskew == DESKEW_ROTATION and ci.meta.imu_available
    assert ci.meta.n_points == spinning_scan().size and not ci.meta.odom_available
    assert p.counters["deskewed"] == 1


def _odom(p: ImageProjectionPipeline, t0: float, t1: float, *, now: float | None,
          speed: float = 1.0, dt: float = 0.02) -> None:
    """IMU odometry moving along x at ``speed`` from STAMP + t0 to STAMP + t1."""
    for k in range(int(round((t1 - t0) / dt)) + 1):
        t = t0 + k * dt
        pose = np.eye(4)
        pose[0, 3] = speed * t
        p.add_odometry(STAMP + t, pose, now=now)


def test_scan_waits_for_imu_odometry_that_lags_in_a_burst():
    """Lossless replay bursts the IMU: IMU preintegration may still be half a second of sensor
    time behind when a scan's IMU is complete. A stream that delivered a moment ago (wall time)
    is running: the scan waits for its odometry instead of losing the initial guess."""
    p = pipeline()
    _odom(p, -1.0, -0.6, now=50.0)              # 0.6 s behind the scan, but just arrived
    feed_imu(p, -0.02, 0.12)
    assert p.add_scan(spinning_scan(), STAMP_NS, now=50.01) == [] and p.n_pending == 1
    _odom(p, -0.58, 0.12, now=50.02)
    out = p.poll(now=50.02)
    assert [o.status for o in out] == [OUTCOME_DESKEWED]
    meta = out[0].cloud_info.meta
    assert meta.odom_available and meta.deskew == "imu_rotation+odom_translation"
    assert meta.initial_guess[0] == pytest.approx(0.0, abs=1e-9)   # x at the stamp

    # the same lag with the stream silent for a second of wall time: stopped, not waited for
    q = pipeline()
    _odom(q, -1.0, -0.6, now=50.0)
    feed_imu(q, -0.02, 0.12)
    out = q.add_scan(spinning_scan(), STAMP_NS, now=51.0)
    assert [o.status for o in out] == [OUTCOME_DESKEWED] and not out[0].cloud_info.meta.odom_available


def test_scan_without_imu_is_published_flagged_after_the_wait():
    p = pipeline(imu_wait=0.3, wall_wait=2.0)
    assert p.add_scan(spinning_scan(), STAMP_NS) == []
    # sensor time: the next scans arrive, the IMU does not; 0.3 s after the sweep's end it is given up
    assert p.add_scan(spinning_scan(), STAMP_NS + 200_000_000) == []
    out = p.add_scan(spinning_scan(), STAMP_NS + 400_000_000)
    # given up by sensor time (the node may just be behind on its IMU queue): only this one
    assert [o.status for o in out] == [OUTCOME_NOT_DESKEWED]
    assert out[0].reason == "no IMU data received" and out[0].cloud_info.meta.deskew == DESKEW_NONE
    # wall time: a stream that stops is not left waiting forever
    out = p.poll(now=None)
    assert out == []
    q = pipeline(wall_wait=1.0, quiet_wait=5.0)
    q.add_scan(spinning_scan(), STAMP_NS, now=100.0)
    assert q.poll(now=100.5) == []
    late = q.poll(now=101.0)
    assert [o.status for o in late] == [OUTCOME_NOT_DESKEWED]
    assert q.counters["not_deskewed"] == 1


def test_imu_that_stops_mid_sweep_or_has_a_gap_is_flagged():
    p = pipeline(imu_wait=0.3)
    feed_imu(p, -0.02, 0.04)           # stops 60 ms before the sweep ends
    p.add_scan(spinning_scan(), STAMP_NS)
    out = p.flush()
    assert out[0].status == OUTCOME_NOT_DESKEWED and "does not cover" in out[0].reason

    g = pipeline(max_imu_gap=0.05)
    feed_imu(g, -0.02, 0.02)
    feed_imu(g, 0.09, 0.12)           # 70 ms hole
    out = g.add_scan(spinning_scan(), STAMP_NS)
    assert out[0].status == OUTCOME_NOT_DESKEWED and out[0].reason.startswith("IMU gap of 0.070 s")


def test_imu_time_going_backwards_is_rejected_and_counted():
    p = pipeline()
    assert p.add_imu(imu(STAMP))
    assert not p.add_imu(imu(STAMP - 0.001))
    assert not p.add_imu(imu(STAMP))
    assert not p.add_imu(ImuSample(STAMP + 1, np.array([np.nan, 0, 0]), np.zeros(3)))
    assert p.counters["imu_rejected"] == 3 and p.counters["imu_in"] == 1


def test_bad_clouds_are_dropped_with_a_reason():
    p = pipeline()
    no_z = np.zeros(10, np.dtype([("x", "<f4"), ("y", "<f4")]))
    out = p.add_scan(no_z, STAMP_NS)
    assert out[0].status == OUTCOME_DROPPED and "no z field" in out[0].reason
    out = p.add_scan(np.zeros(0, VELODYNE_DTYPE), STAMP_NS + 100_000_000)
    assert out[0].status == OUTCOME_DROPPED and "empty" in out[0].reason
    nan = spinning_scan(n_cols=10)
    nan["x"] = np.nan
    out = p.add_scan(nan, STAMP_NS + 200_000_000)
    assert out[0].status == OUTCOME_DROPPED and "NaN or inf" in out[0].reason
    out = p.add_scan(spinning_scan(), STAMP_NS + 100_000_000)   # older than the previous scan
    assert out[0].status == OUTCOME_DROPPED and "not after the previous" in out[0].reason
    assert p.counters["dropped"] == 4


def test_some_nan_points_are_removed_and_counted():
    p = pipeline()
    pts = spinning_scan()
    pts["x"][::100] = np.nan
    feed_imu(p, -0.02, 0.12)
    out = p.add_scan(pts, STAMP_NS)
    assert out[0].status == OUTCOME_DESKEWED
    assert out[0].stats.n_nonfinite == len(pts["x"][::100]) == p.counters["points_nonfinite"]
    assert np.isfinite(np.c_[out[0].cloud_info.points["x"]]).all()


def test_fallback_notices_come_once():
    p = pipeline()
    for k in range(3):
        p.add_scan(spinning_scan(dtype=XYZI_DTYPE), STAMP_NS + k * 100_000_000)
    notes = p.pop_notices()
    assert len(notes) == 2 and p.pop_notices() == []
    assert any("no ring field" in n for n in notes) and any("no per-point time" in n for n in notes)


# ---------------------------------------------------------------------------- real data
def _kitti_laser_index(xyz: np.ndarray) -> np.ndarray:
    """KITTI stores each laser's points in one run, from azimuth 0 counter-clockwise round to
    0 again: a new laser starts where the azimuth crosses 0 upwards (runs shorter than 500
    points are noise at the crossing). An independent ground truth for the ring estimate."""
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    crossings = np.flatnonzero((az[1:] >= 0) & (az[:-1] < 0) & (az[:-1] > -np.pi / 2)) + 1
    starts = [0]
    for c in crossings:
        if c - starts[-1] > 500:
            starts.append(int(c))
    out = np.zeros(xyz.shape[0], np.int64)
    for i, s in enumerate(starts):
        out[s:] = i
    return out


@pytest.mark.realdata
# Share of points in the row of their own laser: clustering the plain elevation seen from the
# origin gets 0.46 (00) / 0.61 (07); the fitted mount offset gets 0.76 / 0.94. The bounds sit
# between: they fail if the offset model stops working. 00's lower block has lasers with
# different offsets, which one global offset cannot model.
@pytest.mark.parametrize("seq,min_agreement", [("00", 0.7), ("07", 0.9)])
def test_kitti_hdl64_rings_from_elevation_are_64_plausible_rows(shared_data, seq, min_agreement):
    d = shared_data("kitti_mini", seq)
    raw = np.fromfile(d / "velodyne" / "000000.bin", np.float32).reshape(-1, 4)
    pts = np.zeros(raw.shape[0], XYZI_DTYPE)
    pts["x"], pts["y"], pts["z"], pts["intensity"] = raw.T
    scan = scan_from_points(pts, STAMP_NS)
    assert scan.ring is None and scan.time is None
    # Horizon_SCAN 2083: the HDL-64E at 10 Hz fires each laser every 0.1728 deg
    proj = ImageProjector(64, 2083, min_range=1.0, max_range=120.0)
    proj.complete(scan, scan_period=0.1)
    out, stats = proj.project(scan)
    ring = out["ring"].astype(int)
    xyz = np.c_[out["x"], out["y"], out["z"]].astype(float)
    rxy = np.hypot(xyz[:, 0], xyz[:, 1])
    # elevation seen from the fitted laser origin (KITTI's HDL-64 lasers sit ~0.2 m up)
    elev = np.degrees(np.arctan2(xyz[:, 2] - proj.ring_model.vertical_offset, rxy))
    counts = np.bincount(ring, minlength=64)
    med = np.array([np.median(elev[ring == k]) for k in range(64)])
    iqr = np.array([np.subtract(*np.percentile(elev[ring == k], [75, 25])) for k in range(64)])
    spacing = np.diff(med)
    print(f"KITTI {seq}: offset {proj.ring_model.vertical_offset:+.2f} m, rows {counts.min()}-{counts.max()} "
          f"points, spacing {spacing.min():.2f}-{spacing.max():.2f} deg, IQR max {iqr.max():.3f} deg, "
          f"kept {stats.n_points}/{stats.n_raw}")
    # 64 rows, none empty, ordered bottom to top
    assert counts.shape[0] == 64 and np.all(spacing > 0)
    # populated in proportion: every laser fires once per column and loses returns only to the
    # sky and the car, so a row far below the mean share is a spurious one (seen: >= 0.35)
    assert counts.min() > counts.mean() / 4
    # narrow: half of each row's points lie within a band under the beam spacing (0.33-0.5 deg)
    assert np.all(iqr < 0.5)
    # the rows are the lasers: most points are in the row of their laser (KITTI storage order)
    laser = _kitti_laser_index(raw[:, :3].astype(float))
    kept_raw = np.flatnonzero(np.linalg.norm(raw[:, :3], axis=1) <= 120.0)
    assert laser.max() == 63
    est = proj.ring_model.assign(raw[kept_raw, :3].astype(float), refine=False)
    table = np.zeros((64, 64), int)
    np.add.at(table, (laser[kept_raw], est), 1)
    agreement = table.max(axis=1).sum() / kept_raw.size
    print(f"KITTI {seq}: {agreement:.3f} of the points are in their laser's row")
    assert agreement > min_agreement


def test_six_axis_imu_gets_its_attitude_from_gravity_near_rest():
    # no orientation from the IMU: roll and pitch come from the mean accelerometer reading
    from adaptive_lio_sam.core.cloud_layout import VELODYNE_DTYPE
    from adaptive_lio_sam.core.geometry import rpy_to_rot
    from adaptive_lio_sam.core.imu_frame import ImuExtrinsics
    from adaptive_lio_sam.core.projection import ImageProjectionPipeline, ImageProjector
    from adaptive_lio_sam.core.sensors import ImuSample

    rng = np.random.default_rng(0)
    roll, pitch = 0.15, -0.08
    f = rpy_to_rot(roll, pitch, 0.0).T @ np.array([0.0, 0.0, 9.80511])
    pipe = ImageProjectionPipeline(ImageProjector(16, 1800, downsample_rate=1, min_range=1.0,
                                                  max_range=100.0, sensor="velodyne"),
                                   ImuExtrinsics.identity())
    for k in range(60):  # 200 Hz, accelerometer noise as the park IMU's
        pipe.add_imu(ImuSample(k * 0.005, f + rng.normal(0, 0.05, 3), np.zeros(3), None))
    pts = np.zeros(2000, dtype=VELODYNE_DTYPE)
    az = rng.uniform(-np.pi, np.pi, 2000)
    pts["x"], pts["y"], pts["z"] = 10 * np.cos(az), 10 * np.sin(az), rng.uniform(-2, 2, 2000)
    pts["ring"] = rng.integers(0, 16, 2000)
    pts["time"] = (np.pi - az) / (2 * np.pi) * 0.1
    out = pipe.add_scan(pts, 0) + pipe.flush()
    meta = out[0].cloud_info.meta
    assert not meta.imu_available and meta.gravity_attitude_available
    # 20 samples of 0.05 m/s^2 noise: the mean's direction is good to ~0.05 deg
    assert abs(meta.gravity_roll - roll) < 2e-3 and abs(meta.gravity_pitch - pitch) < 2e-3
    # a specific force far from g (a bump, a lift starting: 1 m/s^2 along gravity) is not
    # gravity: no attitude rather than a wrong one. (A horizontal acceleration changes the norm
    # only to second order and cannot be told from a tilt in one sweep, as for any AHRS.)
    pipe2 = ImageProjectionPipeline(ImageProjector(16, 1800, downsample_rate=1, min_range=1.0,
                                                   max_range=100.0, sensor="velodyne"),
                                    ImuExtrinsics.identity())
    for k in range(60):
        pipe2.add_imu(ImuSample(k * 0.005, f * (1 + 1.0 / 9.80511), np.zeros(3), None))
    meta2 = (pipe2.add_scan(pts, 0) + pipe2.flush())[0].cloud_info.meta
    assert not meta2.gravity_attitude_available


# ---------------------------------------------------------------------------- clouds without time, odd input
@pytest.mark.parametrize("clockwise", [True, False])
def test_azimuth_times_of_a_ring_major_cloud_from_any_start_are_within_a_column(clockwise):
    # stored ring by ring (an organized driver's order), the sweep starting at 40 deg
    n_cols, period = 1800, 0.1
    pts = spinning_scan(n_cols=n_cols, period=period, clockwise=clockwise)
    start = np.radians(40.0)
    c, s_ = np.cos(start - np.pi), np.sin(start - np.pi)
    x, y = pts["x"].copy(), pts["y"].copy()
    pts["x"], pts["y"] = c * x - s_ * y, s_ * x + c * y
    order = np.argsort(pts["ring"], kind="stable")
    pts = pts[order]
    t, cw = times_from_azimuth(np.c_[pts["x"], pts["y"], pts["z"]].astype(float), period)
    assert cw == clockwise
    assert np.abs(t - pts["time"]).max() < period / n_cols


def test_sweep_length_counts_every_cloud_not_only_the_processed_ones():
    # the mapping gate skips every other scan: the node still reports their stamps
    p = pipeline()
    feed_imu(p, -0.02, 1.2)
    outs = []
    for k in range(10):
        stamp = STAMP_NS + k * 100_000_000
        p.observe_stamp(stamp)
        if k % 2 == 0:
            outs += p.add_scan(spinning_scan(dtype=XYZI_DTYPE), stamp)
    assert p.scan_period == pytest.approx(0.1)
    # every scan deskewed when it arrived (its sweep ends within the IMU): no wait at all
    assert [o.status for o in outs] == [OUTCOME_DESKEWED] * 5 and p.n_pending == 0
    assert all(o.cloud_info.meta.scan_duration == pytest.approx(0.1, abs=1e-3) for o in outs)
    assert outs[-1].stats.time_source.startswith("azimuth (clockwise spin, 0.100 s sweep")
    notes = [n for n in p.pop_notices() if "time" in n]
    assert len(notes) == 1 and "no per-point time" in notes[0] and "0.100 s sweep" in notes[0]


def test_a_20hz_imu_deskews_with_a_gap_limit_from_its_own_rate():
    p = pipeline(max_imu_gap=0.05)
    feed_imu(p, -0.045, 0.155, dt=0.05)
    out = p.add_scan(spinning_scan(), STAMP_NS)
    assert [o.status for o in out] == [OUTCOME_DESKEWED]
    assert p.imu_gap_limit == pytest.approx(0.125)
    # a real hole is still one: 0.2 s without a sample at 20 Hz
    q = pipeline(max_imu_gap=0.05)
    feed_imu(q, -0.245, -0.045, dt=0.05)
    feed_imu(q, 0.155, 0.255, dt=0.05)
    out = q.add_scan(spinning_scan(), STAMP_NS)
    assert out[0].status == OUTCOME_NOT_DESKEWED and out[0].reason.startswith("IMU gap of 0.200 s")


def test_a_duplicate_cloud_is_dropped_at_once_and_counted_by_kind():
    p = pipeline()
    feed_imu(p, -0.02, 0.12)
    assert p.add_scan(spinning_scan(), STAMP_NS)[0].status == OUTCOME_DESKEWED
    dup = p.add_scan(spinning_scan(), STAMP_NS)
    assert [o.status for o in dup] == [OUTCOME_DROPPED] and "the same cloud again" in dup[0].reason
    back = p.add_scan(spinning_scan(), STAMP_NS - 100_000_000)
    assert back[0].status == OUTCOME_DROPPED
    assert p.counters["dropped_duplicate"] == 1 and p.counters["dropped_stamp_backwards"] == 1
    assert p.add_scan(np.zeros(0, VELODYNE_DTYPE), STAMP_NS + 100_000_000)[0].status == OUTCOME_DROPPED
    assert p.counters["dropped_empty"] == 1 and p.counters["dropped"] == 3
    # the node sees every cloud first, also the ones the gate skips: the same stamp again is a
    # duplicate even when the first one never reached add_scan
    assert p.observe_stamp(STAMP_NS + 300_000_000) is None
    again = p.observe_stamp(STAMP_NS + 300_000_000)
    assert again.status == OUTCOME_DROPPED and again.kind == "duplicate"
    assert p.counters["dropped_duplicate"] == 2


def test_imu_that_stops_is_given_up_after_a_quiet_spell_not_a_fixed_stall():
    p = pipeline(quiet_wait=0.5, wall_wait=2.0)
    for k in range(13):                               # arrives until STAMP + 0.04, then stops
        p.add_imu(imu(STAMP - 0.02 + 0.005 * k), now=10.0 + 0.005 * k)
    assert p.add_scan(spinning_scan(), STAMP_NS, now=10.07) == []
    assert p.poll(now=10.4) == []                     # 0.34 s quiet: may still come
    out = p.poll(now=10.6)                            # 0.54 s quiet: decided, long before 2 s
    assert [o.status for o in out] == [OUTCOME_NOT_DESKEWED]
    # the next scan does not wait again for an IMU that has not moved since
    out = p.add_scan(spinning_scan(), STAMP_NS + 100_000_000, now=10.61)
    assert [o.status for o in out] == [OUTCOME_NOT_DESKEWED]
    # once the IMU comes back, scans wait for it again
    feed_imu(p, 0.2, 0.25)
    assert p.add_scan(spinning_scan(), STAMP_NS + 200_000_000, now=10.62) == []
    feed_imu(p, 0.255, 0.32)
    assert [o.status for o in p.poll(now=10.63)] == [OUTCOME_DESKEWED]


def test_a_32_ring_cloud_with_n_scan_16_is_used_with_one_notice_naming_n_scan():
    p = pipeline()
    feed_imu(p, -0.02, 0.32)
    el32 = np.linspace(-25.0, 15.0, 32)
    for k in range(2):
        out = p.add_scan(spinning_scan(elevations_deg=el32), STAMP_NS + k * 100_000_000)
        assert out[0].status == OUTCOME_DESKEWED and out[0].stats.n_points == 16 * 900
    notes = p.pop_notices()
    assert len(notes) == 1 and "rings up to 31 but N_SCAN is 16" in notes[0] and "N_SCAN: 32" in notes[0]
    assert p.counters["points_bad_ring"] == 2 * 16 * 900


def test_a_cloud_ten_times_larger_is_projected_with_its_extra_points_counted():
    p = pipeline()
    feed_imu(p, -0.02, 0.12)
    big = np.concatenate([spinning_scan()] * 10)
    out = p.add_scan(big, STAMP_NS)
    assert out[0].status == OUTCOME_DESKEWED
    assert out[0].stats.n_points == 16 * 900 and out[0].stats.n_duplicate_cell == 9 * 16 * 900


def test_ranges_are_numpys_norm_bit_for_bit():
    """The projector's range (a hot path) is np.linalg.norm's, bit for bit, at any scale and
    memory layout: the range image, its features and the trajectory do not change with it."""
    from adaptive_lio_sam.core.projection import _ranges

    rng = np.random.default_rng(1)
    for scale in (1e-3, 1.0, 120.0, 1e150):
        xyz = rng.normal(0.0, scale, (5000, 3))
        assert _ranges(xyz).tobytes() == np.linalg.norm(xyz, axis=1).tobytes()
    xyz = np.asfortranarray(rng.normal(size=(100, 3)))
    assert _ranges(xyz).tobytes() == np.linalg.norm(xyz, axis=1).tobytes()


def test_azimuth_columns_are_lio_sams_formula_exactly():
    """The in-place column formula equals LIO-SAM's written out (C++ round: half away from
    zero), on random points, on the origin and on azimuths exactly half-way between columns."""
    from adaptive_lio_sam.core.scan_geometry import azimuth_columns

    def lio_sam(xyz, horizon_scan):
        v = (np.degrees(np.arctan2(xyz[:, 0], xyz[:, 1])) - 90.0) / (360.0 / horizon_scan)
        col = -(np.sign(v) * np.floor(np.abs(v) + 0.5)) + horizon_scan // 2
        return np.where(col >= horizon_scan, col - horizon_scan, col).astype(np.int64)

    rng = np.random.default_rng(2)
    xyz = rng.normal(0.0, 10.0, (5000, 3))
    xyz[:20, :2] = 0.0
    half = np.radians(90.0 - (np.arange(-1800, 1800) + 0.5) * 0.2)
    on_half = np.column_stack([np.sin(half), np.cos(half), np.zeros_like(half)])
    for pts in (xyz, on_half, -on_half):
        for horizon_scan in (1800, 1024):
            assert np.array_equal(azimuth_columns(pts, horizon_scan), lio_sam(pts, horizon_scan))
