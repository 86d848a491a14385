"""IMU preintegration: velocity and IMU biases from preintegrated IMU factors between lidar
odometry poses, and IMU-rate odometry from the latest estimate (LIO-SAM's imuPreintegration).

A small GTSAM graph per correction ``k`` holds the pose ``X(k)``, velocity ``V(k)`` and bias
``B(k)`` of the IMU at the time of a lidar odometry; an :class:`gtsam.ImuFactor` links ``k-1``
to ``k``, a bias random-walk factor links ``B(k-1)`` to ``B(k)``, and a pose prior pins ``X(k)``
to the lidar pose. iSAM2 solves it incrementally; every ``reset_interval`` keys the graph is
rebuilt with the marginals of the last state as priors, so that it stays small.

Frames: the IMU samples given to this module are already rotated into the lidar axes (see
``core/imu_frame.py``, LIO-SAM's imuConverter), so that the "IMU frame" of the graph has the
lidar's axes and the IMU's origin: ``T_odom_imu = T_odom_lidar @ Trans(extrinsicTrans)``, as
LIO-SAM composes ``lidar2Imu``. Gravity is along -z of the odometry frame (MakeSharedU), so the
odometry frame must be gravity-aligned, as LIO-SAM's mapping makes it.

Timing: an IMU sample at ``t_i`` holds over ``(t_{i-1}, t_i]`` (the convention of LIO-SAM's
``dt = t_i - t_{i-1}``). Unlike LIO-SAM, a sample that straddles a correction time is split at
it, so that each IMU factor spans exactly the time between its two lidar poses and no sample is
lost or counted twice.

LIO-SAM's transform fusion (:class:`TransformFusion`) and the thinning of the incremental IMU
odometry are in ``core/transform_fusion.py``, re-exported here.
"""
from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from gtsam.symbol_shorthand import B, V, X

from .geometry import make_pose, skew
from .imu_noise import NoiseAdapter, joint_covariance, prediction_innovation, preintegration_params
from .transform_fusion import OdometryThinning, TransformFusion
from .zero_velocity import RestDetector

if TYPE_CHECKING:
    from ..config import Params

__all__ = [
    "ImuInputError",
    "ImuOdometry",
    "NavStateEstimate",
    "CorrectionResult",
    "ImuPreintegrator",
    "TransformFusion",
    "OdometryThinning",
    "get_imu_preintegrator",
    "RESET_CAUSES",
]

# Said with every failure reset: what makes the estimate blow up in practice (LIO-SAM issues).
RESET_CAUSES = (
    "usual causes: wrong extrinsicRot / extrinsicRPY / extrinsicTrans (the IMU axes do not match "
    "the lidar's), a bag that starts while the sensor is moving, a low or irregular IMU rate, or "
    "IMU / odometry messages dropped because a bag is replayed faster than the pipeline runs"
)


class ImuInputError(ValueError):
    """An IMU sample or a lidar odometry was rejected; the message says why and what to do."""


@dataclass
class ImuOdometry:
    """IMU-rate odometry of the lidar at time ``t``.

    ``pose`` is ``T_odom_lidar`` (4x4); ``velocity`` is the lidar origin's velocity in the
    odometry frame; ``angular_velocity`` is the bias-corrected rate in the lidar axes.
    """

    t: float
    pose: np.ndarray
    velocity: np.ndarray
    angular_velocity: np.ndarray

    def body_twist(self) -> np.ndarray:
        """(vx, vy, vz, wx, wy, wz) in the lidar frame, as nav_msgs/Odometry defines the twist."""
        return np.concatenate([self.pose[:3, :3].T @ self.velocity, self.angular_velocity])


@dataclass
class NavStateEstimate:
    """The estimated IMU state at time ``t``: ``pose`` is ``T_odom_imu`` (lidar axes, IMU
    origin), ``velocity`` in the odometry frame, biases in the (lidar-axes) IMU frame."""

    t: float
    pose: np.ndarray
    velocity: np.ndarray
    acc_bias: np.ndarray
    gyr_bias: np.ndarray


