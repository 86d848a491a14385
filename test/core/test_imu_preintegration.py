"""IMU preintegration against exact IMU from known motions, and against a real IMU with a
reference trajectory."""
from __future__ import annotations

import gtsam
import numpy as np
import pytest

from adaptive_lio_sam.config import Params
from adaptive_lio_sam.core.geometry import make_pose, quat_to_rot, so3_log
from adaptive_lio_sam.core.imu_noise import NoiseAdapter
from adaptive_lio_sam.core.imu_preintegration import (
    ImuInputError,
    ImuOdometry,
    ImuPreintegrator,
    NavStateEstimate,
    TransformFusion,
    get_imu_preintegrator,
)

G = 9.81
IMU_DT = 0.005          # 200 Hz
IMU_OFFSET = 0.0013     # IMU stamps not aligned with the lidar's: samples straddle corrections
LIDAR_DT = 0.1          # 10 Hz lidar odometry
LIDAR_LATENCY = 0.05    # the odometry of a scan arrives after the IMU up to 50 ms later
# A circle of radius 4 m at 2 m/s, turning at 0.5 rad/s
OMEGA = np.array([0.0, 0.0, 0.5])
VELOCITY = np.array([2.0, 0.0, 0.0])
# GTSAM integrates each sample with the rotation at its start: for a constant body acceleration
# a (here the centripetal |w x v| = 1 m/s^2) that is a specific-force error of
# eps = |a| |w| dt / 2 = 1.25e-3 m/s^2, which the graph absorbs into a tilt of eps / g.
EPS = 1.0 * 0.5 * IMU_DT / 2


def lidar_noise_params(**kw) -> dict:
    p = Params()
    args = dict(gravity=G, acc_noise=p.imuAccNoise, gyr_noise=p.imuGyrNoise,
                acc_bias_walk=p.imuAccBiasN, gyr_bias_walk=p.imuGyrBiasN)
    args.update(kw)
    return args


class Simulation:
    """Exact IMU (with an optional constant bias) of gtsam's ConstantTwistScenario, fed to an
    estimator together with the true lidar poses as lidar odometry."""

    def __init__(self, est: ImuPreintegrator, *, imu_in_lidar=(0.0, 0.0, 0.0),
                 acc_bias=(0.0, 0.0, 0.0), gyr_bias=(0.0, 0.0, 0.0)) -> None:
        self.est = est
        self.scenario = gtsam.ConstantTwistScenario(OMEGA, VELOCITY)
        self.runner = gtsam.ScenarioRunner(self.scenario, gtsam.PreintegrationParams.MakeSharedU(G),
                                           IMU_DT, gtsam.imuBias.ConstantBias())
        self.lever = np.asarray(imu_in_lidar, dtype=float)
        self.acc_bias = np.asarray(acc_bias, dtype=float)
        self.gyr_bias = np.asarray(gyr_bias, dtype=float)
        self.next_imu = 0
        self.imu_gap: tuple[float, float] | None = None   # no IMU in [start, end)
        self.outputs: list[ImuOdometry] = []
        self.results = []

    def lidar_pose(self, t: float) -> np.ndarray:
        return self.scenario.pose(t).matrix() @ make_pose(np.eye(3), -self.lever)

    def lidar_twist(self, t: float) -> np.ndarray:
        rot = self.scenario.pose(t).rotation().matrix()
        v = self.scenario.velocity_n(t) + rot @ np.cross(OMEGA, -self.lever)
        return np.concatenate([rot.T @ v, OMEGA])

    def feed_imu_until(self, t_end: float) -> None:
        while (t := self.next_imu * IMU_DT + IMU_OFFSET) <= t_end:
            if self.imu_gap is not None and self.imu_gap[0] <= t < self.imu_gap[1]:
                self.next_imu += 1
                continue
            acc = self.runner.actualSpecificForce(t) + self.acc_bias
            gyr = self.runner.actualAngularVelocity(t) + self.gyr_bias
            out = self.est.add_imu(t, acc, gyr)
            if out is not None:
                self.outputs.append(out)
            self.next_imu += 1

    def run(self, t0: float, t1: float, pose_override=None, degenerate_at=()) -> None:
        for k in range(int(round(t0 / LIDAR_DT)), int(round(t1 / LIDAR_DT))):
            t = k * LIDAR_DT
            self.feed_imu_until(t + LIDAR_LATENCY)
            pose = self.lidar_pose(t) if pose_override is None else pose_override(t, self.lidar_pose(t))
            self.results.append((t, self.est.add_lidar_odometry(
                t, pose, degenerate=any(abs(t - d) < 1e-9 for d in degenerate_at))))

    def errors(self, t_from: float, t_to: float = np.inf) -> np.ndarray:
        """Per IMU output after t_from: position (m), rotation (rad), velocity (m/s) and
        angular-rate (rad/s) errors against the truth."""
        rows = []
        for o in self.outputs:
            if not (t_from <= o.t < t_to):
                continue
            truth = self.lidar_pose(o.t)
            twist = o.body_twist() - self.lidar_twist(o.t)
            rows.append((np.linalg.norm(o.pose[:3, 3] - truth[:3, 3]),
                         np.linalg.norm(so3_log(o.pose[:3, :3].T @ truth[:3, :3])),
                         np.linalg.norm(twist[:3]), np.linalg.norm(twist[3:])))
        assert rows, f"no IMU odometry between {t_from} and {t_to} s"
        return np.array(rows)


