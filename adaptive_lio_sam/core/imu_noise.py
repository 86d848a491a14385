"""Online IMU noise estimation by covariance matching (issue 11, part 2).

At each lidar correction, IMU preintegration predicts the pose from the last corrected state;
if the IMU noise model is right, the innovation ``r`` (the lidar pose against that prediction:
rotation in the predicted body frame, position in the odometry frame) has the covariance
``S = f * P + F``: ``P`` the preintegrated measurement covariance with the configured noises
(position rotated to the odometry frame), ``f`` the factor on the IMU's variances, ``F`` the
correction noise plus the uncertainty of the state predicted from (the joint marginal of the
last pose, velocity and bias, carried through the prediction). The
normalized innovation squared (NIS) per degree of freedom, ``r^T S^-1 r / dof``, then has mean 1.

:class:`NoiseAdapter` keeps the last ``window`` innovations with their ``P`` and ``F`` and finds
the factor ``f*`` at which the window's mean NIS per dof is 1, for the rotation and the position
blocks separately; the larger one (neither block over-confident) is the target. A block whose
mean NIS at the configured noises is within three standard deviations of 1 (a chi-square test
on the window) asks for no inflation: where ``P`` is small beside ``F``, sampling noise alone
would otherwise ask for large factors. The factor moves towards the target by ``gain`` of the
way per correction in log space, clamped to ``[1, max_factor]``: the configured noises are a
floor (inflate only), ``max_factor`` a cap on variance. Each correction's NIS per dof is clipped
at :data:`NIS_CLIP` and the window's largest is left out of its mean, so one wild correction (a
registration failure) does not count, and the factor moves only once the window holds half its
corrections.
"""
from __future__ import annotations

import math
from collections import deque

import gtsam
import numpy as np

from .geometry import skew

__all__ = ["NoiseAdapter", "NIS_CLIP", "joint_covariance", "preintegration_params",
           "prediction_innovation"]

# NIS per dof above this counts as this in the solve (2 sigma on average per dof; a consistent
# 3-dof block exceeds it 0.7 % of the time): one wild correction then adds at most 3 / window
# to the mean, a small part of the 3-sigma test's margin
NIS_CLIP = 4.0
_BLOCKS = (slice(0, 3), slice(3, 6))    # rotation, position (GTSAM's Pose3 tangent order)