@dataclass
class CorrectionResult:
    """What one lidar odometry did to the estimator.

    ``status``: ``"initialized"`` (graph started at this pose), ``"corrected"`` (optimized),
    ``"reset"`` (failure detected: the next lidar odometry re-initializes; ``message`` says why),
    ``"imu_outage"`` (no recent IMU: nothing done until the IMU returns; ``message`` only for
    the first lidar odometry of an outage) or ``"waiting_for_imu"`` (no IMU yet, nothing done).
    ``imu_odometry`` is the IMU-rate odometry re-propagated from the new state over the IMU
    received after the correction time (its first element is the state at the correction time
    itself).
    """

    status: str
    message: str = ""
    state: NavStateEstimate | None = None
    imu_odometry: list[ImuOdometry] = field(default_factory=list)


@dataclass
class _Sample:
    t_prev: float  # time of the sample before (-inf for the first): this one holds since then
    t: float
    acc: np.ndarray
    gyr: np.ndarray


def _pose3(t: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(t, dtype=float))


def _bias(acc: np.ndarray, gyr: np.ndarray) -> gtsam.imuBias.ConstantBias:
    return gtsam.imuBias.ConstantBias(np.asarray(acc, dtype=float), np.asarray(gyr, dtype=float))


class ImuPreintegrator:
    """LIO-SAM's IMU preintegration graph and IMU-rate integrator, without ROS.

    Feed IMU samples in time order with :meth:`add_imu` (lidar axes; see the module doc) and
    lidar odometry with :meth:`add_lidar_odometry`. All noise values are LIO-SAM's; sigmas are
    per sqrt(Hz) for the white noises and random walks, as in its params.yaml.
    """

    def __init__(
        self,
        *,
        gravity: float,
        acc_noise: float,
        gyr_noise: float,
        acc_bias_walk: float,
        gyr_bias_walk: float,
        imu_in_lidar: Sequence[float] = (0.0, 0.0, 0.0),
        integration_sigma: float = 1e-4,
        prior_pose_sigmas: Sequence[float] = (1e-2,) * 6,
        prior_velocity_sigma: float = 1e4,
        prior_bias_sigma: float | Sequence[float] = 1e-3,
        correction_sigmas: Sequence[float] = (0.05, 0.05, 0.05, 0.1, 0.1, 0.1),
        degenerate_correction_sigmas: Sequence[float] = (1.0,) * 6,
        reset_interval: int = 100,
        max_speed: float = 30.0,
        max_bias_norm: float = 1.0,
        max_imu_gap: float = 0.1,
        outage_gap: float = 0.5,
        buffer_duration: float = 10.0,
        noise_adapter: NoiseAdapter | None = None,
        rest_detector: RestDetector | None = None,
        zero_velocity_sigma: float = 0.01,
    ) -> None:
        """Sigmas of poses are (roll, pitch, yaw in rad, x, y, z in m), GTSAM's Pose3 order.

        ``max_imu_gap`` (s): a larger gap between IMU samples is counted in :attr:`stats`, and an
        IMU stream that ends more than this before a correction re-initializes the graph.
        ``outage_gap`` (s): a longer gap is an IMU outage: the IMU-rate odometry stops (holding
        one sample over it would be garbage), lidar odometry during it is counted and skipped,
        and the graph re-initializes once when the IMU returns (keeping the bias estimate).
        ``buffer_duration`` (s): IMU kept while no lidar odometry arrives.
        ``noise_adapter``: estimate a factor on the four IMU noises online from the innovations
        of the corrections (``core/imu_noise.py``); None keeps the configured noises.
        ``prior_bias_sigma``: one sigma for the initial biases or (accelerometer, gyroscope).
        ``rest_detector``: states it finds at rest get a zero-velocity prior of
        ``zero_velocity_sigma`` m/s (``core/zero_velocity.py``); None: never, as LIO-SAM.
        """
        for name, value in (("gravity", gravity), ("acc_noise", acc_noise),
                            ("gyr_noise", gyr_noise), ("acc_bias_walk", acc_bias_walk),
                            ("gyr_bias_walk", gyr_bias_walk), ("max_imu_gap", max_imu_gap),
                            ("outage_gap", outage_gap),
                            ("buffer_duration", buffer_duration)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} = {value!r}: must be a positive number")
        if reset_interval < 2:
            raise ValueError(f"reset_interval = {reset_interval}: must be >= 2 keys")
        self._noise = (gravity, acc_noise, gyr_noise, integration_sigma)
        self.noise_adapter = noise_adapter
        self._noise_factor = 1.0
        self._pim_params = preintegration_params(*self._noise, 1.0)
        self._prior_pose_noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(prior_pose_sigmas, float))
        self._prior_vel_noise = gtsam.noiseModel.Isotropic.Sigma(3, prior_velocity_sigma)
        acc_b, gyr_b = np.broadcast_to(np.asarray(prior_bias_sigma, float), (2,))
        self._prior_bias_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([acc_b] * 3 + [gyr_b] * 3))
        self.rest_detector = rest_detector
        self._zero_velocity_noise = gtsam.noiseModel.Isotropic.Sigma(3, zero_velocity_sigma)
        self._correction_var = np.asarray(correction_sigmas, float) ** 2
        self._correction_noise = gtsam.noiseModel.Diagonal.Sigmas(np.asarray(correction_sigmas, float))
        self._degenerate_noise = gtsam.noiseModel.Diagonal.Sigmas(
            np.asarray(degenerate_correction_sigmas, float))
        self._bias_walk = np.array([acc_bias_walk] * 3 + [gyr_bias_walk] * 3)
        self._imu_in_lidar = np.asarray(imu_in_lidar, dtype=float).reshape(3)
        self._lidar_to_imu = make_pose(np.eye(3), self._imu_in_lidar)
        self._imu_to_lidar = make_pose(np.eye(3), -self._imu_in_lidar)
        self.reset_interval = int(reset_interval)
        self.max_speed = float(max_speed)
        self.max_bias_norm = float(max_bias_norm)
        self.max_imu_gap = float(max_imu_gap)
        self.outage_gap = max(float(outage_gap), self.max_imu_gap)
        self.buffer_duration = float(buffer_duration)

        self._buffer: deque[_Sample] = deque()
        self._last_imu_t = -math.inf
        self._last_sample: _Sample | None = None
        self._last_correction_t = -math.inf
        self._pim_imu = gtsam.PreintegratedImuMeasurements(self._pim_params, gtsam.imuBias.ConstantBias())
        self._isam: gtsam.ISAM2 | None = None
        self._key = 0
        self._initialized = False
        self._ready = False
        self._state: gtsam.NavState | None = None
        self._bias_est = gtsam.imuBias.ConstantBias()
        self._state_t = -math.inf
        self._last_lidar_pose = np.eye(4)
        # IMU outage: the newest IMU time when it began (None: no outage)
        self._outage_since: float | None = None
        self._since_init = 0   # corrections since the last initialization (velocity learnt)
        self.stats: dict[str, int | float] = {
            "imu_samples": 0, "imu_rejected": 0, "imu_gaps": 0, "corrections": 0,
            "initializations": 0, "failure_resets": 0, "graph_resets": 0,
            "lidar_rejected": 0, "degenerate_corrections": 0,
            "imu_outages": 0, "corrections_without_imu": 0, "zero_velocity_priors": 0,
        }
        if noise_adapter is not None:
            self.stats.update(noise_adapter.summary())

    # ------------------------------------------------------------------ state
    @property
    def ready(self) -> bool:
        """True once one correction was optimized (LIO-SAM's doneFirstOpt): before it the
        velocity is unknown and no IMU odometry is produced."""
        return self._ready

    @property
    def state(self) -> NavStateEstimate | None:
        """The optimized state at the last correction, or None before initialization."""
        if self._state is None or not self._initialized:
            return None
        return NavStateEstimate(
            t=self._state_t, pose=self._state.pose().matrix(),
            velocity=np.asarray(self._state.velocity(), dtype=float).copy(),
            acc_bias=np.asarray(self._bias_est.accelerometer(), dtype=float).copy(),
            gyr_bias=np.asarray(self._bias_est.gyroscope(), dtype=float).copy())

    # ------------------------------------------------------------------ IMU
    def add_imu(self, t: float, acc: np.ndarray, gyr: np.ndarray) -> ImuOdometry | None:
        """Buffer one IMU sample (m/s^2 and rad/s in the lidar axes) and, once :attr:`ready`,
        return the IMU-rate odometry at ``t``. Raises ImuInputError for a sample whose time
        does not increase or whose values are not finite (the sample is dropped and counted)."""
        acc = np.asarray(acc, dtype=float).reshape(3)
        gyr = np.asarray(gyr, dtype=float).reshape(3)
        t = float(t)
        if not (math.isfinite(t) and np.isfinite(acc).all() and np.isfinite(gyr).all()):
            self.stats["imu_rejected"] += 1
            raise ImuInputError(f"IMU sample at t={t!r} has non-finite values (acc {acc}, gyro "
                                f"{gyr}): dropped; check the IMU driver")
        if t <= self._last_imu_t:
            self.stats["imu_rejected"] += 1
            raise ImuInputError(
                f"IMU sample at t={t:.6f} is not after the previous one at {self._last_imu_t:.6f} "
                f"({t - self._last_imu_t:+.6f} s): dropped. Out-of-order or repeated IMU stamps "
                "come from a driver without hardware stamps, a bag played twice, or a clock jump")
        gap = t - self._last_imu_t
        if gap > self.max_imu_gap and math.isfinite(self._last_imu_t):
            self.stats["imu_gaps"] += 1
            if gap > self.outage_gap and self._initialized:
                # too long to bridge by holding this sample: stop the IMU-rate odometry; the
                # next lidar odometry re-initializes the graph
                self._begin_outage(self._last_imu_t)
        sample = _Sample(self._last_imu_t, t, acc, gyr)
        self._last_imu_t = t
        self._last_sample = sample
        self.stats["imu_samples"] += 1
        self._buffer.append(sample)
        while self._buffer and self._buffer[0].t < t - self.buffer_duration:
            self._buffer.popleft()
        if not self._ready or t <= self._state_t:
            return None
        self._pim_imu.integrateMeasurement(acc, gyr, t - max(sample.t_prev, self._state_t))
        return self._odometry(t, self._pim_imu.predict(self._state, self._bias_est), gyr)

    # ------------------------------------------------------------------ lidar odometry
    def add_lidar_odometry(self, t: float, pose: np.ndarray, *,
                           degenerate: bool = False) -> CorrectionResult:
        """Correct the estimate with the lidar pose ``T_odom_lidar`` (4x4) at time ``t``.

        ``degenerate`` marks a degenerate scan-to-map result (LIO-SAM: pose.covariance[0] == 1):
        its pose gets the loose correction noise. Raises ImuInputError for a time that does not
        increase or a pose that is not a finite rigid transform."""
        t = float(t)
        pose = np.asarray(pose, dtype=float)
        self._check_pose(t, pose)
        if self._last_sample is None:
            return CorrectionResult("waiting_for_imu", "no IMU received yet")
        imu_pose = pose @ self._lidar_to_imu
        if self._last_imu_t < t - self.max_imu_gap:
            # the IMU stream stopped (or lags): nothing to correct until it returns
            first = self._outage_since is None
            if first:
                self._begin_outage(self._last_imu_t)
            else:
                self.stats["corrections_without_imu"] += 1
            return CorrectionResult("imu_outage", (
                f"IMU outage: the newest IMU ({self._last_imu_t:.3f}) is {t - self._last_imu_t:.3f} s "
                f"older than the lidar odometry ({t:.3f}); mapping goes on without IMU and IMU "
                "preintegration re-initializes once the IMU returns") if first else "")
        if self._outage_since is not None:
            since = self._outage_since
            self._outage_since = None
            return self._initialize(t, imu_pose, (
                f"re-initialized after an IMU outage of {self._samples_after(since):.2f} s "
                f"(no IMU from t={since:.3f}); lidar odometry skipped meanwhile: "
                f"{self.stats['corrections_without_imu']} so far"), bias=self._bias_est)
        if not self._initialized:
            return self._initialize(t, imu_pose, "")
        if t - self._state_t > self.buffer_duration:
            return self._initialize(t, imu_pose, (
                f"re-initialized: no lidar odometry for {t - self._state_t:.1f} s "
                f"(> {self.buffer_duration:.0f} s of IMU kept)"))

        # LIO-SAM only checks the optimized speed, which tight IMU factors keep low when one
        # lidar pose jumps; the jump itself is the clearer symptom
        jump = float(np.linalg.norm(pose[:3, 3] - self._last_lidar_pose[:3, 3]))
        implied_speed = jump / (t - self._state_t)
        if implied_speed > self.max_speed:
            return self._failure(
                f"lidar odometry jumped {jump:.2f} m in {t - self._state_t:.3f} s (implies "
                f"{implied_speed:.1f} m/s > {self.max_speed:g} m/s)")

        if self._key >= self.reset_interval:
            self._restart_graph_from_marginals()

        # 1. IMU factor over exactly (previous correction, this correction], bias random walk,
        #    pose prior from the lidar
        pim = gtsam.PreintegratedImuMeasurements(self._pim_params, self._bias_est)
        self._integrate_span(pim, self._state_t, t)
        k = self._key
        graph = gtsam.NonlinearFactorGraph()
        graph.add(gtsam.ImuFactor(X(k - 1), V(k - 1), X(k), V(k), B(k - 1), pim))
        graph.add(gtsam.BetweenFactorConstantBias(
            B(k - 1), B(k), gtsam.imuBias.ConstantBias(),
            gtsam.noiseModel.Diagonal.Sigmas(
                math.sqrt(pim.deltaTij() * self._noise_factor) * self._bias_walk)))
        if degenerate:
            self.stats["degenerate_corrections"] += 1
        graph.add(gtsam.PriorFactorPose3(X(k), _pose3(imu_pose),
                                         self._degenerate_noise if degenerate else self._correction_noise))
        if self.rest_detector is not None:
            for key in self.rest_detector.observe(t, pose, k, degenerate):
                graph.add(gtsam.PriorFactorVector(V(key), np.zeros(3), self._zero_velocity_noise))
                self.stats["zero_velocity_priors"] += 1
        predicted = pim.predict(self._state, self._bias_est)
        if self.noise_adapter is not None and not degenerate and self._since_init >= 2:
            self._observe_innovation(pim, predicted, imu_pose)
        values = gtsam.Values()
        values.insert(X(k), predicted.pose())
        values.insert(V(k), predicted.velocity())
        values.insert(B(k), self._bias_est)
        try:
            self._isam.update(graph, values)
            self._isam.update()
            result = self._isam.calculateEstimate()
        except RuntimeError as exc:  # gtsam's IndeterminantLinearSystemException and kin
            return self._failure(f"the optimization failed ({exc})")
        state = gtsam.NavState(result.atPose3(X(k)), result.atVector(V(k)))
        bias = result.atConstantBias(B(k))

        # 2. failure detection as LIO-SAM: a speed or a bias no IMU of this kind can have
        speed = float(np.linalg.norm(state.velocity()))
        acc_b = float(np.linalg.norm(bias.accelerometer()))
        gyr_b = float(np.linalg.norm(bias.gyroscope()))
        if not math.isfinite(speed) or speed > self.max_speed:
            return self._failure(f"large velocity: estimated speed {speed:.1f} m/s > {self.max_speed:g} m/s")
        if not (acc_b <= self.max_bias_norm and gyr_b <= self.max_bias_norm):
            return self._failure(f"large bias: |acc bias| {acc_b:.3f} m/s^2, |gyro bias| {gyr_b:.3f} "
                                 f"rad/s (limit {self.max_bias_norm:g})")
        self._set_state(t, state, bias)
        self._last_lidar_pose = pose
        self._key += 1
        self._since_init += 1
        self._ready = True
        self.stats["corrections"] += 1
        return CorrectionResult("corrected", "", self.state, self._repropagate())

    # ------------------------------------------------------------------ prediction
    def propagate(self, state: NavStateEstimate, times: np.ndarray, acc: np.ndarray,
                  gyr: np.ndarray, t_end: float, *, zero_bias: bool = False) -> NavStateEstimate:
        """Predict ``state`` forward to ``t_end`` with IMU only (samples (N,), (N, 3), (N, 3)
        in time order, the first holding since ``state.t``), with the state's biases or with
        zero biases. The same integration as the estimator's; used to evaluate it."""
        acc_b = np.zeros(3) if zero_bias else state.acc_bias
        gyr_b = np.zeros(3) if zero_bias else state.gyr_bias
        bias = _bias(acc_b, gyr_b)
        pim = gtsam.PreintegratedImuMeasurements(self._pim_params, bias)
        times = np.asarray(times, dtype=float)
        samples = [_Sample(tp, tt, a, w) for tp, tt, a, w in zip(
            np.concatenate([[-math.inf], times[:-1]]), times, np.asarray(acc, float),
            np.asarray(gyr, float), strict=True)]
        self._integrate_span(pim, state.t, t_end, samples)
        out = pim.predict(gtsam.NavState(_pose3(state.pose), np.asarray(state.velocity, float)), bias)
        return NavStateEstimate(t_end, out.pose().matrix(), np.asarray(out.velocity(), float),
                                np.asarray(acc_b, float), np.asarray(gyr_b, float))

    # ------------------------------------------------------------------ internals
    def _observe_innovation(self, pim: gtsam.PreintegratedImuMeasurements,
                            predicted: gtsam.NavState, imu_pose: np.ndarray) -> None:
        """Give the noise adapter this correction's innovation and its predicted covariance
        (:func:`prediction_innovation`); a new factor scales the next IMU factors' noise."""
        k = self._key - 1
        start_cov = joint_covariance(self._isam, (X(k), V(k), B(k)))
        residual, cov, start = prediction_innovation(pim, self._state, self._bias_est, predicted,
                                                     imu_pose, start_cov)
        factor = self.noise_adapter.observe(residual, cov / self._noise_factor,
                                            start + np.diag(self._correction_var))
        self.stats.update(self.noise_adapter.summary())
        if factor != self._noise_factor:
            self._noise_factor = factor
            self._pim_params = preintegration_params(*self._noise, factor)

    def _check_pose(self, t: float, pose: np.ndarray) -> None:
        problem = ""
        if pose.shape != (4, 4) or not np.isfinite(pose).all() or not math.isfinite(t):
            problem = "is not a finite 4x4 pose"
        elif (np.abs(pose[:3, :3].T @ pose[:3, :3] - np.eye(3)).max() > 1e-3
              or np.linalg.det(pose[:3, :3]) < 0):
            problem = "has a rotation that is not orthonormal (unnormalized quaternion?)"
        elif t <= self._last_correction_t:
            problem = (f"is not after the previous one at {self._last_correction_t:.6f} "
                       "(out-of-order odometry, a bag played twice, or a clock jump)")
        if problem:
            self.stats["lidar_rejected"] += 1
            raise ImuInputError(f"lidar odometry at t={t!r} {problem}: ignored")
        self._last_correction_t = t

    def _integrate_span(self, pim: gtsam.PreintegratedImuMeasurements, t0: float, t1: float,
                        samples: Sequence[_Sample] | None = None) -> None:
        """Integrate the part of each sample's hold interval inside (t0, t1]; the newest
        sample is held past its time when the samples end before t1."""
        samples = self._buffer if samples is None else samples
        last = None
        for s in samples:
            if s.t_prev >= t1:
                break
            dt = min(s.t, t1) - max(s.t_prev, t0)
            if dt > 0:
                pim.integrateMeasurement(s.acc, s.gyr, dt)
            last = s
        if last is None:
            last = self._last_sample if samples is self._buffer else None
        if last is not None and last.t < t1:
            dt = t1 - max(last.t, t0)
            if dt > 0:
                pim.integrateMeasurement(last.acc, last.gyr, dt)

    def _drop_samples_until(self, t: float) -> None:
        while self._buffer and self._buffer[0].t <= t:
            self._buffer.popleft()

    def _set_state(self, t: float, state: gtsam.NavState, bias: gtsam.imuBias.ConstantBias) -> None:
        self._state = state
        self._bias_est = bias
        self._state_t = t

    def _new_isam(self) -> gtsam.ISAM2:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(0.1)
        params.relinearizeSkip = 1
        # QR, as the pose graph: with GTSAM 4.3's default Cholesky, 10 Hz corrections of
        # degenerate scans (pose priors of 1 m / 1 rad beside tight IMU factors) right after an
        # initialization raised "Indeterminate linear system" at every correction: 35 resets in
        # the first 8 s of a synthetic urban bag, and the pose stood still while the car moved
        params.setFactorization("QR")
        return gtsam.ISAM2(params)

    def _begin_outage(self, last_imu_t: float) -> None:
        self._outage_since = last_imu_t
        self._initialized = False
        self._ready = False
        self.stats["imu_outages"] += 1

    def _samples_after(self, since: float) -> float:
        """Length of the IMU gap that began at ``since``: up to the first sample after it."""
        later = [s.t for s in self._buffer if s.t > since]
        return (min(later) if later else self._last_imu_t) - since

    def _initialize(self, t: float, imu_pose: np.ndarray, message: str,
                    bias: gtsam.imuBias.ConstantBias | None = None) -> CorrectionResult:
        """Start the graph at this pose: a tight pose prior, zero velocity with a loose prior
        (the velocity is learnt from the next corrections: with exact IMU that beat a prior
        from the lidar odometry's chord velocity 60x), zero bias or the given one (the estimate
        before an IMU outage: biases drift slowly)."""
        self._isam = self._new_isam()
        graph = gtsam.NonlinearFactorGraph()
        pose = _pose3(imu_pose)
        zero_bias = gtsam.imuBias.ConstantBias() if bias is None else bias
        vel = np.zeros(3)
        graph.add(gtsam.PriorFactorPose3(X(0), pose, self._prior_pose_noise))
        graph.add(gtsam.PriorFactorVector(V(0), vel, self._prior_vel_noise))
        graph.add(gtsam.PriorFactorConstantBias(B(0), zero_bias, self._prior_bias_noise))
        values = gtsam.Values()
        values.insert(X(0), pose)
        values.insert(V(0), vel)
        values.insert(B(0), zero_bias)
        self._isam.update(graph, values)
        if self.rest_detector is not None:
            self.rest_detector.reset()
            self.rest_detector.observe(t, imu_pose @ self._imu_to_lidar, 0, False)
        self._set_state(t, gtsam.NavState(pose, vel), zero_bias)
        self._last_lidar_pose = imu_pose @ self._imu_to_lidar
        self._drop_samples_until(t)
        self._key = 1
        self._since_init = 0
        self._initialized = True
        self._ready = False
        self.stats["initializations"] += 1
        return CorrectionResult("initialized", message, self.state)

    def _restart_graph_from_marginals(self) -> None:
        """Rebuild the graph with the last state and its marginal covariances as priors."""
        k = self._key - 1
        pose_cov = self._isam.marginalCovariance(X(k))
        vel_cov = self._isam.marginalCovariance(V(k))
        bias_cov = self._isam.marginalCovariance(B(k))
        self._isam = self._new_isam()
        graph = gtsam.NonlinearFactorGraph()
        gaussian = gtsam.noiseModel.Gaussian.Covariance
        graph.add(gtsam.PriorFactorPose3(X(0), self._state.pose(), gaussian(pose_cov)))
        graph.add(gtsam.PriorFactorVector(V(0), self._state.velocity(), gaussian(vel_cov)))
        graph.add(gtsam.PriorFactorConstantBias(B(0), self._bias_est, gaussian(bias_cov)))
        values = gtsam.Values()
        values.insert(X(0), self._state.pose())
        values.insert(V(0), self._state.velocity())
        values.insert(B(0), self._bias_est)
        self._isam.update(graph, values)
        if self.rest_detector is not None:
            self.rest_detector.rekey_last(0)
        self._key = 1
        self.stats["graph_resets"] += 1

    def _failure(self, reason: str) -> CorrectionResult:
        self._initialized = False
        self._ready = False
        self._state = None
        self.stats["failure_resets"] += 1
        return CorrectionResult("reset", f"IMU preintegration reset: {reason}; {RESET_CAUSES}. "
                                         "It re-initializes at the next lidar odometry.")

    def _repropagate(self) -> list[ImuOdometry]:
        """Restart the IMU-rate integrator at the new state and run it over the IMU received
        after the correction time."""
        self._drop_samples_until(self._state_t)
        self._pim_imu.resetIntegrationAndSetBias(self._bias_est)
        out = [self._odometry(self._state_t, self._state,
                              self._last_sample.gyr if self._last_sample is not None else np.zeros(3))]
        for s in self._buffer:
            self._pim_imu.integrateMeasurement(s.acc, s.gyr, s.t - max(s.t_prev, self._state_t))
            out.append(self._odometry(s.t, self._pim_imu.predict(self._state, self._bias_est), s.gyr))
        return out

    def _odometry(self, t: float, state: gtsam.NavState, gyr: np.ndarray) -> ImuOdometry:
        imu_pose = state.pose().matrix()
        omega = gyr - self._bias_est.gyroscope()
        # the lidar origin moves with the IMU plus the lever arm's rotation (np.cross costs
        # 60 us per call, the skew product 2 us)
        velocity = state.velocity() + imu_pose[:3, :3] @ (skew(omega) @ -self._imu_in_lidar)
        return ImuOdometry(t, imu_pose @ self._imu_to_lidar, velocity, omega)


