"""Sweep motion and per-point deskew: SO(3) gyro integration, moving known points back onto the
world, the IMU/odometry buffers and coverage rules, and the real Newer College scans."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.core.deskew import (
    DESKEW_NONE,
    DESKEW_ROTATION,
    DESKEW_ROTATION_TRANSLATION,
    ImuBuffer,
    PoseBuffer,
    SweepMotion,
    compute_deskew_info,
    deskew_points,
    imu_attitude_at,
    integrate_gyro,
)
from adaptive_lio_sam.core.geometry import make_pose, pose_inverse, rot_to_quat, rpy_to_rot, so3_exp, so3_log
from adaptive_lio_sam.core.sensors import ImuSample

rng = np.random.default_rng(42)
STAMP = 1_700_000_000.0


# ---------------------------------------------------------------------------- helpers
def world_points(n: int = 3000) -> np.ndarray:
    """Points on the walls of a 30 m room around the sensor (any static points would do)."""
    az = rng.uniform(-np.pi, np.pi, n)
    dist = rng.uniform(5.0, 30.0, n)
    return np.stack([dist * np.cos(az), dist * np.sin(az), rng.uniform(-2.0, 4.0, n)], axis=1)


def observe(pw: np.ndarray, times: np.ndarray, pose_at) -> np.ndarray:
    """What a moving sensor measures: each world point in the sensor frame at its own time."""
    poses = np.stack([pose_at(t) for t in times])
    inv = pose_inverse(poses)
    return np.einsum("nij,nj->ni", inv[:, :3, :3], pw) + inv[:, :3, 3]


def twist_pose(w: np.ndarray, v: np.ndarray):
    """Pose at t (relative to t=0) of a constant-rate rotation and constant-velocity translation
    (velocity in the t=0 frame), the deskew model's constant-twist case."""
    return lambda t: make_pose(so3_exp(t * w), t * v)


def imu_buffer(times: np.ndarray, gyr_fn, quat_fn=None) -> ImuBuffer:
    buf = ImuBuffer()
    for t in times:
        q = None if quat_fn is None else quat_fn(t)
        assert buf.add(ImuSample(t, np.array([0.0, 0.0, 9.8]), gyr_fn(t), q))
    return buf


# ---------------------------------------------------------------------------- integration
def test_constant_rate_integrates_to_the_exact_rotation():
    w = np.array([0.3, -1.2, 2.0])
    t = np.arange(0.0, 0.1001, 0.005)
    r = integrate_gyro(t, np.tile(w, (t.size, 1)))
    assert np.allclose(r, so3_exp(t[:, None] * w), atol=1e-13)


def test_linearly_changing_rate_about_one_axis_is_integrated_exactly():
    # angle(t) = w0 t + a t^2 / 2 about a fixed axis: the interval-averaged rate is exact for it
    axis = np.array([1.0, 2.0, -2.0]) / 3.0
    t = np.arange(0.0, 0.1001, 0.005)
    gyr = (1.5 + 20.0 * t)[:, None] * axis
    r = integrate_gyro(t, gyr)
    angle = 1.5 * t + 10.0 * t * t
    assert np.allclose(r, so3_exp(angle[:, None] * axis), atol=1e-12)


def test_integration_of_a_tumbling_rate_converges_at_second_order():
    # rate about moving axes (non-commuting): halving dt must cut the error ~4x (midpoint rule)
    def gyr(t: np.ndarray) -> np.ndarray:
        return np.stack([2.0 * np.sin(9 * t), 3.0 * np.cos(7 * t), 1.0 + 4 * t], axis=-1)

    def final(dt: float) -> np.ndarray:
        t = np.arange(0.0, 0.2 + 1e-12, dt)
        return integrate_gyro(t, gyr(t))[-1]

    reference = final(1e-5)
    e1 = np.linalg.norm(so3_log(final(0.01).T @ reference))
    e2 = np.linalg.norm(so3_log(final(0.005).T @ reference))
    assert 3.0 < e1 / e2 < 5.0
    assert e2 < 1e-4  # 200 Hz over a 0.2 s sweep of 3-5 rad/s: well under a millimetre at 10 m


