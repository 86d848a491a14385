"""MapOptimizer on an analytic scene: ground, four walls and poles, sampled around a sensor that
drives a circle. Features are given directly (pole points as edges, plane points as surfaces)
so that these tests check the mapping logic, not the front end."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.config import Params
from adaptive_lio_sam.core.cloud_info import ScanMeta
from adaptive_lio_sam.core.geometry import pose_from_xyzrpy, pose_inverse, rot_to_rpy, transform_points
from adaptive_lio_sam.core.map_optimization import map_optimizer_from_params
from adaptive_lio_sam.core.mapping_gate import MappingGate
from adaptive_lio_sam.core.pose_graph import covariance_gtsam_to_ros

RNG = np.random.default_rng(7)
POLES = RNG.uniform(-18, 18, size=(40, 2))


def scene_points(center: np.ndarray, rng: np.random.Generator, radius: float = 25.0):
    """World-frame surface and edge points within ``radius`` of ``center``."""
    n = 3000
    ground = np.column_stack([center[:2] + rng.uniform(-radius, radius, (n, 2)), np.zeros(n)])
    walls = []
    for axis, value in ((0, -20.0), (0, 20.0), (1, -20.0), (1, 20.0)):
        w = np.column_stack([rng.uniform(-20, 20, 800), rng.uniform(-20, 20, 800), rng.uniform(0, 4, 800)])
        w[:, axis] = value
        walls.append(w)
    surf = np.concatenate([ground] + walls)
    edges = np.concatenate([np.column_stack([np.full(30, x), np.full(30, y), np.linspace(0.2, 3.5, 30)])
                            for x, y in POLES])
    keep_s = np.linalg.norm(surf[:, :2] - center[:2], axis=1) < radius
    keep_e = np.linalg.norm(edges[:, :2] - center[:2], axis=1) < radius
    def noise(k: int) -> np.ndarray:   # 1 cm sensor noise
        return rng.normal(0, 0.01, (k, 3))

    return surf[keep_s] + noise(keep_s.sum()), edges[keep_e] + noise(keep_e.sum())


def true_pose(t: float) -> np.ndarray:
    # circle of radius 8 m at 1.6 m/s, sensor 1.5 m above the ground, heading along the path
    w = 0.2
    return pose_from_xyzrpy(8 * np.cos(w * t), 8 * np.sin(w * t), 1.5, 0.0, 0.0, w * t + np.pi / 2)


def run(params: Params, duration: float, gps: bool = False):
    opt = map_optimizer_from_params(params)
    rng = np.random.default_rng(1)
    truth, results = [], []
    for k in range(int(duration * 10)):
        t = 0.1 * k
        pose = true_pose(t)
        surf_w, edge_w = scene_points(pose[:3, 3], rng)
        inv = pose_inverse(pose)
        if gps and k % 10 == 0:
            from adaptive_lio_sam.core.geodesy import LocalENU
            from adaptive_lio_sam.core.sensors import GpsFix
            enu = LocalENU(40.0, -74.0, 10.0)
            if opt.gps.enu is None:
                opt.gps.enu = enu  # the datum of this test: the world origin
            lla = enu.to_lla(pose[:3, 3] + rng.normal(0, 0.3, 3))
            opt.add_gps_fix(GpsFix(t, lla[0], lla[1], lla[2], np.diag([0.09, 0.09, 0.25])))
        res = opt.process(t, transform_points(inv, edge_w), transform_points(inv, surf_w), ScanMeta())
        truth.append(pose)
        results.append(res)
    return opt, np.array(truth), results


@pytest.fixture(scope="module")
def circle_run():
    p = Params()
    p.loopClosureEnableFlag = False
    return run(p, 6.0)


def test_trajectory_follows_the_truth(circle_run):
    opt, truth, results = circle_run
    est = np.stack([r.pose for r in results])
    # the map frame is the first pose: compare in that frame
    rel_est = np.einsum("ij,njk->nik", pose_inverse(est[0]), est)
    rel_true = np.einsum("ij,njk->nik", pose_inverse(truth[0]), truth)
    pos_err = np.linalg.norm(rel_est[:, :3, 3] - rel_true[:, :3, 3], axis=1)
    # 1 cm point noise on thousands of points: the registration is good to a few mm; 3 cm
    # leaves room for the first-scan map being built from one noisy scan
    assert pos_err.max() < 0.03, pos_err.max()
    yaw_err = np.abs(rot_to_rpy(np.einsum("nji,njk->nik", rel_true[:, :3, :3], rel_est[:, :3, :3]))).max()
    assert yaw_err < np.radians(0.3)
    assert all(r.registration_status in ("first_scan", "converged", "max_iterations") for r in results)


def test_keyframes_every_metre_and_covariance_grows(circle_run):
    opt, truth, results = circle_run
    kfs = [r for r in results if r.keyframe_index is not None]
    # 9.6 m of path at 1.6 m/s with a keyframe per 1 m (or 0.2 rad of turn: 0.2 rad/s here,
    # so the turn threshold fires each second too): about one per second plus the first
    assert 6 <= len(kfs) <= 12
    tr = [np.trace(r.covariance_ros[:3, :3]) for r in kfs]
    assert all(np.all(np.linalg.eigvalsh(r.covariance_ros) > 0) for r in kfs)
    # odometry-only chain: the latest pose's uncertainty can only grow
    assert all(b >= a - 1e-9 for a, b in zip(tr, tr[1:], strict=False))


def test_mapped_scan_trajectory_matches_cycle_poses(circle_run):
    opt, truth, results = circle_run
    stamps, poses = opt.scan_trajectory()
    assert len(stamps) == len(results)
    assert np.allclose(poses[-1], results[-1].pose, atol=1e-9)


def test_gps_factors_follow_lio_sam_rules():
    p = Params()
    p.loopClosureEnableFlag = False
    opt, truth, results = run(p, 8.0, gps=True)
    used = [r.gps_factor for r in results if r.gps_factor is not None]
    assert used, "the 1e8 translation prior makes the pose variance exceed poseCovThreshold"
    # none before 5 m from the first keyframe, and at least 5 m between used fixes
    first = truth[0][:3, 3]
    for r in results:
        if r.gps_factor is not None:
            assert np.linalg.norm(r.pose[:3, 3] - first) >= 4.5
    pos = np.array([m.enu for m in used])
    assert np.all(np.linalg.norm(np.diff(pos[:, :2], axis=0), axis=1) >= 5.0 - 1e-9)
    assert all(np.all(m.variances >= 1.0) for m in used)  # LIO-SAM floors variances at 1 m^2


def test_gate_opens_on_the_interval_with_jitter_tolerance():
    gate = MappingGate(0.1)
    stamps = (np.arange(20) * 0.0999e9).astype(int)  # a 10 Hz lidar whose clock runs fast
    assert sum(gate.should_run(int(s)) for s in stamps) == 20
    gate = MappingGate(1.0)
    stamps = (np.arange(31) * 0.1e9).astype(int)
    assert sum(gate.should_run(int(s)) for s in stamps) == 4   # t = 0, 1, 2, 3
    assert not gate.set_interval(-1.0) and not gate.set_interval(float("nan"))
    assert gate.interval == 1.0


def test_covariance_conversion_to_ros_order():
    # GTSAM order (rot, trans): give rotation variances 1, 2, 3 and translation 10, 20, 30
    cov = np.diag([1.0, 2.0, 3.0, 10.0, 20.0, 30.0])
    ros = covariance_gtsam_to_ros(cov, np.eye(4))
    assert np.allclose(np.diag(ros), [10, 20, 30, 1, 2, 3])
    # a 90 deg yaw swaps the body x/y variances in the parent frame
    ros = covariance_gtsam_to_ros(cov, pose_from_xyzrpy(0, 0, 0, 0, 0, np.pi / 2))
    assert np.allclose(np.diag(ros), [20, 10, 30, 2, 1, 3])


def test_initial_guess_keeps_the_translation_when_imu_odometry_appears():
    from adaptive_lio_sam.core.geometry import pose_to_xyzrpy
    from adaptive_lio_sam.core.map_optimization import InitialGuess

    def meta(odom_pose=None, yaw=0.0):
        m = ScanMeta(imu_available=True, imu_yaw_init=yaw)
        if odom_pose is not None:
            m.odom_available = True
            (m.initial_guess_x, m.initial_guess_y, m.initial_guess_z, m.initial_guess_roll,
             m.initial_guess_pitch, m.initial_guess_yaw) = pose_to_xyzrpy(odom_pose)
        return m

    guess = InitialGuess(use_imu_heading=True)
    mapped = pose_from_xyzrpy(1.0, 2.0, 0.0, 0, 0, 0.3)       # last mapped pose (map frame)
    incremental = pose_from_xyzrpy(0.5, 0.0, 0.0, 0, 0, 0.1)  # what IMU preintegration got
    # the IMU odometry says the lidar moved 3 m forward since that correction
    odom_now = incremental @ pose_from_xyzrpy(3.0, 0, 0, 0, 0, 0)
    pose, source = guess.predict(mapped, meta(odom_now), incremental)
    assert source == "imu_odometry_from_correction"
    assert np.allclose(pose, mapped @ pose_from_xyzrpy(3.0, 0, 0, 0, 0, 0))
    # LIO-SAM's increments from then on
    odom_next = odom_now @ pose_from_xyzrpy(1.0, 0, 0, 0, 0, 0)
    pose2, source = guess.predict(pose, meta(odom_next), incremental)
    assert source == "imu_odometry" and np.allclose(pose2, pose @ pose_from_xyzrpy(1.0, 0, 0, 0, 0, 0))
    # without IMU odometry: rotation only (the IMU attitude increment), and the next odometry
    # starts from the correction again rather than from a sample of an older integration
    pose3, source = guess.predict(pose2, meta(None, yaw=0.2), incremental)
    assert source == "imu_rotation" and np.allclose(pose3[:3, 3], pose2[:3, 3])
    _, source = guess.predict(pose3, meta(odom_next), incremental)
    assert source == "imu_odometry_from_correction"


def test_too_few_features_keeps_the_prediction_and_says_so():
    p = Params()
    p.loopClosureEnableFlag = False
    opt = map_optimizer_from_params(p)
    rng = np.random.default_rng(3)
    surf, edges = scene_points(true_pose(0.0)[:3, 3], rng)
    inv = pose_inverse(true_pose(0.0))
    opt.process(0.0, transform_points(inv, edges), transform_points(inv, surf), ScanMeta())
    # a scan that sees almost nothing (a sensor covered by dust): 5 edge and 20 surface points
    res = opt.process(0.1, transform_points(inv, edges[:5]), transform_points(inv, surf[:20]), ScanMeta())
    assert res.registration_status == "too_few_features"
    assert np.allclose(res.pose, np.eye(4))   # the prediction (previous pose, no IMU) is kept
    assert opt.n_not_enough_features == 1


def test_loop_closure_on_return_adds_a_loop_factor():
    # the circle returns to its start after 2 pi / 0.2 = 31.4 s, past LIO-SAM's 30 s age limit
    p = Params()
    opt = map_optimizer_from_params(p)
    rng = np.random.default_rng(5)
    loops = []
    for k in range(340):
        t = 0.1 * k
        pose = true_pose(t)
        surf_w, edge_w = scene_points(pose[:3, 3], rng)
        inv = pose_inverse(pose)
        res = opt.process(t, transform_points(inv, edge_w), transform_points(inv, surf_w), ScanMeta())
        loops += res.loops
        if k % 10 == 0:
            opt.detect_loop()   # 1 Hz, as the node does
    opt.close()
    assert loops, "returning to the start within 15 m after 30 s must close a loop"
    lc = loops[0]
    stamps = opt.keyframes.stamps
    assert stamps[lc.index_from] - stamps[lc.index_to] > p.historyKeyframeSearchTimeDiff
    # an accepted loop is a good fit (mean squared distance below the 0.3 m^2 gate by far)
    assert lc.fitness < 0.05
    assert opt.graph.n_loop_factors == len(loops)


def test_first_pose_of_a_six_axis_imu_is_levelled_by_gravity():
    from adaptive_lio_sam.core.map_optimization import InitialGuess

    meta = ScanMeta(imu_available=False, gravity_attitude_available=True, gravity_roll=0.1,
                    gravity_pitch=-0.05)
    pose = InitialGuess(use_imu_heading=True).first_pose(meta)
    assert np.allclose(rot_to_rpy(pose[:3, :3]), [0.1, -0.05, 0.0])
    assert np.allclose(InitialGuess(True).first_pose(ScanMeta()), np.eye(4))


def test_innovation_is_the_correction_of_the_initial_guess(circle_run):
    # ScanMeta() carries no IMU. The second scan's guess is the first pose (no velocity yet), so
    # its correction is the motion between scans (0.16 m, 0.02 rad); from then on the guess is
    # the constant-velocity prediction, exact on this constant-twist circle, so the correction
    # is only the registration's noise
    opt, truth, results = circle_run
    step = pose_inverse(truth[0]) @ truth[1]
    assert results[1].guess_source == "previous_pose"
    assert abs(results[1].innovation_translation - np.linalg.norm(step[:3, 3])) < 0.01
    assert abs(results[1].innovation_rotation - 0.02) < 0.002
    later = results[3:]
    assert all(r.guess_source == "constant_velocity" for r in later)
    assert max(r.innovation_translation for r in later) < 0.01
    assert max(r.innovation_rotation for r in later) < 0.002
    assert results[0].innovation_translation == 0.0


def test_initial_guess_without_imu_odometry_assumes_constant_velocity():
    """An IMU outage: the motion between the last two mapped scans goes on (KISS-ICP's model),
    measured on the incremental poses, so that a loop or GPS correction of the mapped pose
    between them does not enter the prediction; scaled to the new interval, at most 3x."""
    from adaptive_lio_sam.core.geometry import se3_exp
    from adaptive_lio_sam.core.map_optimization import InitialGuess

    xi = np.array([0.0, 0.0, 0.05, 0.15, 0.02, 0.0])      # per 0.1 s: 1.5 m/s, 0.5 rad/s
    inc = [se3_exp(k * xi) for k in range(6)]
    correction = pose_from_xyzrpy(0.3, -0.2, 0.0, 0, 0, 0.02)   # map <- odometry after a loop
    mapped = [correction @ p for p in inc]
    guess = InitialGuess(use_imu_heading=True)
    no_imu = ScanMeta()
    pose, source = guess.predict(mapped[0], no_imu, inc[0], stamp=0.1, last_stamp=0.0)
    assert source == "previous_pose" and np.allclose(pose, mapped[0])   # one pose: no velocity
    pose, source = guess.predict(mapped[1], no_imu, inc[1], stamp=0.2, last_stamp=0.1)
    assert source == "constant_velocity" and np.allclose(pose, mapped[2])
    # twice the interval: twice the motion
    pose, source = guess.predict(mapped[2], no_imu, inc[2], stamp=0.4, last_stamp=0.2)
    assert np.allclose(pose, mapped[4])
    # the interval before was 0.2 s; a 1 s interval would be 5x: capped at 3x
    pose, _ = guess.predict(mapped[4], no_imu, inc[4], stamp=1.4, last_stamp=0.4)
    assert np.allclose(pose, mapped[4] @ se3_exp(6 * xi))
    # the IMU returns (attitude, no IMU odometry yet): its first attitude has nothing to be an
    # increment from (the rotation of the outage is in the mapped pose already)
    imu = ScanMeta(imu_available=True, imu_yaw_init=0.7)
    guess = InitialGuess(use_imu_heading=True)
    guess.predict(mapped[0], no_imu, inc[0], stamp=0.1, last_stamp=0.0)
    _, source = guess.predict(mapped[1], imu, inc[1], stamp=0.2, last_stamp=0.1)
    assert source == "constant_velocity"
    # from then on the IMU turns the pose and the constant velocity moves it
    imu2 = ScanMeta(imu_available=True, imu_yaw_init=0.75)
    pose, source = guess.predict(mapped[2], imu2, inc[2], stamp=0.3, last_stamp=0.2)
    assert source == "imu_rotation+constant_velocity"
    assert np.allclose(rot_to_rpy(pose[:3, :3].T @ mapped[2][:3, :3])[2], -0.05)
    assert np.allclose(pose[:3, 3], (mapped[2] @ se3_exp(xi))[:3, 3])


def test_local_map_cap_bounds_the_map_and_no_cap_changes_nothing():
    # without the recent window the circle's thinned keyframes exceed 3 after a few metres
    p = Params()
    p.loopClosureEnableFlag = False
    p.surroundingKeyframeRecentSeconds = 0.0
    p.surroundingKeyframeMaxCount = 3
    opt, truth, capped = run(p, 6.0)
    sizes = [r.local_map_keyframes for r in capped]
    assert max(sizes) == 3 and all(1 <= n <= 3 for n in sizes[1:])
    est = np.stack([r.pose for r in capped])
    rel_est = np.einsum("ij,njk->nik", pose_inverse(est[0]), est)
    rel_true = np.einsum("ij,njk->nik", pose_inverse(truth[0]), truth)
    assert np.linalg.norm(rel_est[:, :3, 3] - rel_true[:, :3, 3], axis=1).max() < 0.03
    no_cap = []
    for cap in (0, 10 ** 6):
        p.surroundingKeyframeMaxCount = cap
        no_cap.append(run(p, 6.0)[2])
    assert max(r.local_map_keyframes for r in no_cap[0]) > 3
    # a cap that never binds and no cap give the same cycles, bit for bit
    for a, b in zip(*no_cap, strict=True):
        np.testing.assert_array_equal(a.pose, b.pose)
        assert a.local_map_keyframes == b.local_map_keyframes


def _circle_loops(p: Params, scans: int = 340):
    opt = map_optimizer_from_params(p)
    rng = np.random.default_rng(5)
    loops = []
    for k in range(scans):
        pose = true_pose(0.1 * k)
        surf_w, edge_w = scene_points(pose[:3, 3], rng)
        inv = pose_inverse(pose)
        res = opt.process(0.1 * k, transform_points(inv, edge_w), transform_points(inv, surf_w),
                          ScanMeta())
        loops += res.loops
        if k % 10 == 0:
            opt.detect_loop()
    opt.close()
    return opt, loops


def test_loop_spacing_leaves_that_much_path_between_loop_factors():
    p = Params()
    every = _circle_loops(p)[1]
    p.loopClosureMinSpacing = 3.0
    opt, spaced = _circle_loops(p)
    assert len(every) >= 3 and 1 <= len(spaced) < len(every)
    pos = opt.keyframes.positions
    for a, b in zip(spaced, spaced[1:], strict=False):
        path = np.linalg.norm(np.diff(pos[a.index_from:b.index_from + 1], axis=0), axis=1).sum()
        assert path >= 3.0