def test_predicts_the_pose_between_corrections_from_exact_imu() -> None:
    # A lever arm between lidar and IMU: applied in the wrong direction, the IMU's centripetal
    # acceleration would not match the lidar poses (|w|^2 |r| = 0.09 m/s^2, 70 eps).
    lever = (0.3, -0.2, 0.1)
    est = ImuPreintegrator(**lidar_noise_params(imu_in_lidar=lever))
    sim = Simulation(est, imu_in_lidar=lever)
    sim.run(0.0, 20.0)
    statuses = [r.status for _, r in sim.results]
    assert statuses[0] == "initialized" and set(statuses[1:]) == {"corrected"}
    # 200 corrections: the graph was rebuilt from its marginals (every 100 keys) on the way
    assert est.stats["graph_resets"] >= 1
    # One IMU odometry per IMU sample from the first optimized correction on
    first_ready = sim.outputs[0].t
    assert first_ready == pytest.approx(LIDAR_DT + LIDAR_LATENCY, abs=IMU_DT)
    assert len(sim.outputs) == sum(1 for k in range(sim.next_imu) if k * IMU_DT + IMU_OFFSET >= first_ready)

    # After 1 s (the velocity is learnt from the corrections; it starts at 0 with a loose prior):
    # the only error left is GTSAM's integration error eps, absorbed into a tilt of eps/g
    # (1.3e-4 rad) and a velocity / position offset over the ~1 s the pose priors (0.1 m) cannot
    # resolve (eps * 1 s, eps * (1 s)^2 / 2 ~ 1 mm). The bounds are ~2-3x those. A sample lost
    # or counted twice at a correction would cost |v| dt = 10 mm; a wrong gyro or frame sign
    # |w| 0.15 s = 0.07 rad.
    err = sim.errors(1.0)
    assert err[:, 0].max() < 3e-3, f"position error {err[:, 0].max():.2e} m"
    assert err[:, 1].max() < 3 * EPS / G, f"rotation error {err[:, 1].max():.2e} rad"
    assert err[:, 2].max() < 4 * EPS * 1.0, f"velocity error {err[:, 2].max():.2e} m/s"
    # the angular rate carries the estimated gyro bias: a few 1e-5 rad/s here
    assert err[:, 3].max() < 2e-4, f"angular-rate error {err[:, 3].max():.2e} rad/s"


@pytest.mark.parametrize("t_end, samples_past_end", [(0.1, 1), (0.1013, 0), (0.099, 0)])
def test_propagation_integrates_exactly_the_requested_span(t_end: float, samples_past_end: int) -> None:
    # The IMU factors and the IMU-rate odometry cut the samples at the correction times; with
    # stamps 1.3 ms off the lidar's a sample straddles both ends. Over 0.1 s GTSAM's own error
    # for this motion is 6e-6 m (eps * t^2 / 2); a span off by the 3.7 ms of a straddling sample
    # would be |v| 3.7 ms = 7 mm off. At t_end = 0.099 s the samples end at 0.0963 s: the newest
    # is held to t_end. At 0.1013 s a sample ends exactly at t_end.
    est = ImuPreintegrator(**lidar_noise_params())
    sim = Simulation(est)
    times = np.arange(0, 30) * IMU_DT + IMU_OFFSET
    times = times[: np.searchsorted(times, t_end, side="right") + samples_past_end]
    acc = np.array([sim.runner.actualSpecificForce(t) for t in times])
    gyr = np.array([sim.runner.actualAngularVelocity(t) for t in times])
    start = sim.scenario.navState(0.0)
    state = NavStateEstimate(0.0, start.pose().matrix(), np.asarray(start.velocity()),
                             np.zeros(3), np.zeros(3))
    end = est.propagate(state, times, acc, gyr, t_end)
    truth = sim.scenario.pose(t_end).matrix()
    assert np.linalg.norm(end.pose[:3, 3] - truth[:3, 3]) < 2e-5
    assert np.linalg.norm(end.velocity - sim.scenario.velocity_n(t_end)) < 5e-4  # 4 eps * 0.1 s