# ---------------------------------------------------------------------------- deskew geometry
@pytest.mark.parametrize("t_lo,t_hi", [(0.0, 0.1), (-0.1, 0.0), (-0.05, 0.05)])
def test_deskew_with_the_true_twist_recovers_the_world_exactly(t_lo, t_hi):
    # Fast turn (2 rad/s = 115 deg/s) and 3 m/s: raw points are off by up to ~6 m at 30 m.
    # Times of either sign: the reference frame is always the one at t = 0 (the stamp).
    w, v = np.array([0.05, -0.1, 2.0]), np.array([3.0, 0.5, 0.0])
    pw = world_points()
    t = rng.uniform(t_lo, t_hi, pw.shape[0])
    raw = observe(pw, t, twist_pose(w, v))
    assert np.abs(raw - pw).max() > 1.0
    out = deskew_points(raw, t, SweepMotion.from_twist(w, v, t_lo, t_hi))
    assert np.abs(out - pw).max() < 1e-9


def test_deskew_from_sampled_gyro_and_odometry_matches_the_world():
    # 200 Hz gyro of the same constant twist and IMU odometry at 200 Hz: the motion built by
    # compute_deskew_info puts the points back within 1e-6 m (exact model, float rounding only)
    w, v = np.array([0.2, 0.1, -1.5]), np.array([2.0, -1.0, 0.2])
    pose = twist_pose(w, v)
    imu_t = STAMP - 0.02 + np.arange(30) * 0.005
    imu = imu_buffer(imu_t, lambda t: w)
    odom = PoseBuffer()
    odom_pose0 = make_pose(rpy_to_rot(0.0, 0.0, 0.7), [10.0, 5.0, 1.0])  # world pose at the stamp
    for t in imu_t:
        assert odom.add(t, odom_pose0 @ pose(t - STAMP))
    pw = world_points()
    t = rng.uniform(0.0, 0.1, pw.shape[0])
    raw = observe(pw, t, pose)
    info = compute_deskew_info(imu, odom, STAMP, float(t.min()), float(t.max()), max_imu_gap=0.05)
    assert info.mode == DESKEW_ROTATION_TRANSLATION and info.reason == ""
    assert np.allclose(info.initial_guess, odom_pose0, atol=1e-9)
    assert np.abs(deskew_points(raw, t, info.motion) - pw).max() < 1e-6
    # without odometry only the rotation is removed: the 0.1 s x 2.2 m/s translation stays
    rot_only = compute_deskew_info(imu, None, STAMP, float(t.min()), float(t.max()), max_imu_gap=0.05)
    assert rot_only.mode == DESKEW_ROTATION
    err = np.linalg.norm(deskew_points(raw, t, rot_only.motion) - pw, axis=1)
    assert 0.1 < err.max() < 0.25


def test_motion_rebase_and_pose_at_are_consistent():
    w, v = np.array([0.0, 0.4, 1.0]), np.array([1.0, 0.0, 0.0])
    m = SweepMotion.from_twist(w, v, -0.05, 0.05)
    assert np.allclose(m.pose_at(0.0), np.eye(4), atol=1e-12)
    shifted = m.rebased(0.05)
    p = world_points(50)
    t = rng.uniform(-0.05, 0.05, 50)
    # rebasing to t = 0.05 is the same as mapping the deskewed points into the end frame
    expected = (pose_inverse(m.pose_at(0.05)) @ np.c_[m.apply(p, t), np.ones(50)].T).T[:, :3]
    assert np.allclose(shifted.apply(p, t - 0.05), expected, atol=1e-12)


def test_motion_rejects_bad_knots():
    with pytest.raises(ValueError, match="strictly increasing"):
        SweepMotion(np.array([0.0, 0.0]), np.stack([np.eye(3)] * 2))
    with pytest.raises(ValueError, match="K >= 2"):
        SweepMotion(np.array([0.0]), np.eye(3)[None])


def test_deskew_without_motion_is_identity_and_checks_shapes():
    p = world_points(10)
    assert np.array_equal(deskew_points(p, np.zeros(10), None), p)
    with pytest.raises(ValueError, match="10 points but"):
        deskew_points(p, np.zeros(9), SweepMotion.from_twist(np.zeros(3), np.zeros(3), 0, 0.1))