def get_imu_preintegrator(params: Params) -> ImuPreintegrator:
    """The estimator with the IMU noises, gravity and lidar<-IMU translation of ``params``
    (and the online noise estimation and the zero-velocity updates when enabled)."""
    ip = params.imu_preintegration
    return ImuPreintegrator(
        gravity=params.imuGravity,
        acc_noise=params.imuAccNoise,
        gyr_noise=params.imuGyrNoise,
        acc_bias_walk=params.imuAccBiasN,
        gyr_bias_walk=params.imuGyrBiasN,
        imu_in_lidar=params.extrinsic_trans,
        correction_sigmas=(ip.correction_rotation_sigma,) * 3 + (ip.correction_translation_sigma,) * 3,
        prior_bias_sigma=(ip.prior_acc_bias_sigma, ip.prior_gyr_bias_sigma),
        noise_adapter=NoiseAdapter(window=ip.adapt_noise_window, max_factor=ip.adapt_noise_max_factor,
                                   gain=ip.adapt_noise_gain) if ip.adapt_noise else None,
        rest_detector=RestDetector(ip.zero_velocity_radius, ip.zero_velocity_rotation,
                                   ip.zero_velocity_min_span) if ip.zero_velocity else None,
        zero_velocity_sigma=ip.zero_velocity_sigma,
    )