def test_estimates_an_injected_constant_bias() -> None:
    acc_bias = np.array([0.05, -0.03, 0.08])
    gyr_bias = np.array([0.01, -0.005, 0.008])
    # A bias prior of 1 (m/s^2, rad/s) says "unknown": LIO-SAM's 1e-3 assumes a calibrated IMU
    # and holds a bias 80x its sigma back for minutes (see the README).
    est = ImuPreintegrator(**lidar_noise_params(prior_bias_sigma=1.0))
    sim = Simulation(est, acc_bias=acc_bias, gyr_bias=gyr_bias)
    sim.run(0.0, 6.0)
    after = [r.state for t, r in sim.results if t >= 3.0]
    # From 3 s on the estimate sits within 3 mm/s^2 of the truth: the estimate absorbs GTSAM's
    # integration error (eps = 1.25e-3 m/s^2 along body x, see the top), and the bound is 2.4 eps,
    # 30x below the injected bias. Gyro within 1e-4 rad/s (the rotation priors resolve it to
    # ~1e-5 rad/s here), 100x below the injected bias.
    acc_err = max(np.linalg.norm(s.acc_bias - acc_bias) for s in after)
    gyr_err = max(np.linalg.norm(s.gyr_bias - gyr_bias) for s in after)
    assert acc_err < 3e-3, f"acc bias error {acc_err:.2e} m/s^2 after 3 s"
    assert gyr_err < 1e-4, f"gyro bias error {gyr_err:.2e} rad/s after 3 s"
    # and the IMU odometry is as good as without a bias (same bound as above)
    assert sim.errors(3.0)[:, 0].max() < 3e-3


def test_a_bias_no_imu_has_resets_with_the_reason() -> None:
    # 2 m/s^2 of accelerometer bias: the estimate follows it and passes LIO-SAM's limit of 1
    est = ImuPreintegrator(**lidar_noise_params(prior_bias_sigma=10.0))
    sim = Simulation(est, acc_bias=(0.0, 0.0, 2.0))
    sim.run(0.0, 3.0)
    resets = [r for _, r in sim.results if r.status == "reset"]
    assert resets, "no reset although the estimated bias exceeds 1 m/s^2"
    assert "large bias" in resets[0].message and "extrinsic" in resets[0].message


def test_a_lidar_jump_resets_with_the_reason_and_the_estimator_recovers() -> None:
    est = get_imu_preintegrator(Params(imuGravity=G, extrinsicTrans=[0.0, 0.0, 0.0]).validate())
    sim = Simulation(est)
    # one scan-to-map result 5 m off (50 m/s implied), then the true poses again
    sim.run(0.0, 8.0, pose_override=lambda t, pose: pose + np.pad([[5.0], [0], [0]], ((0, 1), (3, 0)))
            if abs(t - 3.0) < 1e-9 else pose)
    by_time = {round(t, 1): r for t, r in sim.results}
    reset = by_time[3.0]
    assert reset.status == "reset"
    # the message says what happened and what usually causes it
    for words in ("jumped 5.", "m/s > 30", "extrinsic", "starts while", "IMU rate", "dropped"):
        assert words in reset.message, f"{words!r} missing from: {reset.message}"
    assert est.stats["failure_resets"] == 1
    # the next lidar odometry re-initializes, the one after is optimized again
    assert by_time[3.1].status == "initialized" and by_time[3.2].status == "corrected"
    # no IMU odometry while the estimate is invalid: from the reset (handled with the IMU up to
    # 3.05 s in) until the next optimized correction (handled at 3.25 s)
    assert not [o for o in sim.outputs if 3.0 + LIDAR_LATENCY < o.t <= 3.2 + LIDAR_LATENCY]
    # recovered: 1 s after the re-initialization, the same bound as the exactness test
    assert sim.errors(4.1)[:, 0].max() < 3e-3


