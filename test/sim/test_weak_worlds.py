"""Worlds where scan matching is weak (sim/weak_worlds.py): the weakness is really there.

Scans are cast from still poses on the route with the simulated VLP-16, go through the project's
own front end (range-image projection, LIO-SAM feature extraction, the mapping leaf sizes) and
are registered against a local map of six earlier scans with LIO-SAM's scan-to-map registration;
what is checked is the information of its J^T J, the quantity LIO-SAM's degeneracy check reads.
"""
from __future__ import annotations

import functools

import numpy as np
import pytest

from adaptive_lio_sam.core.cloud_info import LABEL_EDGE, LABEL_SURFACE, CloudInfo
from adaptive_lio_sam.core.features import FeatureExtractor
from adaptive_lio_sam.core.geometry import make_pose, rpy_to_rot, transform_points
from adaptive_lio_sam.core.local_map import LocalMap
from adaptive_lio_sam.core.projection import ImageProjector
from adaptive_lio_sam.core.raw_scan import scan_from_points
from adaptive_lio_sam.core.registration import DEGENERACY_EIGEN_THRESHOLD, ScanToMapRegistration
from adaptive_lio_sam.core.voxel import voxel_downsample
from adaptive_lio_sam.sim import PRESETS, SimError, sim_config
from adaptive_lio_sam.sim.generate import _ROUTE, _WORLD, _rng
from adaptive_lio_sam.sim.lidar import LidarSimulator
from adaptive_lio_sam.sim.route import build_route
from adaptive_lio_sam.sim.world import build_world

WEAK = ("field-rig", "corridor-rig", "street-vehicle")
# short bags keep the worlds small; the field's loop needs ~40 s to be a loop at all
DURATION = {"field-rig": 40.0, "park-rig": 40.0, "corridor-rig": 30.0, "street-vehicle": 30.0,
            "vehicle-urban": 30.0}


@functools.cache
def _scene(preset: str, seed: int = 0):
    cfg = sim_config(preset, seed=seed, duration=DURATION[preset])
    motion = cfg.duration - cfg.rest_duration - 0.15 - (1.0 if cfg.route == "loop" else 0.0)
    route, _ = build_route(cfg, _rng(seed, _ROUTE), motion)
    return cfg, route, build_world(cfg, route, _rng(seed, _WORLD))


class _Still:
    """A trajectory standing at one pose (the simulator asks it for the pose of every ray)."""

    def __init__(self, pose: np.ndarray) -> None:
        self.pose = pose

    def state_rel(self, t: np.ndarray, derivatives: int = 0) -> dict:
        n = np.size(t)
        return {"rotation": np.broadcast_to(self.pose[:3, :3], (n, 3, 3)),
                "position": np.broadcast_to(self.pose[:3, 3], (n, 3))}


def _pose(cfg, route, world, s: float) -> np.ndarray:
    xy, heading, _ = route.sample(np.array(s))
    z = float(world.terrain.height(xy[0], xy[1])) + cfg.sensor_height
    return make_pose(rpy_to_rot(0.0, 0.0, float(heading)), np.array([xy[0], xy[1], z]))


