"""The keyframe pose graph of map optimization: GTSAM iSAM2 with LIO-SAM's factors.

A prior on the first keyframe, lidar-odometry ``BetweenFactor``s between consecutive keyframes,
``GPSFactor``s and loop-closure ``BetweenFactor``s. Noise values are LIO-SAM's; GTSAM 4.3's
default Cholesky factorization rejects them ("Indeterminate linear system": the 1e8 translation
prior next to 1e-6 odometry), QR handles them at 10-15 % extra cost.

Covariances: GTSAM orders a Pose3 tangent (rotation, translation) and expresses it in the body
frame; :func:`covariance_gtsam_to_ros` gives ROS's (x, y, z, roll, pitch, yaw) order in the
parent frame, which is what ``geometry_msgs/PoseWithCovariance`` carries.
"""
from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np
from gtsam.symbol_shorthand import X

__all__ = [
    "PoseGraph",
    "PoseGraphNoise",
    "covariance_gtsam_to_ros",
]

# LIO-SAM mapOptimization: rotation (rad^2) then translation (m^2)
LIO_SAM_PRIOR_VARIANCES = (1e-2, 1e-2, np.pi ** 2, 1e8, 1e8, 1e8)
LIO_SAM_ODOMETRY_VARIANCES = (1e-6, 1e-6, 1e-6, 1e-4, 1e-4, 1e-4)


@dataclass(frozen=True)
class PoseGraphNoise:
    prior_variances: tuple[float, ...] = LIO_SAM_PRIOR_VARIANCES
    odometry_variances: tuple[float, ...] = LIO_SAM_ODOMETRY_VARIANCES


def _pose3(t: np.ndarray) -> gtsam.Pose3:
    return gtsam.Pose3(np.asarray(t, dtype=float))


def _poses_of(values: gtsam.Values, n: int) -> np.ndarray:
    """The (n, 4, 4) poses X(0..n-1) of ``values`` (only those keys, kept in key order) in
    one call: a Python loop over the keyframes cost 2.8 ms per mapping cycle at 850 keyframes
    (the soak's growing cycle time), this 0.15 ms."""
    out = np.zeros((n, 4, 4))
    if n:
        rows = gtsam.utilities.extractPose3(values)    # r11 r12 .. r33 x y z per key
        if rows.shape[0] != n:
            raise ValueError(f"the estimate holds {rows.shape[0]} poses, the graph {n}")
        out[:, :3, :3] = rows[:, :9].reshape(n, 3, 3)
        out[:, :3, 3] = rows[:, 9:]
        out[:, 3, 3] = 1.0
    return out


def covariance_gtsam_to_ros(cov: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """6x6 GTSAM Pose3 covariance (rotation, translation; body frame) -> ROS order
    (x, y, z, roll, pitch, yaw) with both blocks rotated into the parent frame.

    Pose3's retraction perturbs on the right, ``T * Exp(xi)``, so a body-frame perturbation
    ``(dtheta, dt)`` moves the position by ``R dt`` and the orientation by ``R dtheta`` in the
    parent frame (to first order); traces are unchanged by the rotation.
    """
    perm = np.array([3, 4, 5, 0, 1, 2])
    c = np.asarray(cov, dtype=float)[np.ix_(perm, perm)]
    r = np.asarray(pose, dtype=float)[:3, :3]
    rot = np.zeros((6, 6))
    rot[:3, :3] = r
    rot[3:, 3:] = r
    return rot @ c @ rot.T


class PoseGraph:
    """Incremental keyframe graph. Keys are keyframe indices 0, 1, 2, ... in insertion order."""

    def __init__(self, noise: PoseGraphNoise = PoseGraphNoise(), *,
                 relinearize_threshold: float = 0.1, relinearize_skip: int = 1) -> None:
        params = gtsam.ISAM2Params()
        params.setRelinearizeThreshold(relinearize_threshold)
        params.relinearizeSkip = relinearize_skip
        params.setFactorization("QR")
        self._isam = gtsam.ISAM2(params)
        self._prior_noise = gtsam.noiseModel.Diagonal.Variances(np.asarray(noise.prior_variances, float))
        self._odom_noise = gtsam.noiseModel.Diagonal.Variances(np.asarray(noise.odometry_variances, float))
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._n = 0
        self._estimate: np.ndarray = np.zeros((0, 4, 4))
        self.n_gps_factors = 0
        self.n_loop_factors = 0

    def __len__(self) -> int:
        return self._n

    # ------------------------------------------------------------------ factors (pending)
    def add_keyframe(self, pose: np.ndarray, previous_pose: np.ndarray | None = None) -> int:
        """Add the next keyframe at ``pose`` (map <- lidar). The odometry factor is the motion
        from ``previous_pose`` (the previous keyframe's current estimate, LIO-SAM's poseFrom) to
        ``pose``. Returns its index."""
        k = self._n
        if k == 0:
            self._graph.add(gtsam.PriorFactorPose3(X(0), _pose3(pose), self._prior_noise))
        else:
            prev = self._estimate[k - 1] if previous_pose is None else previous_pose
            between = _pose3(prev).between(_pose3(pose))
            self._graph.add(gtsam.BetweenFactorPose3(X(k - 1), X(k), between, self._odom_noise))
        self._values.insert(X(k), _pose3(pose))
        self._n += 1
        return k

    def add_gps(self, index: int, position: np.ndarray, variances: np.ndarray) -> None:
        self._graph.add(gtsam.GPSFactor(
            X(index), np.asarray(position, dtype=float),
            gtsam.noiseModel.Diagonal.Variances(np.asarray(variances, dtype=float))))
        self.n_gps_factors += 1

    def add_loop(self, index_from: int, index_to: int, relative_pose: np.ndarray,
                 variances: np.ndarray) -> None:
        """``relative_pose`` = T_from^-1 T_to, as measured by the loop registration."""
        self._graph.add(gtsam.BetweenFactorPose3(
            X(index_from), X(index_to), _pose3(relative_pose),
            gtsam.noiseModel.Diagonal.Variances(np.asarray(variances, dtype=float))))
        self.n_loop_factors += 1

    # ------------------------------------------------------------------ solve
    def optimize(self, extra_updates: int = 0) -> np.ndarray:
        """Apply the pending factors (LIO-SAM: one update, one more, and five more after a loop
        or GPS correction) and return all keyframe poses (K, 4, 4)."""
        self._isam.update(self._graph, self._values)
        self._isam.update()
        for _ in range(extra_updates):
            self._isam.update()
        self._graph = gtsam.NonlinearFactorGraph()
        self._values = gtsam.Values()
        self._estimate = _poses_of(self._isam.calculateEstimate(), self._n)
        return self._estimate

    @property
    def poses(self) -> np.ndarray:
        return self._estimate

    def latest_pose(self) -> np.ndarray:
        return self._estimate[-1]

    def marginal_covariance(self, index: int = -1) -> np.ndarray:
        """6x6 covariance in GTSAM order (rotation, translation), body frame."""
        k = self._n - 1 if index < 0 else index
        return np.asarray(self._isam.marginalCovariance(X(k)))