# ---------------------------------------------------------------------------- IMU coverage and attitude
def test_imu_must_cover_the_sweep_without_gaps():
    t_imu = STAMP + np.arange(-2, 22) * 0.005
    imu = imu_buffer(t_imu, lambda t: np.array([0.0, 0.0, 1.0]))
    ok = compute_deskew_info(imu, None, STAMP, 0.0, 0.1, max_imu_gap=0.05)
    assert ok.mode == DESKEW_ROTATION and ok.max_imu_gap == pytest.approx(0.005, abs=1e-6)
    late = compute_deskew_info(imu, None, STAMP, 0.0, 0.2, max_imu_gap=0.05)
    assert late.mode == DESKEW_NONE and late.motion is None and "does not cover" in late.reason
    early = compute_deskew_info(imu, None, STAMP - 0.1, 0.0, 0.1, max_imu_gap=0.05)
    assert early.mode == DESKEW_NONE and "does not cover" in early.reason

    gap = ImuBuffer()
    for t in np.r_[t_imu[:5], t_imu[17:]]:   # 65 ms without IMU in the middle of the sweep
        gap.add(ImuSample(t, np.zeros(3), np.array([0.0, 0.0, 1.0])))
    info = compute_deskew_info(gap, None, STAMP, 0.0, 0.1, max_imu_gap=0.05)
    assert info.mode == DESKEW_NONE and "IMU gap of 0.065 s" in info.reason


def test_attitude_is_slerped_to_the_stamp_and_absent_for_a_six_axis_imu():
    t_imu = STAMP + np.array([-0.01, 0.01, 0.03, 0.05, 0.07, 0.09, 0.11])
    yaw_rate = 1.0
    imu = imu_buffer(t_imu, lambda t: np.array([0.0, 0.0, yaw_rate]),
                     lambda t: rot_to_quat(rpy_to_rot(0.1, -0.05, 0.3 + yaw_rate * (t - STAMP))))
    info = compute_deskew_info(imu, None, STAMP, 0.0, 0.1, max_imu_gap=0.05)
    # the stamp is half-way between two samples: the slerp gives the attitude at the stamp
    assert np.allclose(info.imu_rpy, [0.1, -0.05, 0.3], atol=1e-4)

    six_axis = imu_buffer(t_imu, lambda t: np.array([0.0, 0.0, yaw_rate]))
    info6 = compute_deskew_info(six_axis, None, STAMP, 0.0, 0.1, max_imu_gap=0.05)
    assert info6.imu_rpy is None
    assert info6.mode == DESKEW_ROTATION   # deskew still works from the gyro


def test_attitude_needs_a_sample_near_the_stamp():
    t = np.array([STAMP + 0.5, STAMP + 0.6])
    q = np.tile(rot_to_quat(np.eye(3)), (2, 1))
    assert imu_attitude_at(t, q, STAMP) is None
    assert imu_attitude_at(t, q, STAMP + 0.505) is not None


def test_buffers_reject_time_going_backwards_and_stay_bounded():
    buf = ImuBuffer(capacity=100)
    assert buf.add(ImuSample(1.0, np.zeros(3), np.zeros(3)))
    assert not buf.add(ImuSample(0.9, np.zeros(3), np.zeros(3)))
    assert not buf.add(ImuSample(1.0, np.zeros(3), np.zeros(3)))     # repeated stamp
    assert not buf.add(ImuSample(float("nan"), np.zeros(3), np.zeros(3)))
    assert buf.rejected == 3 and len(buf) == 1
    for k in range(1, 1000):
        assert buf.add(ImuSample(1.0 + k * 0.005, np.zeros(3), np.zeros(3)))
    assert len(buf) <= 100 and buf.last_time == pytest.approx(1.0 + 999 * 0.005)
    assert buf.first_time < 5.8
    buf.discard_before(5.8)
    assert buf.first_time <= 5.8 < buf.first_time + 0.0051   # keeps the sample bracketing 5.8

    odom = PoseBuffer()
    assert odom.add(1.0, np.eye(4)) and not odom.add(0.5, np.eye(4))
    assert odom.pose_at(0.5) is None                 # far from any sample
    assert np.allclose(odom.pose_at(1.005), np.eye(4))  # within LIO-SAM's 0.01 s tolerance


def test_odometry_pose_is_interpolated():
    odom = PoseBuffer()
    odom.add(0.0, make_pose(rpy_to_rot(0, 0, 0.0), [0.0, 0.0, 0.0]))
    odom.add(0.1, make_pose(rpy_to_rot(0, 0, 0.2), [1.0, 2.0, 0.0]))
    mid = odom.pose_at(0.025)
    assert np.allclose(mid[:3, 3], [0.25, 0.5, 0.0])
    assert np.allclose(mid[:3, :3], rpy_to_rot(0, 0, 0.05))