def _features(world, pose: np.ndarray, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """Edge and surface features (lidar frame) of one VLP-16 sweep, as map optimization gets them."""
    cloud = LidarSimulator(world, _Still(pose)).sweep(0.0, np.random.default_rng(seed))
    projector = ImageProjector(16, 1800)
    points, _ = projector.project(projector.complete(scan_from_points(cloud, 0)))
    features = FeatureExtractor().extract(CloudInfo(0, points)).feature_cloud
    return (voxel_downsample(features.xyz(LABEL_EDGE), 0.2),
            voxel_downsample(features.xyz(LABEL_SURFACE), 0.4))


def _information(preset: str, s: float, seed: int = 0):
    """Registration of the scan at arc length ``s`` against the six scans 1-6 m before it,
    from the true pose: (result, translation information with the rotation marginalized out
    (3x3, map axes), the route's unit direction there)."""
    cfg, route, world = _scene(preset, seed)
    corners, surfaces = [], []
    for k, sk in enumerate(s - np.arange(6.0, 0.0, -1.0)):
        pose = _pose(cfg, route, world, sk)
        edges, surfs = _features(world, pose, k)
        corners.append(transform_points(pose, edges))
        surfaces.append(transform_points(pose, surfs))
    local_map = LocalMap.from_clouds(np.vstack(corners), np.vstack(surfaces), corner_leaf=0.2,
                                     surface_leaf=0.4)
    truth = _pose(cfg, route, world, s)
    res = ScanToMapRegistration().register(*_features(world, truth, 99), local_map, truth)
    h = res.hessian  # tangent order (rotation, translation)
    info = h[3:, 3:] - h[3:, :3] @ np.linalg.solve(h[:3, :3], h[:3, 3:])
    heading = float(route.sample(np.array(s))[1])
    return res, info, np.array([np.cos(heading), np.sin(heading), 0.0])


# ------------------------------------------------------------------ the weakness is in the scans
@pytest.mark.parametrize("s", [8.0, 20.0])
def test_corridor_translation_along_it_is_what_lio_sam_calls_degenerate(s):
    res, info, axis = _information("corridor-rig", s)
    across = np.array([-axis[1], axis[0], 0.0])
    # LIO-SAM's check fires, and its one weak direction is translation along the hedges
    assert res.degenerate and res.degenerate_directions.shape[0] == 1, res.reason
    weak = res.degenerate_directions[0]
    assert abs(weak[3:] @ axis) > 0.95 and np.linalg.norm(weak[:3]) < 0.1, weak
    assert res.eigenvalues[0] < DEGENERACY_EIGEN_THRESHOLD < res.eigenvalues[1]
    # across the path the hedges fix the position several times better than along it
    assert across @ info @ across > 5.0 * (axis @ info @ axis), info


@pytest.mark.parametrize("s", [8.0, 20.0])
def test_street_translation_along_it_is_the_weakest_horizontal_direction(s):
    res, info, axis = _information("street-vehicle", s)
    across = np.array([-axis[1], axis[0], 0.0])
    values, vectors = np.linalg.eigh(info[:2, :2])
    assert abs(vectors[:, 0] @ axis[:2]) > 0.95, vectors
    # facades fix the lateral position; recesses, cars, poles and passages only weakly the
    # position along the street
    assert axis @ info @ axis < 0.4 * (across @ info @ across), info
    assert res.converged, res.reason


def test_open_field_leaves_x_and_y_weak_and_the_park_does_not():
    horizontal, vertical = [], []
    for s in (8.0, 20.0):
        _, info, _ = _information("field-rig", s)
        horizontal.append(np.linalg.eigvalsh(info[:2, :2])[1])  # the better of x, y
        vertical.append(info[2, 2])
    _, park, _ = _information("park-rig", 8.0)
    # the ground fixes the height; only far, sparse objects fix x and y
    assert max(horizontal) < 0.25 * min(vertical), (horizontal, vertical)
    # a wooded park (trunks within a few metres) constrains x and y several times better
    assert np.linalg.eigvalsh(park[:2, :2])[0] > 2.5 * max(horizontal), park


# ------------------------------------------------------------------ worlds, routes, presets
@pytest.mark.parametrize("preset", WEAK)
def test_world_stays_within_its_bounds_and_the_path_is_free(preset):
    cfg, route, world = _scene(preset)
    x0, x1, y0, y1 = world.extent
    vertices = np.vstack([s.vertices for s in world.surfaces])
    assert np.all((vertices[:, 0] >= x0 - 1e-3) & (vertices[:, 0] <= x1 + 1e-3))
    assert np.all((vertices[:, 1] >= y0 - 1e-3) & (vertices[:, 1] <= y1 + 1e-3))
    # the whole route is inside, with world to see beyond its ends
    trail = route.trail_xy
    assert trail[:, 0].min() - x0 > 30.0 and x1 - trail[:, 0].max() > 30.0
    assert trail[:, 1].min() > y0 and trail[:, 1].max() < y1
    # ground under every point of the world: a ray straight down always hits
    rng = np.random.default_rng(0)
    xy = rng.uniform([x0 + 0.5, y0 + 0.5], [x1 - 0.5, y1 - 0.5], (300, 2))
    down = world.cast(np.column_stack([xy, np.full(300, 60.0)]), np.tile([0.0, 0.0, -1.0], (300, 1)))
    assert np.isfinite(down["range"]).all()
    # nothing on the path: rays at sensor height ahead and to both sides stay clear for 1.2 m
    pts = trail[::25]
    heading = np.arctan2(np.gradient(pts[:, 1]), np.gradient(pts[:, 0]))
    origins = np.column_stack([pts, world.terrain.height(pts[:, 0], pts[:, 1]) + cfg.sensor_height])
    for turn in (0.0, np.pi / 2, -np.pi / 2):
        dirs = np.column_stack([np.cos(heading + turn), np.sin(heading + turn), np.zeros(len(pts))])
        assert world.cast(origins, dirs)["range"].min() > 1.2, turn


@pytest.mark.parametrize("preset", WEAK)
def test_same_seed_same_world_and_scan_other_seed_other_world(preset):
    cfg = sim_config(preset, seed=5, duration=DURATION[preset])
    motion = cfg.duration - cfg.rest_duration - 0.15 - (1.0 if cfg.route == "loop" else 0.0)

    def world(seed: int):
        route, _ = build_route(cfg, _rng(seed, _ROUTE), motion)
        return route, build_world(cfg, route, _rng(seed, _WORLD))

    (ra, a), (_, b), (_, c) = world(5), world(5), world(6)
    for sa, sb in zip(a.surfaces, b.surfaces, strict=True):
        assert np.array_equal(sa.vertices, sb.vertices) and np.array_equal(sa.reflectivity, sb.reflectivity)
    assert any(sa.vertices.shape != sc.vertices.shape or not np.array_equal(sa.vertices, sc.vertices)
               for sa, sc in zip(a.surfaces, c.surfaces, strict=True))
    pose = _pose(cfg, ra, a, 5.0)
    assert np.array_equal(_features(a, pose, 1)[1], _features(b, pose, 1)[1])


def test_presets_put_the_real_rig_sensors_into_the_weak_worlds():
    scene_fields = {"preset", "world", "route", "duration", "world_margin"}
    for weak, rig in (("field-rig", "park-rig"), ("corridor-rig", "park-rig"),
                      ("street-vehicle", "vehicle-urban")):
        a, b = PRESETS[weak].to_dict(), PRESETS[rig].to_dict()
        assert {k for k in a if a[k] != b[k]} <= scene_fields, weak
        assert PRESETS[weak].imu_model == "3dm-gx5-25" and PRESETS[weak].gps_multipath > 0
    assert PRESETS["corridor-rig"].route == PRESETS["street-vehicle"].route == "straight"


def test_straight_worlds_refuse_other_routes_and_urban_refuses_a_straight_one():
    with pytest.raises(SimError, match="route = 'straight'"):
        sim_config("corridor-rig", route="loop")
    with pytest.raises(SimError, match="street grid"):
        sim_config("urban", route="straight")
    route, _ = build_route(sim_config("corridor-rig", duration=20.0), _rng(0, _ROUTE), 17.0)
    assert route.kind == "straight" and np.ptp(route.xy[:, 1]) == 0.0
    # longer than the bag can drive: the bag ends while moving, inside the world
    assert route.length > 20.0 * sim_config("corridor-rig").speed
