"""Zero-velocity updates: the lidar-based rest detector, and what its priors do to IMU
preintegration at start-up with an accelerometer whose error the bias prior does not expect."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.config import Params, params_from_flat
from adaptive_lio_sam.core.geometry import make_pose, rpy_to_rot
from adaptive_lio_sam.core.imu_preintegration import ImuPreintegrator, get_imu_preintegrator
from adaptive_lio_sam.core.zero_velocity import RestDetector

G = 9.81


def _pose(x: float = 0.0, yaw: float = 0.0) -> np.ndarray:
    return make_pose(rpy_to_rot(0.0, 0.0, yaw), np.array([x, 0.0, 0.0]))


def test_poses_standing_still_over_the_span_pin_every_key_of_it_once() -> None:
    rest = RestDetector(radius=0.02, max_rotation=0.01, min_span=0.3)
    rng = np.random.default_rng(0)
    pinned = []
    for k in range(10):
        pose = _pose(x=float(rng.normal(0, 0.003)), yaw=float(rng.normal(0, 0.001)))
        pinned.append(rest.observe(0.1 * k, pose, k, degenerate=False))
    # nothing before the poses span 0.3 s; then every key with 0.15 s of rest after it, then
    # one key per cycle, two cycles late (the newest may be the start of a motion)
    assert pinned[:3] == [[], [], []]
    assert pinned[3] == [0, 1]
    assert pinned[4:] == [[k - 2] for k in range(4, 10)]


def test_one_long_interval_at_rest_pins_both_ends_at_once() -> None:
    rest = RestDetector(radius=0.02, max_rotation=0.01, min_span=0.3)
    assert rest.observe(0.0, _pose(), 0, degenerate=False) == []
    assert rest.observe(1.0, _pose(0.004), 1, degenerate=False) == [0, 1]


@pytest.mark.parametrize("speed", [0.1, 1.0, 10.0])
def test_motion_at_any_speed_is_never_rest(speed: float) -> None:
    """0.1 m/s moves 3 cm over the 0.3 s span: more than the radius."""
    rest = RestDetector(radius=0.02, max_rotation=0.01, min_span=0.3)
    assert not any(rest.observe(0.1 * k, _pose(speed * 0.1 * k), k, degenerate=False)
                   for k in range(30))


@pytest.mark.parametrize("acceleration", [0.3, 1.0, 3.0])
def test_a_start_from_rest_pins_only_states_that_stood(acceleration: float) -> None:
    """While the robot pulls away it stays within the radius of where it stood for a while:
    a pinned state has min_span / 2 of rest after it, so its speed is below 2 radius / min_span
    (0.13 m/s); from 1 m/s^2 on none of the moving states is pinned."""
    rest = RestDetector(radius=0.02, max_rotation=0.01, min_span=0.3)
    rng = np.random.default_rng(1)
    start, pinned = 2.0, []
    for k in range(40):
        t = 0.1 * k
        x = 0.5 * acceleration * max(0.0, t - start) ** 2 + float(rng.normal(0, 0.002))
        pinned += [(key, 0.1 * key) for key in rest.observe(t, _pose(x), k, degenerate=False)]
    keys = [key for key, _ in pinned]
    assert keys == sorted(set(keys))                       # each key once
    assert keys[:18] == list(range(18))                    # the rest before it is pinned
    fastest = max(acceleration * max(0.0, t - start) for _, t in pinned)
    assert fastest <= 2 * 0.02 / 0.3
    if acceleration >= 1.0:
        assert fastest <= 1e-9


def test_turning_in_place_is_not_rest() -> None:
    rest = RestDetector(radius=0.02, max_rotation=0.01, min_span=0.3)
    assert not any(rest.observe(0.1 * k, _pose(yaw=0.05 * k), k, degenerate=False) for k in range(30))


def test_a_degenerate_match_breaks_the_rest_span() -> None:
    """A degenerate match can stand still along the direction it cannot see while the robot
    moves: it is no evidence of rest, and it breaks a span that contains it."""
    rest = RestDetector(radius=0.02, max_rotation=0.01, min_span=0.3)
    out = [rest.observe(0.1 * k, _pose(), k, degenerate=(k == 4)) for k in range(10)]
    assert out[3] == [0, 1]
    assert out[4:8] == [[], [], [], []]      # the rest after key 4 is shorter than 0.3 s
    assert out[8] == [5, 6]


def test_a_graph_rebuilt_from_marginals_keeps_only_the_newest_state() -> None:
    rest = RestDetector(radius=0.02, max_rotation=0.01, min_span=0.3)
    for k in range(5):
        rest.observe(0.1 * k, _pose(), k, degenerate=False)
    rest.rekey_last(0)   # the state of t = 0.4 s is key 0 now, the older keys are gone
    assert rest.observe(0.5, _pose(), 1, degenerate=False) == []
    assert rest.observe(0.6, _pose(), 2, degenerate=False) == [0]
    rest.reset()
    assert rest.observe(0.6, _pose(), 0, degenerate=False) == []


@pytest.mark.parametrize("kwargs", [dict(radius=0.0, max_rotation=0.01, min_span=0.3),
                                    dict(radius=0.02, max_rotation=-1.0, min_span=0.3),
                                    dict(radius=0.02, max_rotation=0.01, min_span=float("nan"))])
def test_refuses_invalid_parameters(kwargs) -> None:
    with pytest.raises(ValueError, match="must be a positive number"):
        RestDetector(**kwargs)


# --------------------------------------------------------------------------- start-up
ACC_ERROR = np.array([-0.7, 0.2, 0.0])   # m/s^2: a 4 deg misaligned accelerometer at rest
START = 2.0                              # s at rest, then 1 m/s^2 along x


def _position(t: float) -> float:
    return 0.0 if t < START else 0.5 * (t - START) ** 2


def _run_start_up(est: ImuPreintegrator, interval: float, t_end: float) -> dict[float, np.ndarray]:
    """Exact IMU at 200 Hz (level, no rotation) plus ACC_ERROR, lidar poses (exact) every
    ``interval`` s; returns the IMU-rate odometry positions by time."""
    positions: dict[float, np.ndarray] = {}
    next_lidar = 0.0
    for i in range(1, int(round(t_end / 0.005)) + 1):
        t = i * 0.005
        acc = np.array([1.0 if t > START else 0.0, 0.0, G]) + ACC_ERROR
        out = est.add_imu(t, acc, np.zeros(3))
        if out is not None:
            positions[round(t, 3)] = out.pose[:3, 3].copy()
        if t >= next_lidar - 1e-9:
            est.add_lidar_odometry(next_lidar, _pose(_position(next_lidar)))
            next_lidar += interval
    return positions


def _estimator(**flat) -> ImuPreintegrator:
    return get_imu_preintegrator(params_from_flat(
        {"imuGravity": G, "imu_preintegration.adapt_noise": False, **flat}))


@pytest.mark.parametrize("interval", [0.5, 1.0])
def test_rest_at_start_up_keeps_the_accelerometer_error_out_of_the_velocity(interval: float) -> None:
    """LIO-SAM's loose velocity prior lets two equal poses hide the accelerometer's error in the
    velocity: the prediction one interval on runs ~|a| T^2 away while the robot stands. With the
    zero-velocity priors it stays within centimetres."""
    t_check = 2.0   # the end of the rest, predicted from the last correction before it
    lio_sam = _run_start_up(_estimator(**{"imu_preintegration.zero_velocity": False}), interval, t_check)
    ours = _run_start_up(_estimator(), interval, t_check)
    err_lio_sam = float(np.linalg.norm(lio_sam[t_check]))
    err_ours = float(np.linalg.norm(ours[t_check]))
    assert err_lio_sam > 0.3 * np.linalg.norm(ACC_ERROR) * interval ** 2
    assert err_ours < 0.03


def test_the_parameters_reach_the_estimator() -> None:
    est = get_imu_preintegrator(Params())
    assert est.rest_detector is not None
    assert (est.rest_detector.radius, est.rest_detector.max_rotation, est.rest_detector.min_span) == (
        0.02, 0.01, 0.3)
    np.testing.assert_allclose(est._prior_bias_noise.sigmas(), [0.1] * 3 + [1e-3] * 3)
    off = get_imu_preintegrator(params_from_flat({
        "imu_preintegration.zero_velocity": False, "imu_preintegration.prior_acc_bias_sigma": 1e-3}))
    assert off.rest_detector is None
    np.testing.assert_allclose(off._prior_bias_noise.sigmas(), [1e-3] * 6)
    with pytest.raises(ValueError, match="zero_velocity_radius"):
        params_from_flat({"imu_preintegration.zero_velocity_radius": 0.0})
