"""The keyframe pose graph: what optimize() returns is the iSAM2 estimate of every keyframe."""
from __future__ import annotations

import numpy as np
from gtsam.symbol_shorthand import X

from adaptive_lio_sam.core.geometry import se3_exp
from adaptive_lio_sam.core.pose_graph import PoseGraph


def _square_with_drift(n_side: int = 6, yaw_drift: float = 0.01) -> list[np.ndarray]:
    """Odometry poses around a 10 m square whose every step turns ``yaw_drift`` too far."""
    poses, pose = [], np.eye(4)
    for k in range(4 * n_side):
        poses.append(pose.copy())
        turn = np.pi / 2 if (k + 1) % n_side == 0 else 0.0
        pose = pose @ se3_exp(np.array([0, 0, turn + yaw_drift, 10.0 / n_side, 0, 0]))
    return poses


def test_the_returned_poses_are_the_estimate_of_each_keyframe_in_order() -> None:
    graph = PoseGraph()
    for pose in _square_with_drift():
        graph.add_keyframe(pose)
        poses = graph.optimize()
    estimate = graph._isam.calculateEstimate()
    want = np.stack([estimate.atPose3(X(k)).matrix() for k in range(len(graph))])
    assert poses.shape == (24, 4, 4)
    np.testing.assert_array_equal(poses, want)
    np.testing.assert_array_equal(poses[:, 3], np.tile([0, 0, 0, 1.0], (24, 1)))


def test_a_loop_factor_pulls_the_drifted_end_back_to_the_start() -> None:
    graph = PoseGraph()
    for pose in _square_with_drift():
        graph.add_keyframe(pose)
        graph.optimize()
    last_true = _square_with_drift(yaw_drift=0.0)[-1]
    end_before = np.linalg.norm(graph.poses[-1][:3, 3] - last_true[:3, 3])
    # the loop registration's measurement: the start seen from the last keyframe, exact
    graph.add_loop(len(graph) - 1, 0, np.linalg.inv(last_true), np.full(6, 1e-4))
    poses = graph.optimize(extra_updates=5)
    end_after = np.linalg.norm(poses[-1][:3, 3] - last_true[:3, 3])
    assert end_before > 1.0, end_before          # the drift is real
    assert end_after < 0.2 * end_before, (end_before, end_after)