def test_an_imu_outage_stops_the_odometry_and_re_initializes_once() -> None:
    """No IMU for 3 s while the sensor moves: the corrections during the outage are counted
    and skipped (one message, for the first), no IMU odometry is made up over the gap, and when
    the IMU returns the graph re-initializes once, keeping the bias of before, so that the
    odometry is good again at once."""
    est = ImuPreintegrator(**lidar_noise_params())
    sim = Simulation(est)
    sim.imu_gap = (5.0, 8.0)
    sim.run(0.0, 11.0)
    by_time = {round(t, 1): r for t, r in sim.results}
    outage = [(t, r) for t, r in sim.results if r.status == "imu_outage"]
    # the first correction whose newest IMU is more than 0.1 s old (4.9963 s at 5.1 s), up to
    # the last before the IMU returns (handled with the IMU up to t + 50 ms)
    assert [round(t, 1) for t, _ in outage] == [round(5.1 + 0.1 * k, 1) for k in range(29)]
    assert [bool(r.message) for _, r in outage] == [True] + [False] * 28
    assert "IMU outage" in outage[0][1].message
    assert est.stats["imu_outages"] == 1 and est.stats["corrections_without_imu"] == 28
    back = by_time[8.0]
    # the samples around the gap are at 4.9963 and 8.0013 s
    assert back.status == "initialized" and "after an IMU outage of 3.01 s" in back.message
    assert est.stats["initializations"] == 2 and est.stats["failure_resets"] == 0
    assert {r.status for t, r in sim.results if t > 8.05} == {"corrected"}
    # nothing between the outage and the first optimized correction after it (8.1 s, handled
    # at 8.15 s): no odometry over the gap
    assert not [o for o in sim.outputs if 5.0 < o.t <= 8.1 + LIDAR_LATENCY - 1e-9]
    # good at once: one optimized correction after the re-initialization gives the velocity
    # (0.4 mm/s off here, 25 mm/s with a 1 m/s prior on the lidar's chord velocity)
    first = sim.errors(8.1 + LIDAR_LATENCY, 8.5)
    assert first[:, 2].max() < 5e-3, f"velocity error {first[:, 2].max():.3f} m/s"
    assert first[:, 0].max() < 1e-3, f"position error {first[:, 0].max():.3f} m"
    # and as good as before the outage 1 s later (the bound of the exactness test)
    assert sim.errors(9.1)[:, 0].max() < 3e-3


def test_a_short_imu_gap_is_bridged_without_re_initializing() -> None:
    """Three lost samples (20 ms) are held over, as LIO-SAM does: no outage, no reset."""
    est = ImuPreintegrator(**lidar_noise_params())
    sim = Simulation(est)
    sim.imu_gap = (3.02, 3.04)
    sim.run(0.0, 5.0)
    assert {r.status for _, r in sim.results[1:]} == {"corrected"}
    assert est.stats["imu_outages"] == 0 and est.stats["initializations"] == 1


def test_a_degenerate_scan_is_trusted_less() -> None:
    # The same 0.3 m error in one lidar pose, once flagged degenerate (pose.covariance[0] == 1)
    offsets = {}
    for degenerate in (False, True):
        est = ImuPreintegrator(**lidar_noise_params())
        sim = Simulation(est)
        sim.run(0.0, 3.1, pose_override=lambda t, pose: pose + np.pad([[0.0], [0.3], [0]], ((0, 1), (3, 0)))
                if abs(t - 3.0) < 1e-9 else pose, degenerate_at=(3.0,) if degenerate else ())
        t, last = sim.results[-1]
        assert t == pytest.approx(3.0) and last.status == "corrected"
        offsets[degenerate] = np.linalg.norm(last.state.pose[:3, 3] - sim.scenario.pose(t).translation())
    assert est.stats["degenerate_corrections"] == 1
    # correctionNoise2 (1 m, 1 rad) against correctionNoise (0.1 m): 100x less information, so
    # the pull towards the wrong pose is at least 10x smaller (it is ~100x)
    assert offsets[True] < offsets[False] / 10, offsets


def test_degenerate_corrections_from_the_start_do_not_reset() -> None:
    # A street where every scan match is degenerate along the road: 10 Hz corrections with the
    # loose (1 m, 1 rad) priors from the first one on. With GTSAM's default Cholesky every
    # correction after the initialization failed ("Indeterminate linear system": 25 resets in
    # 5 s here, 35 in the first 8 s of a synthetic urban bag); QR solves them.
    est = ImuPreintegrator(**lidar_noise_params())
    sim = Simulation(est)
    sim.run(0.0, 5.0, degenerate_at=[k * LIDAR_DT for k in range(1, 50)])
    assert est.stats["failure_resets"] == 0
    assert {r.status for _, r in sim.results[1:]} == {"corrected"}
    assert sim.errors(2.0)[:, 0].max() < 0.05


