from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.core import geometry as g

rng = np.random.default_rng(0)


def random_rotations(n):
    return g.so3_exp(rng.normal(size=(n, 3)) * 1.2)


def test_rotations_are_orthonormal_and_round_trip():
    r = random_rotations(200)
    assert np.allclose(r @ np.swapaxes(r, -1, -2), np.eye(3), atol=1e-12)
    assert np.allclose(g.quat_to_rot(g.rot_to_quat(r)), r, atol=1e-12)
    assert np.allclose(g.so3_exp(g.so3_log(r)), r, atol=1e-10)
    rpy = g.rot_to_rpy(r)
    assert np.allclose(g.rpy_to_rot(rpy[:, 0], rpy[:, 1], rpy[:, 2]), r, atol=1e-10)


def test_rpy_is_lio_sam_zyx_convention():
    # yaw 90 deg maps x to y; pitch 90 deg maps x to -z; roll 90 deg maps y to z
    assert np.allclose(g.rpy_to_rot(0, 0, np.pi / 2) @ [1, 0, 0], [0, 1, 0])
    assert np.allclose(g.rpy_to_rot(0, np.pi / 2, 0) @ [1, 0, 0], [0, 0, -1])
    assert np.allclose(g.rpy_to_rot(np.pi / 2, 0, 0) @ [0, 1, 0], [0, 0, 1])
    r = g.rpy_to_rot(0.1, 0.2, 0.3)
    expected = g.rpy_to_rot(0, 0, 0.3) @ g.rpy_to_rot(0, 0.2, 0) @ g.rpy_to_rot(0.1, 0, 0)
    assert np.allclose(r, expected)


def test_quaternion_order_is_xyzw():
    # 90 deg about z: (0, 0, sin45, cos45)
    q = np.array([0, 0, np.sqrt(0.5), np.sqrt(0.5)])
    assert np.allclose(g.quat_to_rot(q), g.rpy_to_rot(0, 0, np.pi / 2))


def test_small_angles_are_exact():
    w = np.array([1e-9, -2e-9, 3e-9])
    assert np.allclose(g.so3_log(g.so3_exp(w)), w, rtol=1e-6, atol=1e-18)


def test_pose_inverse_and_transform():
    t = g.make_pose(random_rotations(1)[0], [1.0, -2.0, 3.0])
    p = rng.normal(size=(10, 3))
    assert np.allclose(g.transform_points(g.pose_inverse(t), g.transform_points(t, p)), p)
    per_point = np.repeat(t[None], 10, axis=0)
    assert np.allclose(g.transform_points(per_point, p), g.transform_points(t, p))


def test_se3_exp_log_round_trip_and_matches_gtsam():
    gtsam = pytest.importorskip("gtsam")
    xi = rng.normal(size=6)
    t = g.se3_exp(xi)
    assert np.allclose(g.se3_log(t), xi, atol=1e-10)
    assert np.allclose(gtsam.Pose3.Expmap(xi).matrix(), t, atol=1e-10)


def test_slerp_midpoint():
    r0, r1 = np.eye(3), g.rpy_to_rot(0, 0, 1.0)
    assert np.allclose(g.rot_slerp(r0, r1, 0.5), g.rpy_to_rot(0, 0, 0.5))
    q = g.quat_slerp(g.rot_to_quat(r0), g.rot_to_quat(r1), np.array([0.25]))
    assert np.allclose(g.quat_to_rot(q)[0], g.rpy_to_rot(0, 0, 0.25))