class NoiseAdapter:
    """Covariance matching of the IMU noise factor over a window of corrections."""

    def __init__(self, *, window: int = 50, max_factor: float = 100.0, gain: float = 0.1) -> None:
        if not (isinstance(window, int) and window >= 2):
            raise ValueError(f"window = {window!r}: must be an integer >= 2 corrections")
        if not (max_factor >= 1.0 and math.isfinite(max_factor)):
            raise ValueError(f"max_factor = {max_factor!r}: must be >= 1 (a cap on the variance "
                             "factor; 1 disables the adaptation)")
        if not (0.0 < gain <= 1.0):
            raise ValueError(f"gain = {gain!r}: must be in (0, 1]")
        self.window = window
        self.max_factor = float(max_factor)
        self.gain = float(gain)
        self.min_samples = max(2, window // 2)
        self.factor = 1.0
        # per correction: (residual (6,), P at factor 1 (6, 6), the fixed part (6, 6))
        self._samples: deque[tuple[np.ndarray, np.ndarray, np.ndarray]] = deque(maxlen=window)
        self._stacked: tuple[np.ndarray, ...] = ()
        self.observations = 0
        self.last_mean_nis = math.nan

    @property
    def sigma_factor(self) -> float:
        """The factor on the noise sigmas (the square root of :attr:`factor`)."""
        return math.sqrt(self.factor)

    def observe(self, residual: np.ndarray, cov_unit: np.ndarray, cov_fixed: np.ndarray) -> float:
        """Add one correction's innovation ``residual`` (rotation in rad, position in m),
        the covariance of the IMU's preintegration at factor 1 ``cov_unit`` (6x6) and the rest
        of the innovation's covariance ``cov_fixed`` (6x6: the correction noise and the
        uncertainty of the state predicted from); return the updated variance factor."""
        r = np.asarray(residual, dtype=float).reshape(6)
        p = np.asarray(cov_unit, dtype=float).reshape(6, 6)
        v = np.asarray(cov_fixed, dtype=float).reshape(6, 6)
        if not (np.isfinite(r).all() and np.isfinite(p).all() and np.isfinite(v).all()):
            return self.factor
        self._samples.append((r, 0.5 * (p + p.T), 0.5 * (v + v.T)))
        self._stacked = tuple(np.array([x[i] for x in self._samples]) for i in range(3))
        self.observations += 1
        self.last_mean_nis = self.mean_nis(self.factor)
        if len(self._samples) < self.min_samples:
            return self.factor
        target = max(self._solve(block) for block in _BLOCKS)
        log_f = math.log(self.factor) + self.gain * (math.log(target) - math.log(self.factor))
        self.factor = min(max(math.exp(log_f), 1.0), self.max_factor)
        return self.factor

    def mean_nis(self, factor: float, block: slice = slice(0, 6)) -> float:
        """The window's mean NIS per dof of ``block`` if the IMU variances were scaled by
        ``factor``: each correction's clipped at :data:`NIS_CLIP`, the largest left out (it
        still falls as the factor grows; consistent innovations then give a little below 1)."""
        if not self._samples:
            return math.nan
        dof = block.stop - block.start
        r_all, p_all, v_all = self._stacked
        r = r_all[:, block]
        s = factor * p_all[:, block, block] + v_all[:, block, block]
        nis = np.minimum(np.einsum("ni,ni->n", r, np.linalg.solve(s, r[..., None])[..., 0]) / dof,
                         NIS_CLIP)
        if len(nis) < 3:
            return float(nis.mean())
        # without the window's largest: one wild correction does not count at all
        return float((nis.sum() - nis.max()) / (len(nis) - 1))

    def _solve(self, block: slice) -> float:
        """The factor in [1, max_factor] at which the block's mean NIS per dof is 1 (it falls
        as the factor grows): 1 when already consistent, the cap when not reachable."""
        lo, hi = 0.0, math.log(self.max_factor)
        dof = block.stop - block.start
        # a chi-square test: the window's mean at factor 1 must exceed 1 by three of its standard
        # deviations (sqrt(2 / (dof n))), else sampling noise alone would inflate the factor
        if self.mean_nis(1.0, block) <= 1.0 + 3.0 * math.sqrt(2.0 / (dof * len(self._samples))):
            return 1.0
        if self.mean_nis(self.max_factor, block) >= 1.0:
            return self.max_factor
        for _ in range(20):   # bisection in log factor: 2^-20 of log(cap)
            mid = 0.5 * (lo + hi)
            if self.mean_nis(math.exp(mid), block) > 1.0:
                lo = mid
            else:
                hi = mid
        return math.exp(0.5 * (lo + hi))

    def summary(self) -> dict[str, float | int]:
        return {"imu_noise_factor": self.factor, "imu_noise_sigma_factor": self.sigma_factor,
                "imu_noise_observations": self.observations,
                "imu_noise_mean_nis": self.last_mean_nis}


def preintegration_params(gravity: float, acc_noise: float, gyr_noise: float,
                          integration_sigma: float, factor: float = 1.0) -> gtsam.PreintegrationParams:
    """GTSAM preintegration parameters (gravity along -z) with the IMU's white-noise variances
    scaled by ``factor``; the integration covariance (position from velocity) is not scaled."""
    params = gtsam.PreintegrationParams.MakeSharedU(gravity)
    params.setAccelerometerCovariance(np.eye(3) * acc_noise ** 2 * factor)
    params.setGyroscopeCovariance(np.eye(3) * gyr_noise ** 2 * factor)
    # error committed when integrating position from velocity (LIO-SAM's 1e-4)
    params.setIntegrationCovariance(np.eye(3) * integration_sigma ** 2)
    return params


def joint_covariance(isam: gtsam.ISAM2, keys: tuple[int, ...]) -> np.ndarray:
    """The joint marginal covariance of ``keys`` in ``isam``, blocks in the order of ``keys``."""
    joint = isam.jointMarginalCovariance(list(keys))
    return np.block([[joint.at(a, b) for b in keys] for a in keys])


def prediction_innovation(pim: gtsam.PreintegratedImuMeasurements, start: gtsam.NavState,
                          bias: gtsam.imuBias.ConstantBias, predicted: gtsam.NavState,
                          measured_pose: np.ndarray, start_cov: np.ndarray | None = None
                          ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The innovation of a pose measurement ``measured_pose`` (4x4) against the IMU prediction
    ``predicted`` made from ``start`` and ``bias`` with ``pim``: (rotation in the predicted body
    frame, position in the odometry frame), 6 values; the covariance of the preintegration in
    the same coordinates, and that of the start state ``start_cov`` carried to the prediction,
    both 6x6. ``start_cov`` is 15x15 over the pose's tangent (rotation, position in the body
    frame), the velocity in the odometry frame and the bias (accelerometer, gyroscope).

    ``pim.preintMeasCov()`` is over (rotation, position, velocity) of the preintegrated delta in
    the start frame: its rotation is a right perturbation of the predicted rotation already, its
    position is rotated to the odometry frame by the start rotation. A start perturbation
    (dtheta, dp, dv) moves the prediction by (dR^T dtheta, R_i dp - R_i [dP]x dtheta + dv dt);
    a bias perturbation by what the preintegration's first-order bias correction predicts
    (differentiated numerically: it is linear in the bias but for the rotation's Expmap)."""
    measured = gtsam.Pose3(np.asarray(measured_pose, dtype=float))
    rot = gtsam.Rot3.Logmap(predicted.pose().rotation().between(measured.rotation()))
    pos = np.asarray(measured.translation()) - np.asarray(predicted.pose().translation())
    r_i = start.pose().rotation().matrix()
    jac = np.eye(6)
    jac[3:, 3:] = r_i
    cov = jac @ pim.preintMeasCov()[:6, :6] @ jac.T
    prop = np.zeros((6, 6))
    if start_cov is not None:
        d_p = np.asarray(pim.deltaPij(), dtype=float)
        j_s = np.zeros((6, 15))
        j_s[:3, :3] = pim.deltaRij().matrix().T
        j_s[3:, :3] = -r_i @ skew(d_p)
        j_s[3:, 3:6] = r_i
        j_s[3:, 6:9] = np.eye(3) * pim.deltaTij()
        b0 = np.asarray(bias.vector(), dtype=float)
        step = 1e-4
        for i in range(6):
            b = b0.copy()
            b[i] += step
            moved = pim.predict(start, gtsam.imuBias.ConstantBias(b[:3], b[3:]))
            j_s[:3, 9 + i] = gtsam.Rot3.Logmap(
                predicted.pose().rotation().between(moved.pose().rotation())) / step
            j_s[3:, 9 + i] = (np.asarray(moved.pose().translation())
                              - np.asarray(predicted.pose().translation())) / step
        prop = j_s @ np.asarray(start_cov, dtype=float) @ j_s.T
    return np.concatenate([rot, pos]), cov, prop
