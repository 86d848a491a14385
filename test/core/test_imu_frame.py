"""IMU -> lidar frame with LIO-SAM's conventions, pinned on the park bag's extrinsics."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.config import Params
from adaptive_lio_sam.core.geometry import quat_to_rot, rot_to_quat, rpy_to_rot
from adaptive_lio_sam.core.imu_frame import (
    ImuExtrinsics,
    get_imu_extrinsics,
    imu_arrays_to_lidar,
    imu_to_lidar,
    quat_to_rpy,
)
from adaptive_lio_sam.core.sensors import ImuSample

# The public park bag's values (LIO-SAM master params.yaml), the config defaults
PARK = get_imu_extrinsics(Params())


def hamilton(q1: np.ndarray, q2: np.ndarray) -> np.ndarray:
    """q1 * q2 for (x, y, z, w) quaternions, written out independently of the code under test."""
    x1, y1, z1, w1 = q1
    x2, y2, z2, w2 = q2
    return np.array([w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
                     w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
                     w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2])


def test_park_extrinsics_are_the_documented_rotations():
    # extrinsicRot: pi about y (x and z flip); extrinsicRPY: +90 deg about z
    assert np.allclose(PARK.rot, np.diag([-1.0, 1.0, -1.0]))
    assert np.allclose(PARK.rpy, rpy_to_rot(0.0, 0.0, np.pi / 2))


def test_acc_and_gyro_are_rotated_by_extrinsic_rot():
    # hand-computed: diag(-1, 1, -1) @ v
    s = imu_to_lidar(ImuSample(1.0, np.array([1.0, 2.0, 3.0]), np.array([0.1, -0.2, 0.3])), PARK)
    assert np.allclose(s.acc, [-1.0, 2.0, -3.0])
    assert np.allclose(s.gyr, [-0.1, -0.2, -0.3])
    assert s.t == 1.0


def test_orientation_is_q_imu_times_inverse_of_extrinsic_rpy():
    q_rpy = rot_to_quat(PARK.rpy)
    q_rpy_inv = q_rpy * np.array([-1, -1, -1, 1])
    rng = np.random.default_rng(3)
    for _ in range(20):
        q_imu = rng.normal(size=4)
        q_imu /= np.linalg.norm(q_imu)
        out = imu_to_lidar(ImuSample(0.0, np.zeros(3), np.zeros(3), q_imu), PARK).quat
        expected = hamilton(q_imu, q_rpy_inv)
        # q and -q are the same rotation
        assert min(np.abs(out - expected).max(), np.abs(out + expected).max()) < 1e-12


def test_a_yaw_of_the_imu_is_the_same_yaw_of_the_lidar_offset_by_minus_90_deg():
    # IMU level and facing yaw psi: the park lidar's yaw is psi - 90 deg (R_imu @ Rz(90)^T), and
    # a turn of the IMU by d psi turns the lidar by the same d psi about the same vertical axis.
    for psi in (0.0, 0.4, -2.0, 3.0):
        q_imu = rot_to_quat(rpy_to_rot(0.0, 0.0, psi))
        rpy = quat_to_rpy(imu_to_lidar(ImuSample(0.0, np.zeros(3), np.zeros(3), q_imu), PARK).quat)
        expected_yaw = np.angle(np.exp(1j * (psi - np.pi / 2)))
        assert np.allclose(rpy, [0.0, 0.0, expected_yaw], atol=1e-12)


def test_roll_of_the_imu_becomes_pitch_of_the_lidar():
    # R_lidar = Rx(a) Rz(90)^T: a level lidar frame rotated -90 deg in yaw, whose x axis is the
    # IMU's -y: the IMU's roll about x tilts the lidar's y axis -> hand-computed R below
    a = 0.3
    q_imu = rot_to_quat(rpy_to_rot(a, 0.0, 0.0))
    r = quat_to_rot(imu_to_lidar(ImuSample(0.0, np.zeros(3), np.zeros(3), q_imu), PARK).quat)
    c, s = np.cos(a), np.sin(a)
    expected = np.array([[1, 0, 0], [0, c, -s], [0, s, c]]) @ np.array([[0, 1, 0], [-1, 0, 0], [0, 0, 1]])
    assert np.allclose(r, expected, atol=1e-12)
    # Rx(a) Rz(-90) = Rz(-90) Ry(a): LIO-SAM's rpy of the lidar is (0, a, -90 deg)
    assert np.allclose(quat_to_rpy(rot_to_quat(r)), [0.0, a, -np.pi / 2], atol=1e-12)


def test_six_axis_imu_keeps_no_orientation():
    s = imu_to_lidar(ImuSample(0.0, np.array([0.0, 0.0, 9.8]), np.array([0.0, 0.0, 1.0]), None), PARK)
    assert s.quat is None
    assert np.allclose(s.gyr, [0.0, 0.0, -1.0])


def test_batch_matches_single_and_keeps_missing_orientations_missing():
    rng = np.random.default_rng(0)
    acc, gyr = rng.normal(size=(5, 3)), rng.normal(size=(5, 3))
    quat = rng.normal(size=(5, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    quat[2] = np.nan
    a, g, q = imu_arrays_to_lidar(PARK, acc, gyr, quat)
    assert np.isnan(q[2]).all()
    for i in (0, 1, 3, 4):
        single = imu_to_lidar(ImuSample(0.0, acc[i], gyr[i], quat[i]), PARK)
        assert np.allclose(a[i], single.acc) and np.allclose(g[i], single.gyr)
        assert np.allclose(quat_to_rot(q[i]), quat_to_rot(single.quat))


def test_identity_extrinsics_change_nothing():
    q = rot_to_quat(rpy_to_rot(0.1, -0.2, 0.3))
    s = imu_to_lidar(ImuSample(0.0, np.array([1.0, 2.0, 3.0]), np.array([4.0, 5.0, 6.0]), q),
                     ImuExtrinsics.identity())
    assert np.allclose(s.acc, [1, 2, 3]) and np.allclose(s.gyr, [4, 5, 6])
    assert np.allclose(quat_to_rot(s.quat), quat_to_rot(q))


def test_bad_extrinsic_shape_names_the_parameter():
    with pytest.raises(ValueError, match="extrinsicRPY must be a 3x3"):
        ImuExtrinsics(np.eye(3), np.eye(2))