def test_rejects_bad_input_with_clear_errors() -> None:
    est = ImuPreintegrator(**lidar_noise_params())
    est.add_imu(1.0, [0, 0, G], [0, 0, 0])
    with pytest.raises(ImuInputError, match="not after the previous one"):
        est.add_imu(0.99, [0, 0, G], [0, 0, 0])
    with pytest.raises(ImuInputError, match="not after the previous one"):
        est.add_imu(1.0, [0, 0, G], [0, 0, 0])
    with pytest.raises(ImuInputError, match="non-finite"):
        est.add_imu(1.01, [np.nan, 0, G], [0, 0, 0])
    assert est.stats["imu_rejected"] == 3
    est.add_imu(1.01, [0, 0, G], [0, 0, 0])  # the stream goes on after a rejection
    assert est.stats["imu_samples"] == 2

    assert est.add_lidar_odometry(1.0, np.eye(4)).status == "initialized"
    with pytest.raises(ImuInputError, match="not after the previous one"):
        est.add_lidar_odometry(1.0, np.eye(4))
    bad_rotation = np.eye(4)
    bad_rotation[0, 0] = 2.0
    with pytest.raises(ImuInputError, match="not orthonormal"):
        est.add_lidar_odometry(1.1, bad_rotation)
    with pytest.raises(ImuInputError, match="finite 4x4"):
        est.add_lidar_odometry(1.2, np.full((4, 4), np.nan))
    # the IMU stopped at 1.01 s: a correction at 1.5 s is an IMU outage, and says so
    res = est.add_lidar_odometry(1.5, np.eye(4))
    assert res.status == "imu_outage" and "IMU outage" in res.message and "0.490 s" in res.message
    assert est.state is None and not est.ready

    with pytest.raises(ValueError, match="acc_noise"):
        ImuPreintegrator(**lidar_noise_params(acc_noise=-1.0))


def test_lidar_odometry_before_any_imu_waits() -> None:
    est = ImuPreintegrator(**lidar_noise_params())
    assert est.add_lidar_odometry(0.0, np.eye(4)).status == "waiting_for_imu"
    assert est.state is None and not est.ready


def _odom(t: float, x: float, y: float = 0.0) -> ImuOdometry:
    return ImuOdometry(t, make_pose(np.eye(3), [x, y, 0.0]), np.zeros(3), np.zeros(3))


def test_transform_fusion_composes_the_mapping_pose_with_the_imu_increment() -> None:
    fusion = TransformFusion()
    assert fusion.add(_odom(0.0, 0.0)) is None  # no mapping odometry yet
    # the mapping odometry differs from the IMU odometry by a loop-closure correction
    correction = make_pose(quat_to_rot(np.array([0.0, 0.0, np.sin(0.2), np.cos(0.2)])), [1.0, -2.0, 0.5])
    for k in range(1, 6):
        fusion.add(_odom(0.01 * k, 0.01 * k))
    # at a time between two IMU odometries: the increment starts at the interpolated pose
    fusion.set_lidar_odometry(0.025, correction @ _odom(0.025, 0.025).pose)
    for k in range(6, 20):
        fused = fusion.add(_odom(0.01 * k, 0.01 * k))
        np.testing.assert_allclose(fused, correction @ _odom(0.01 * k, 0.01 * k).pose, atol=1e-12)


def test_transform_fusion_rebase_removes_the_correction_jump() -> None:
    fusion = TransformFusion()
    for k in range(10):
        fusion.add(_odom(0.01 * k, 0.01 * k))  # propagated from the old state
    # a correction at 0.05 s moves the IMU odometry 0.1 m sideways (re-propagated from there)
    fusion.rebase([_odom(0.01 * k, 0.01 * k, 0.1) for k in range(5, 10)])
    fusion.set_lidar_odometry(0.05, _odom(0.05, 0.05, 0.1).pose)
    fused = fusion.add(_odom(0.1, 0.1, 0.1))
    # without the rebase the increment would contain the 0.1 m jump
    np.testing.assert_allclose(fused, _odom(0.1, 0.1, 0.1).pose, atol=1e-12)


