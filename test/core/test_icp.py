"""ICP of loop closure (core/icp.py): point-to-point recovers a known motion and matches open3d's
registration_icp, which it replaced, on the same input; point-to-plane removes the bias of two
samplings of the same surfaces; the coarse-to-fine schedule pulls in a guess metres off; the
overlap counts exactly what is matched."""
import numpy as np
import pytest

from adaptive_lio_sam.core.geometry import make_pose, so3_exp, so3_log
from adaptive_lio_sam.core.icp import (
    IcpTarget,
    coarse_to_fine_icp,
    overlap,
    point_to_plane_icp,
    point_to_point_icp,
    rigid_fit,
)


def _scene(rng: np.random.Generator) -> np.ndarray:
    # three walls and a floor with noise: every direction constrained
    n = 1500
    u, v = rng.uniform(-5, 5, n), rng.uniform(0, 3, n)
    parts = [np.c_[u, np.full(n, 5.0), v], np.c_[np.full(n, -5.0), u, v],
             np.c_[u, rng.uniform(-5, 5, n), np.zeros(n)], np.c_[np.full(n, 4.0), u * 0.5, v]]
    return np.concatenate(parts) + rng.normal(0, 0.01, (4 * n, 3))


def test_rigid_fit_is_exact_on_noise_free_pairs():
    rng = np.random.default_rng(1)
    src = rng.normal(size=(50, 3))
    t = make_pose(so3_exp(np.array([0.3, -0.2, 0.5])), np.array([1.0, -2.0, 0.5]))
    dst = src @ t[:3, :3].T + t[:3, 3]
    np.testing.assert_allclose(rigid_fit(src, dst), t, atol=1e-12)


def test_icp_recovers_a_known_offset():
    rng = np.random.default_rng(2)
    target = _scene(rng)
    truth = make_pose(so3_exp(np.array([0.0, 0.0, 0.05])), np.array([0.3, -0.2, 0.05]))
    source = (target[::3] - truth[:3, 3]) @ truth[:3, :3]  # truth maps source onto target
    res = point_to_point_icp(source, target, 30.0)
    assert np.abs(res.transformation[:3, 3] - truth[:3, 3]).max() < 0.01
    assert np.abs(res.transformation[:3, :3] - truth[:3, :3]).max() < 2e-3
    assert res.inlier_rmse < 0.03 and res.correspondences == source.shape[0]


def test_icp_matches_open3d_registration_icp():
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(3)
    target = _scene(rng)
    truth = make_pose(so3_exp(np.array([0.01, -0.01, 0.08])), np.array([0.5, 0.2, -0.05]))
    source = (target[1::4] + rng.normal(0, 0.02, target[1::4].shape) - truth[:3, 3]) @ truth[:3, :3]
    for max_dist in (30.0, 0.3):
        ours = point_to_point_icp(source, target, max_dist, max_iterations=100)
        pc_s, pc_t = o3d.geometry.PointCloud(), o3d.geometry.PointCloud()
        pc_s.points, pc_t.points = o3d.utility.Vector3dVector(source), o3d.utility.Vector3dVector(target)
        ref = o3d.pipelines.registration.registration_icp(
            pc_s, pc_t, max_dist, np.eye(4),
            o3d.pipelines.registration.TransformationEstimationPointToPoint(),
            o3d.pipelines.registration.ICPConvergenceCriteria(
                relative_fitness=1e-6, relative_rmse=1e-6, max_iteration=100))
        np.testing.assert_allclose(ours.transformation, np.asarray(ref.transformation), atol=1e-4)
        assert ours.inlier_rmse == pytest.approx(ref.inlier_rmse, rel=1e-3)
        assert ours.correspondences == len(ref.correspondence_set)