# ---------------------------------------------------------------------------- real data
def _fit_sweep_motion(raw: np.ndarray, ref: np.ndarray, t: np.ndarray, n_knots: int) -> SweepMotion:
    """Least-squares motion, in the deskew model (geodesic rotation, linear translation between
    knots), that maps the raw points onto the reference deskewed ones: M(t) = A T(t), with A
    the fixed transform between the reference's frame and ours (the reference deskews to its
    own frame, here rotated ~180 deg in yaw)."""
    from scipy.optimize import least_squares
    from scipy.sparse import lil_matrix

    ca, cb = raw.mean(0), ref.mean(0)
    u, _, vt = np.linalg.svd((raw - ca).T @ (ref - cb))
    r0 = vt.T @ np.diag([1, 1, np.sign(np.linalg.det(vt.T @ u.T))]) @ u.T
    t0 = cb - r0 @ ca
    knots = np.linspace(t.min(), t.max(), n_knots)
    seg = np.clip(np.searchsorted(knots, t, "right") - 1, 0, n_knots - 2)
    # each point depends on the 2 knots around its time: a sparse Jacobian keeps the fit fast
    sparsity = lil_matrix((3 * t.size, 6 * n_knots), dtype=int)
    rows = np.repeat(np.arange(3 * t.size), 12)
    cols = (6 * np.stack([seg, seg + 1], 1)[:, :, None] + np.arange(6)).reshape(t.size, 12)
    sparsity[rows, np.repeat(cols, 3, axis=0).ravel()] = 1

    def motion(x: np.ndarray) -> SweepMotion:
        x = x.reshape(n_knots, 6)
        return SweepMotion(knots, so3_exp(x[:, :3]) @ r0, x[:, 3:] + t0)

    sol = least_squares(lambda x: (motion(x).apply(raw, t) - ref).ravel(), np.zeros(6 * n_knots),
                        loss="soft_l1", f_scale=0.05, x_scale=0.1, jac_sparsity=sparsity)
    return motion(sol.x)


@pytest.mark.realdata
@pytest.mark.parametrize("scan", ["00", "01", "02"])
def test_newer_college_raw_points_deskew_onto_the_reference(shared_data, scan):
    d = shared_data("newer_college_deskew")
    raw = np.fromfile(d / f"raw_{scan}.bin", np.float32).reshape(-1, 3).astype(float)
    ref = np.fromfile(d / f"deskewed_{scan}.bin", np.float32).reshape(-1, 3).astype(float)
    t = np.fromfile(d / f"times_{scan}.bin", np.float32).astype(float)
    assert raw.shape == ref.shape and t.shape == (raw.shape[0],)
    # Motion fitted on every 10th point, judged on the other 90 %: 11 knots (10 ms apart, a
    # 100 Hz IMU's rotation track) of the deskew model
    fit = np.arange(t.size) % 10 == 0
    fitted = _fit_sweep_motion(raw[fit], ref[fit], t[fit], n_knots=11)
    to_ours = np.linalg.inv(fitted.pose_at(0.0))   # reference frame -> our frame at t = 0
    ref_ours = ref @ to_ours[:3, :3].T + to_ours[:3, 3]
    ours = deskew_points(raw[~fit], t[~fit], fitted.rebased(0.0))
    err = np.linalg.norm(ours - ref_ours[~fit], axis=1)
    # Raw points, even after the best single rigid alignment to the reference, are off by
    # 0.36-1.27 m on average (a 3-9 deg turn over the sweep at 24 m mean range).
    ca, cb = raw.mean(0), ref_ours.mean(0)
    u, _, vt = np.linalg.svd((raw - ca).T @ (ref_ours - cb))
    r = vt.T @ np.diag([1, 1, np.sign(np.linalg.det(vt.T @ u.T))]) @ u.T
    raw_err = np.linalg.norm(raw @ r.T + (cb - r @ ca) - ref_ours, axis=1)
    print(f"scan {scan}: deskewed mean {err.mean() * 100:.2f} cm, p90 {np.percentile(err, 90) * 100:.2f} cm; "
          f"raw (rigidly aligned) mean {raw_err.mean() * 100:.1f} cm")
    # "a few centimetres": 3 cm mean / 6 cm p90 held out. Achieved 0.13 / 0.35 / 1.5 cm mean;
    # scan 02 turns fastest (~90 deg/s) and the reference's own motion model differs from a
    # 10 ms piecewise-constant rate, which leaves its p90 near 4 cm.
    assert err.mean() < 0.03 and np.percentile(err, 90) < 0.06
    assert raw_err.mean() > 10 * err.mean() and raw_err.mean() > 0.3