# --------------------------------------------------------------------------------------------
# Real data: 6-axis IMU at 100 Hz with a 10 Hz reference trajectory of the IMU frame
# --------------------------------------------------------------------------------------------
@pytest.mark.realdata
def test_real_imu_bias_estimation_improves_one_second_predictions(shared_data) -> None:
    folder = shared_data("imu_continuous")
    imu = np.loadtxt(folder / "imu.txt")
    ref = np.loadtxt(folder / "traj.txt")
    ref_poses = make_pose(quat_to_rot(ref[:, 4:8]), ref[:, 1:4])
    # Noise settings for this IMU, measured on the data itself (not tuned on the result):
    # - white noises: LIO-SAM's; this gyro agrees with the reference's rates to 6e-4 rad/s rms
    #   at 10 Hz (below the 1.6e-3/sqrt(Hz) model), the accelerometer to 0.02 m/s^2 over 0.2 s;
    # - bias random walks: the accelerometer's body-frame residual against the reference wanders
    #   by +-0.02 m/s^2 between 40 s segments, ~3e-3 m/s^2/sqrt(s), 50x LIO-SAM's MicroStrain
    #   value (with that value the estimate cannot follow it and the state lags by 7 cm);
    # - bias prior 0.1: the bias is unknown at the start;
    # - correction noise 0.01 rad / 0.02 m: the reference is smooth to well below 1 mm (its
    #   second differences match the accelerometer to 0.02 m/s^2), far better than the
    #   scan-to-map results LIO-SAM's 0.05 rad / 0.1 m describe.
    est = ImuPreintegrator(gravity=9.81, acc_noise=Params().imuAccNoise, gyr_noise=Params().imuGyrNoise,
                           acc_bias_walk=3e-3, gyr_bias_walk=1e-4, prior_bias_sigma=0.1,
                           correction_sigmas=(0.01, 0.01, 0.01, 0.02, 0.02, 0.02))
    warm_up = 20.0  # s of corrections before the first window
    j = 0
    pos_err = {False: [], True: []}
    rot_err = {False: [], True: []}
    for k in range(len(ref) - 10):
        t = ref[k, 0]
        while j < len(imu) and imu[j, 0] <= t + 0.05:
            est.add_imu(imu[j, 0], imu[j, 1:4], imu[j, 4:7])
            j += 1
        state = est.add_lidar_odometry(t, ref_poses[k]).state
        if state is None or t - ref[0, 0] < warm_up or k % 10:
            continue
        # one window per second: IMU only from the estimated state to 1 s later
        window = (imu[:, 0] > t) & (imu[:, 0] <= ref[k + 10, 0] + 1e-6)
        truth = np.linalg.inv(ref_poses[k]) @ ref_poses[k + 10]
        for zero_bias in (False, True):
            end = est.propagate(state, imu[window, 0], imu[window, 1:4], imu[window, 4:7],
                                ref[k + 10, 0], zero_bias=zero_bias)
            motion = np.linalg.inv(state.pose) @ end.pose  # the predicted motion over 1 s
            pos_err[zero_bias].append(np.linalg.norm(motion[:3, 3] - truth[:3, 3]))
            rot_err[zero_bias].append(np.linalg.norm(so3_log(motion[:3, :3].T @ truth[:3, :3])))
    est_p, zero_p = np.array(pos_err[False]), np.array(pos_err[True])
    est_r, zero_r = np.array(rot_err[False]), np.array(rot_err[True])
    assert len(est_p) > 200  # 217 one-second windows over 237 s
    # Expected 1 s position error: the accelerometer's white noise alone gives
    # 4e-3 * (1 s)^1.5 / sqrt(3) = 2.3 mm per axis, plus the velocity estimate's error (a few
    # mm/s) and the bias wander within a window (0.5 * 3e-3 * 1 s^2 = 1.5 mm): ~1 cm. Achieved:
    # median 0.9 cm, p90 1.6 cm. A missed bias (zero) gives a median of 1.6 cm: the bound on the
    # median sits between the two.
    assert np.median(est_p) < 0.013, f"median 1 s position error {np.median(est_p):.4f} m"
    assert np.percentile(est_p, 90) < 0.025, f"p90 1 s position error {np.percentile(est_p, 90):.4f} m"
    # with the biases forced to zero it is clearly worse (achieved: +75 % on the median)
    assert np.median(zero_p) > 1.4 * np.median(est_p), (np.median(zero_p), np.median(est_p))
    # Rotation over 1 s: 0.5 mrad median, the gyro's noise; the bound is LIO-SAM's gyro noise
    # model over 1 s (1.6 mrad). This gyro's bias (~5e-5 rad/s, 0.05 mrad per second) is 10x
    # below that noise, so zeroing it changes the rotation error by less than 10 %.
    assert np.median(est_r) < 1.6e-3 and np.percentile(est_r, 90) < 3.2e-3
    assert abs(np.median(zero_r) - np.median(est_r)) < 0.1 * np.median(est_r)