def test_icp_without_points_or_matches_reports_none():
    res = point_to_point_icp(np.zeros((0, 3)), np.ones((10, 3)), 1.0)
    assert res.correspondences == 0 and res.inlier_rmse == np.inf
    far = point_to_point_icp(np.full((10, 3), 100.0), np.zeros((10, 3)), 1.0)
    assert far.correspondences == 0 and far.iterations == 0


def _surfaces(rng: np.random.Generator, n: int) -> np.ndarray:
    # the _scene's planes sampled anew: a second viewpoint never samples the same points
    u, v = rng.uniform(-5, 5, n), rng.uniform(0, 3, n)
    return np.concatenate([np.c_[u, np.full(n, 5.0), v], np.c_[np.full(n, -5.0), u, v],
                           np.c_[u, rng.uniform(-5, 5, n), np.zeros(n)], np.c_[np.full(n, 4.0), u * 0.5, v]])


def test_overlap_counts_the_matched_fraction_and_its_rms():
    target = IcpTarget(np.c_[np.arange(100.0), np.zeros(100), np.zeros(100)])
    # 60 points 0.1 m above target points, 40 far away
    source = np.concatenate([np.c_[np.arange(60.0), np.zeros(60), np.full(60, 0.1)],
                             np.full((40, 3), 500.0)])
    ov = overlap(source, target, np.eye(4), 0.5)
    assert ov.matched == 60 and ov.ratio == pytest.approx(0.6) and ov.rmse == pytest.approx(0.1)
    shifted = overlap(source, target, make_pose(np.eye(3), np.array([0.0, 0.0, -0.1])), 0.5)
    assert shifted.rmse == pytest.approx(0.0, abs=1e-9)
    assert overlap(source, IcpTarget(np.zeros((0, 3))), np.eye(4), 0.5).matched == 0


def test_point_to_plane_removes_the_sampling_bias_of_point_to_point():
    rng = np.random.default_rng(4)
    target = IcpTarget(_surfaces(rng, 1500))
    truth = make_pose(so3_exp(np.array([0.0, 0.0, 0.04])), np.array([0.25, -0.15, 0.05]))
    source = (_surfaces(rng, 300) - truth[:3, 3]) @ truth[:3, :3]   # truth maps it onto target
    p2p = point_to_point_icp(source, target, 0.5, initial=np.eye(4), max_iterations=100)
    p2l = point_to_plane_icp(source, target, 0.5, initial=p2p.transformation)

    def error(t: np.ndarray) -> tuple[float, float]:
        e = np.linalg.inv(truth) @ t
        return float(np.linalg.norm(e[:3, 3])), float(np.linalg.norm(so3_log(e[:3, :3])))

    # within 1 cm / 0.1 deg (what is left: normals mixed where two planes meet)
    assert error(p2l.transformation)[0] < 0.01 and error(p2l.transformation)[1] < np.radians(0.1)
    # the point-to-point fit stops where the nearest sampled points are, not on the surfaces
    # (4.5-5.8x the point-to-plane error on seeds 4, 6, 7)
    assert error(p2p.transformation)[0] > 3 * error(p2l.transformation)[0]


def test_coarse_to_fine_pulls_in_a_guess_metres_off_that_a_tight_icp_cannot():
    rng = np.random.default_rng(5)
    target = IcpTarget(_scene(rng))
    truth = make_pose(so3_exp(np.array([0.0, 0.0, 0.06])), np.array([2.0, -1.5, 0.0]))
    source = (target.points[::4] - truth[:3, 3]) @ truth[:3, :3]
    tight = point_to_point_icp(source, target, 0.5)
    staged = coarse_to_fine_icp(source, target, [8.0, 4.0, 2.0, 1.0, 0.5])
    assert np.abs(staged.transformation[:3, 3] - truth[:3, 3]).max() < 0.01
    assert np.abs(tight.transformation[:3, 3] - truth[:3, 3]).max() > 0.5
    with pytest.raises(ValueError, match="at least one correspondence distance"):
        coarse_to_fine_icp(source, target, [])