def test_gravity_gives_roll_and_pitch_of_a_sensor_at_rest():
    from adaptive_lio_sam.core.deskew import gravity_roll_pitch
    from adaptive_lio_sam.core.geometry import rpy_to_rot

    for roll, pitch in ((0.0, 0.0), (0.2, -0.1), (-0.5, 0.4), (1.0, 0.3)):
        r = rpy_to_rot(roll, pitch, 0.7)          # yaw is not observable from gravity
        f = r.T @ np.array([0.0, 0.0, 9.81])      # gravity reaction in the sensor frame
        assert np.allclose(gravity_roll_pitch(f), (roll, pitch), atol=1e-12)


def test_in_place_deskew_is_the_textbook_formula_bit_for_bit():
    """SweepMotion.apply evaluates Rodrigues and the knot interpolation in place (the front
    end's hot path); it must give exactly the plain expressions it replaced: R_seg exp(f w) p
    + t0 + f (t1 - t0), with the small-angle series or the trigonometric form."""
    from adaptive_lio_sam.core.deskew import _SERIES_MAX_ANGLE
    from adaptive_lio_sam.core.geometry import so3_exp

    rng = np.random.default_rng(5)
    for spread in (0.01, 0.5):                   # series branch, then sin / cos branch
        times = np.sort(rng.uniform(-0.1, 0.1, 12))
        rot = so3_exp(rng.normal(0.0, spread, (12, 3)))
        trans = rng.normal(0.0, 1.0, (12, 3))
        motion = SweepMotion(times, rot, trans)
        xyz = rng.normal(0.0, 10.0, (4000, 3))
        t = rng.uniform(-0.12, 0.12, 4000)
        seg = np.clip(np.searchsorted(times, t, side="right") - 1, 0, times.shape[0] - 2)
        frac = np.clip((t - times[seg]) / (times[seg + 1] - times[seg]), 0.0, 1.0)
        w = motion._segment_rotvec[seg] * frac[:, None]
        wx, wy, wz = w[:, 0], w[:, 1], w[:, 2]
        px, py, pz = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        theta2 = wx * wx + wy * wy + wz * wz
        if theta2.max() < _SERIES_MAX_ANGLE ** 2:
            a = 1.0 - theta2 * (1.0 / 6.0 - theta2 / 120.0)
            b = 0.5 - theta2 * (1.0 / 24.0 - theta2 / 720.0)
        else:
            small = theta2 < 1e-12                 # points at a knot (frac 0)
            theta = np.sqrt(np.where(small, 1.0, theta2))
            a = np.where(small, 1.0 - theta2 / 6.0, np.sin(theta) / theta)
            b = np.where(small, 0.5 - theta2 / 24.0, (1.0 - np.cos(theta)) / (theta * theta))
        cx, cy, cz = wy * pz - wz * py, wz * px - wx * pz, wx * py - wy * px
        q = (px + a * cx + b * (wy * cz - wz * cy), py + a * cy + b * (wz * cx - wx * cz),
             pz + a * cz + b * (wx * cy - wy * cx))
        r = rot[seg]
        want = np.empty_like(xyz)
        for i in range(3):
            want[:, i] = r[:, i, 0] * q[0] + r[:, i, 1] * q[1] + r[:, i, 2] * q[2]
        want += trans[seg] + frac[:, None] * (trans[seg + 1] - trans[seg])
        assert motion.apply(xyz, t).tobytes() == want.tobytes()


def test_pose_at_of_one_segment_is_the_batched_result():
    """pose_at before the motion's per-segment rotation vectors exist computes only its own
    segment's (a rebased motion needs no other): the same numbers as from the whole batch."""
    from adaptive_lio_sam.core.geometry import so3_exp

    rng = np.random.default_rng(11)
    for spread in (0.001, 0.05, 1.0):
        times = np.cumsum(rng.uniform(0.001, 0.01, 25)) - 0.05
        rot = so3_exp(rng.normal(0.0, spread, (25, 3)))
        trans = rng.normal(0.0, 1.0, (25, 3))
        for t in rng.uniform(times[0] - 0.01, times[-1] + 0.01, 20):
            lazy, batched = SweepMotion(times, rot, trans), SweepMotion(times, rot, trans)
            assert batched._segment_rotvec.shape == (24, 3)     # the whole batch, first
            assert lazy.pose_at(t).tobytes() == batched.pose_at(t).tobytes()