def test_single_rotation_quaternion_matches_the_batch_path() -> None:
    # geometry.rot_to_quat has a scalar path for one matrix (IMU-rate messages call it twice per
    # IMU sample); it must give the batch path's quaternion, including at the branch switches
    from adaptive_lio_sam.core import geometry

    rng = np.random.default_rng(3)
    rots = geometry.so3_exp(rng.normal(size=(2000, 3)) * 2.0)
    special = [np.eye(3), np.diag([1.0, -1, -1]), np.diag([-1.0, 1, -1]), np.diag([-1.0, -1, 1]),
               geometry.so3_exp(np.array([0.0, np.pi / np.sqrt(2), np.pi / np.sqrt(2)]))]
    rots = np.concatenate([rots, np.stack(special)])
    one_by_one = np.stack([geometry.rot_to_quat(r) for r in rots])
    np.testing.assert_allclose(one_by_one, geometry.rot_to_quat(rots), atol=1e-15)


def test_odometry_thinning_keeps_the_same_stamps_whatever_sample_it_starts_at():
    """At 50 Hz from a 200 Hz IMU: the first stamp of each 20 ms bin. Starting one, two or three
    samples later (a correction that reached the node a message late) gives the same stamps
    from the next bin on; a phase counted from the first sample shifted every later stamp."""
    from adaptive_lio_sam.core.imu_preintegration import OdometryThinning

    stamps = 1_700_000_000_000_000_000 + np.arange(400) * 5_000_000
    runs = []
    for start in range(4):
        thin = OdometryThinning(50.0)
        runs.append([int(s) for s in stamps[start:] if thin.keep(int(s))])
    later = [r[1:] for r in runs]
    assert all(r == later[0] for r in later)
    assert np.all(np.diff(later[0]) == 20_000_000) and later[0][0] % 20_000_000 == 0
    keep_all = OdometryThinning(0.0)
    assert all(keep_all.keep(int(s)) for s in stamps[:10])


def test_the_correction_sigmas_of_the_parameters_set_how_far_a_lidar_pose_pulls() -> None:
    # the same 0.3 m error in one lidar pose: a tighter correction sigma pulls the estimate
    # further towards it (the parameters reach the estimator through get_imu_preintegrator)
    offsets = {}
    for sigma in (0.1, 0.02):
        params = Params()
        params.imu_preintegration.correction_translation_sigma = sigma
        ref = get_imu_preintegrator(params)
        est = ImuPreintegrator(**lidar_noise_params(
            correction_sigmas=tuple(ref._correction_noise.sigmas())))
        sim = Simulation(est)
        sim.run(0.0, 3.1, pose_override=lambda t, pose: pose + np.pad([[0.0], [0.3], [0]], ((0, 1), (3, 0)))
                if abs(t - 3.0) < 1e-9 else pose)
        t, last = sim.results[-1]
        assert t == pytest.approx(3.0) and last.status == "corrected"
        offsets[sigma] = np.linalg.norm(last.state.pose[:3, 3] - sim.scenario.pose(t).translation())
    # (measured 6.2 cm at 0.1 m, 8.1 cm at 0.02 m: the tighter earlier corrections also made
    # the state more certain, so the pull grows less than the sigma shrinks); equal offsets
    # would mean the parameter never reached the estimator
    assert offsets[0.02] > offsets[0.1] + 0.01, offsets


def noisy_imu_run(noise_scale: float, *, seed: int = 0,
                  duration: float = 50.0) -> tuple[np.ndarray, ImuPreintegrator]:
    """The circle of :class:`Simulation` with white IMU noise ``noise_scale`` times the
    configured (LIO-SAM's) sigmas and lidar poses with the noise of their correction sigmas
    (1 mm / 1 mrad, so that the IMU's share of the innovation shows), corrected every 0.25 s
    with the noise estimation on (its default window and gain; cap 1000: not the limit here).
    Returns the variance factor after each correction and the estimator."""
    rng = np.random.default_rng(seed)
    p, sigma, period = Params(), 1e-3, 0.25
    adapter = NoiseAdapter(max_factor=1000.0)
    est = ImuPreintegrator(**lidar_noise_params(correction_sigmas=(sigma,) * 6,
                                                noise_adapter=adapter))
    sim = Simulation(est)
    acc_sigma = noise_scale * p.imuAccNoise / np.sqrt(IMU_DT)
    gyr_sigma = noise_scale * p.imuGyrNoise / np.sqrt(IMU_DT)
    factors = []
    for k in range(int(duration / period)):
        t = k * period
        while (ti := sim.next_imu * IMU_DT + IMU_OFFSET) <= t + LIDAR_LATENCY:
            est.add_imu(ti, sim.runner.actualSpecificForce(ti) + rng.normal(0, acc_sigma, 3),
                        sim.runner.actualAngularVelocity(ti) + rng.normal(0, gyr_sigma, 3))
            sim.next_imu += 1
        pose = sim.scenario.pose(t).compose(gtsam.Pose3.Expmap(rng.normal(0, sigma, 6))).matrix()
        assert est.add_lidar_odometry(t, pose).status in ("initialized", "corrected")
        factors.append(adapter.factor)
    return np.array(factors), est


def test_noise_estimation_finds_a_ten_times_noisier_imu() -> None:
    # true sigmas 10x the configured: the factor on variance should reach ~100. Measured on
    # seeds 0-4: final 84-114, geometric mean over the second half 90-113 (the state the
    # prediction starts from is only as certain as the factor of its time: 220-460 early)
    factors, est = noisy_imu_run(10.0)
    half = factors[len(factors) // 2:]
    assert 60.0 < factors[-1] < 160.0, factors[-1]
    assert 70.0 < np.exp(np.log(half).mean()) < 150.0, half
    adapter = est.noise_adapter
    # at the estimated factor the innovations are consistent with their predicted covariance
    for block in (slice(0, 3), slice(3, 6)):
        assert 0.6 < adapter.mean_nis(adapter.factor, block) < 1.4
    # with the configured noises they were not (~20 per dof, here clipped at NIS_CLIP = 4)
    assert adapter.mean_nis(1.0) > 3.0
    assert est.stats["imu_noise_factor"] == adapter.factor
    assert est.stats["imu_noise_observations"] == len(factors) - 3   # from the third correction


def test_noise_estimation_keeps_an_imu_that_matches_its_noise_model() -> None:
    # measured on seeds 0-4: 1.0 all the way (inflate only: never below 1; the 3-sigma test on
    # the window's mean keeps sampling noise from inflating it: with a 2-sigma test, up to 6)
    factors, est = noisy_imu_run(1.0)
    assert factors.min() == 1.0 and factors.max() < 1.5, factors.max()
    assert 0.6 < est.noise_adapter.mean_nis(1.0) < 1.4


def test_one_wild_correction_barely_moves_the_noise_factor() -> None:
    # consistent innovations, and once one 500 sigmas off (a registration failure): the
    # window's largest NIS is left out of its mean (only clipped at NIS_CLIP, it moved the
    # factor up to 3.7 on this seed with a 20-correction window). (In the estimator
    # such a correction also corrupts the state the next ones are predicted from: their
    # innovations are large too, and then the factor does grow.)
    rng = np.random.default_rng(1)
    adapter = NoiseAdapter()
    cov_unit, cov_fixed = np.eye(6) * 1e-6, np.eye(6) * 1e-4
    for k in range(200):
        residual = rng.normal(0, np.sqrt(1e-6 + 1e-4), 6) * (500.0 if k == 100 else 1.0)
        adapter.observe(residual, cov_unit, cov_fixed)
        assert adapter.factor < 1.5, (k, adapter.factor)


def test_noise_estimation_is_on_by_default_and_its_parameters_reach_it() -> None:
    est = get_imu_preintegrator(Params())
    assert est.noise_adapter is not None and est.stats["imu_noise_factor"] == 1.0
    params = Params()
    ip = params.imu_preintegration
    ip.adapt_noise_window, ip.adapt_noise_max_factor = 20, 30.0
    adapter = get_imu_preintegrator(params).noise_adapter
    assert (adapter.window, adapter.max_factor, adapter.gain) == (20, 30.0, ip.adapt_noise_gain)
    ip.adapt_noise = False
    off = get_imu_preintegrator(params)
    assert off.noise_adapter is None and "imu_noise_factor" not in off.stats


@pytest.mark.parametrize("kwargs, match", [
    ({"window": 1}, r"window = 1: must be an integer >= 2"),
    ({"max_factor": 0.5}, r"max_factor = 0.5: must be >= 1"),
    ({"max_factor": float("inf")}, r"max_factor = inf"),
    ({"gain": 0.0}, r"gain = 0.0: must be in \(0, 1\]"),
    ({"gain": 1.5}, r"gain = 1.5"),
])
def test_noise_adapter_refuses_invalid_parameters(kwargs, match) -> None:
    with pytest.raises(ValueError, match=match):
        NoiseAdapter(**kwargs)
