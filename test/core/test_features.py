"""Feature extraction: LIO-SAM's curvature, masks and greedy edge pick on hand-made rings, and
edge / flat precision on a raycast scene of walls, a box and poles with known geometry."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.core.cloud_info import (
    CLOUD_INFO_DTYPE,
    LABEL_EDGE,
    LABEL_NONE,
    LABEL_SURFACE,
    CloudInfo,
)
from adaptive_lio_sam.core.cloud_layout import VELODYNE_DTYPE, XYZI_DTYPE
from adaptive_lio_sam.core.features import (
    FeatureExtractor,
    curvature,
    get_feature_extractor,
    ring_positions,
    unreliable_mask,
)
from adaptive_lio_sam.core.projection import ImageProjector, scan_from_points
from adaptive_lio_sam.core.voxel import voxel_downsample


def ring_cloud(ranges_by_ring: list[np.ndarray], columns: list[np.ndarray] | None = None) -> CloudInfo:
    """A cloud info of rings with given ranges, points on a circle (azimuth from the column)."""
    parts = []
    for k, r in enumerate(ranges_by_ring):
        col = np.arange(r.size) if columns is None else columns[k]
        p = np.zeros(r.size, CLOUD_INFO_DTYPE)
        az = col * 2 * np.pi / 1800
        p["x"], p["y"] = r * np.cos(az), r * np.sin(az)
        p["range"], p["ring"], p["column"] = r, k, col
        parts.append(p)
    return CloudInfo(0, np.concatenate(parts))


# ---------------------------------------------------------------------------- formula and masks
def test_curvature_is_lio_sams_squared_range_difference():
    r = np.full(30, 10.0)
    r[15] = 11.0
    pos, length = ring_positions(np.zeros(30, int))
    c, valid = curvature(r, pos, length)
    # at the spike: (10 neighbours x 10 - 10 x 11)^2 = 100; a neighbour within 5 sees it once: 1
    assert c[15] == pytest.approx(100.0)
    assert np.allclose(c[[10, 11, 12, 13, 14, 16, 17, 18, 19, 20]], 1.0)
    assert np.allclose(c[5:10], 0.0) and np.allclose(c[21:25], 0.0)
    # only points with 5 neighbours on each side in the ring have a curvature
    assert valid.tolist() == [False] * 5 + [True] * 20 + [False] * 5


def test_curvature_never_mixes_rings():
    ring = np.repeat([0, 1], 12)
    r = np.r_[np.full(12, 5.0), np.full(12, 50.0)]
    pos, length = ring_positions(ring)
    c, valid = curvature(r, pos, length)
    assert valid.sum() == 4 and np.allclose(c[valid], 0.0)


def test_ring_order_is_required():
    with pytest.raises(ValueError, match="not ordered by ring"):
        ring_positions(np.array([0, 1, 0]))


def test_occlusion_marks_the_far_side_and_parallel_beams_are_masked():
    # ring: a wall at 20 m, then an object at 10 m from index 20 on
    r = np.r_[np.full(20, 20.0), np.full(20, 10.0)]
    col = np.arange(40)
    mask = unreliable_mask(r, col, np.zeros(40, int))
    # LIO-SAM marks the 6 far points before the jump (i-5 .. i), not the near object
    assert np.flatnonzero(mask).tolist() == [14, 15, 16, 17, 18, 19]
    # the same jump across a column gap of 10 or more is not an occlusion
    gap = np.r_[np.arange(20), np.arange(20) + 40]
    assert not unreliable_mask(r, gap, np.zeros(40, int)).any()
    # near then far: the 6 far points after the jump are marked
    mask2 = unreliable_mask(r[::-1].copy(), col, np.zeros(40, int))
    assert np.flatnonzero(mask2).tolist() == [20, 21, 22, 23, 24, 25]
    # a surface almost parallel to the beam: each neighbour more than 2 % of the range away
    r3 = np.full(20, 10.0)
    r3[10] = 10.25
    r3[11] = 10.5
    assert 10 in np.flatnonzero(unreliable_mask(r3, np.arange(20), np.zeros(20, int)))


def test_at_most_twenty_edges_per_sector_and_neighbours_suppressed():
    # one ring of 1210 points with a spike every 3 points: every point but the first/last 5 is
    # a candidate, the greedy pick must space edges > 5 apart and stop at 20 in each of 6 sectors
    r = np.full(1210, 10.0)
    r[::3] = 10.15   # curvature (8 x 0.15)^2 = 1.44 at the spikes, <= 0.36 between; no mask
    fe = FeatureExtractor(edge_threshold=1.0, surf_threshold=0.1, surf_leaf_size=0.0)
    res = fe.extract(ring_cloud([r]))
    edges = res.edge_index
    assert res.n_edges == 6 * 20
    assert np.all(np.diff(edges) > 5)
    sector = (edges - 5) * 6 // 1200
    assert np.bincount(sector, minlength=6).tolist() == [20] * 6
    # a column gap > 10 stops the suppression: edges may then sit next to each other
    col = np.arange(40) * 11
    r2 = np.full(40, 10.0)
    r2[18] = r2[20] = 10.15
    res2 = fe.extract(ring_cloud([r2], [col]))
    assert {18, 20} <= set(res2.edge_index.tolist())


def test_flat_points_and_surface_cloud():
    r = np.full(400, 10.0)
    r[200] = 10.15   # curvature 2.25, its neighbours 0.0225: below the masks' jumps
    fe = FeatureExtractor(edge_threshold=1.0, surf_threshold=0.1, surf_leaf_size=0.0)
    res = fe.extract(ring_cloud([r]))
    labels = res.labels
    assert res.edge_index.tolist() == [200]
    # flat: curvature < 0.1 and not suppressed by the edge (its +-5 neighbours)
    assert labels[205] == LABEL_NONE and labels[194] == LABEL_SURFACE and labels[190] == LABEL_SURFACE
    # LIO-SAM's surface cloud: every interior non-edge point of the ring (leaf 0: no filter)
    fc = res.feature_cloud.points
    assert (fc["label"] == LABEL_EDGE).sum() == 1 and fc["label"][0] == LABEL_EDGE
    assert (fc["label"] == LABEL_SURFACE).sum() == 390 - 1


def test_surface_cloud_is_voxel_filtered_ring_by_ring():
    rng = np.random.default_rng(1)
    rings = [np.sort(rng.uniform(5, 6, 300)) for _ in range(4)]
    ci = ring_cloud(rings)
    ci.points["z"] = 0.01 * np.repeat(np.arange(4), 300)   # rings 1 cm apart: one voxel
    fe = FeatureExtractor(edge_threshold=1e9, surf_threshold=0.1, surf_leaf_size=0.4)
    res = fe.extract(ci)
    surf = res.feature_cloud.points
    pos, length = ring_positions(ci.points["ring"])
    interior = (pos >= 5) & (pos < length - 5)
    for k in range(4):
        sel = interior & (ci.points["ring"] == k)
        xyz = np.c_[ci.points["x"][sel], ci.points["y"][sel], ci.points["z"][sel]].astype(float)
        expected = voxel_downsample(xyz, 0.4)
        got = surf[surf["ring"] == k]
        got_xyz = np.c_[got["x"], got["y"], got["z"]].astype(float)
        # same centroids as filtering that ring alone (a shared grid would merge the rings)
        assert got.shape[0] == expected.shape[0]
        assert np.allclose(np.sort(got_xyz, axis=0), np.sort(expected, axis=0), atol=1e-5)
    assert np.all(np.diff(surf["ring"].astype(int)) >= 0)


def test_surface_cloud_of_rings_too_far_apart_for_one_grid():
    """Rings ~150 km wide: shifted past each other they would leave the voxel keys' reach, so
    they are filtered one at a time, with the same centroids and fields as each ring alone."""
    rng = np.random.default_rng(2)
    rings = [np.sort(rng.uniform(5, 6, 300)) * 3e4 for _ in range(4)]
    ci = ring_cloud(rings)
    ci.points["intensity"] = rng.uniform(0, 100, 1200)
    ci.points["time"] = rng.uniform(0, 0.1, 1200)
    fe = FeatureExtractor(edge_threshold=1e12, surf_threshold=0.1, surf_leaf_size=0.4)
    surf = fe.extract(ci).feature_cloud.points
    pos, length = ring_positions(ci.points["ring"])
    interior = (pos >= 5) & (pos < length - 5)
    want = []
    for k in range(4):
        p = ci.points[interior & (ci.points["ring"] == k)]
        xyz, values = voxel_downsample(np.c_[p["x"], p["y"], p["z"]].astype(float), 0.4,
                                       np.c_[p["intensity"], p["time"], p["column"]].astype(float))
        w = np.zeros(xyz.shape[0], CLOUD_INFO_DTYPE)
        w["x"], w["y"], w["z"] = xyz.T
        w["intensity"], w["time"], w["column"] = values[:, 0], values[:, 1], np.rint(values[:, 2])
        w["ring"], w["range"], w["label"] = k, np.linalg.norm(xyz, axis=1), LABEL_SURFACE
        want.append(w)
    expected = np.zeros(surf.shape[0], CLOUD_INFO_DTYPE)   # field by field: concatenate repacks
    for name in CLOUD_INFO_DTYPE.names:
        expected[name] = np.concatenate([w[name] for w in want])
    assert surf.tobytes() == expected.tobytes()


def _sequential_edge_pick(fe, curv, valid, picked, position, length, ring, column):
    """LIO-SAM's greedy edge pick as a plain loop: sector after sector, largest curvature first,
    each pick suppressing its neighbours up to a column gap over 10 or the ring's end."""
    interior = np.maximum(length - 10, 1)
    sector = ring * fe.n_sectors + np.minimum((position - 5) * fe.n_sectors // interior, fe.n_sectors - 1)
    taken = picked.copy()
    edges = []
    cand = np.flatnonzero(valid & ~picked & (curv > fe.edge_threshold))
    for s in np.unique(sector[cand]):
        count = 0
        for i in sorted(cand[sector[cand] == s], key=lambda i: -curv[i]):   # stable: ties by index
            if taken[i]:
                continue
            edges.append(i)
            count += 1
            taken[i] = True
            for direction in (1, -1):
                j = i
                for _ in range(5):
                    k = j + direction
                    if not (0 <= k < ring.shape[0]) or ring[k] != ring[j] or abs(column[k] - column[j]) > 10:
                        break
                    taken[k] = True
                    j = k
            if count >= fe.max_edges_per_sector:
                break
    return np.sort(np.asarray(edges, dtype=np.int64)), taken


@pytest.mark.parametrize("seed", range(12))
def test_vectorized_edge_pick_makes_the_sequential_picks(seed):
    """The parallel first-independent-set pick equals the greedy loop: short rings (sectors of
    a few points, suppression across sector ends), capped sectors, tied curvatures, gaps."""
    rng = np.random.default_rng(seed)
    lengths = rng.choice([11, 12, 16, 25, 40, 200], size=8)
    ring = np.repeat(np.arange(8), lengths)
    position, length = ring_positions(ring)
    column = np.concatenate([np.cumsum(rng.choice([1, 1, 1, 2, 11, 30], size=k)) for k in lengths])
    curv = np.round(rng.exponential(2.0, ring.shape[0]), 1)      # many ties
    valid = (position >= 5) & (position < length - 5)
    picked = (rng.uniform(size=ring.shape[0]) < 0.1) | ~valid
    fe = FeatureExtractor(edge_threshold=1.0, max_edges_per_sector=int(rng.choice([1, 2, 3, 20])))
    want = _sequential_edge_pick(fe, curv, valid, picked, position, length, ring, column)
    got = fe._pick_edges(curv, valid, picked, position, length, ring, column)
    assert np.array_equal(got[0], want[0]) and np.array_equal(got[1], want[1])


def test_config_factory_uses_lio_sam_parameters():
    from adaptive_lio_sam.config import Params

    fe = get_feature_extractor(Params(edgeThreshold=2.0, surfThreshold=0.2, odometrySurfLeafSize=0.3))
    assert (fe.edge_threshold, fe.surf_threshold, fe.surf_leaf_size) == (2.0, 0.2, 0.3)


# ---------------------------------------------------------------------------- synthetic scene
o3d = pytest.importorskip("open3d")

SENSOR_HEIGHT = 1.8
ROOM = (-14.0, 18.0, -12.0, 16.0)           # x0, x1, y0, y1 of the room's inner walls
POLES = [(5.0, 3.0), (-6.0, 4.0), (7.0, -2.0), (-4.0, -8.0), (10.0, 8.0), (-9.0, -2.0)]
POLE_RADIUS = 0.15
BOX = (6.0, -9.0, 8.0, -7.0, 2.0)            # x0, y0, x1, y1, height


def _box(lo, hi):
    m = o3d.geometry.TriangleMesh.create_box(*(np.asarray(hi) - np.asarray(lo)))
    return m.translate(lo)


def scene():
    x0, x1, y0, y1 = ROOM
    parts = [_box((x0 - 1, y0 - 1, -0.5), (x1 + 1, y1 + 1, 0.0)),
             _box((x0 - 0.5, y0, 0), (x0, y1, 10)), _box((x1, y0, 0), (x1 + 0.5, y1, 10)),
             _box((x0, y0 - 0.5, 0), (x1, y0, 10)), _box((x0, y1, 0), (x1, y1 + 0.5, 10))]
    for px, py in POLES:
        parts.append(o3d.geometry.TriangleMesh.create_cylinder(POLE_RADIUS, 5.0, resolution=96)
                     .translate((px, py, 2.5)))
    bx0, by0, bx1, by1, bh = BOX
    parts.append(_box((bx0, by0, 0), (bx1, by1, bh)))
    s = o3d.t.geometry.RaycastingScene()
    for p in parts:
        s.add_triangles(o3d.t.geometry.TriangleMesh.from_legacy(p))
    return s


def vlp16_scan(s, noise: float, rng: np.random.Generator) -> np.ndarray:
    """A static VLP-16 (16 beams -15..15 deg, 1800 columns) at (0, 0, SENSOR_HEIGHT)."""
    cols = 1800
    az = np.pi - 2 * np.pi * np.arange(cols) / cols
    a, e = np.meshgrid(az, np.radians(np.arange(-15.0, 16.0, 2.0)), indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], -1).reshape(-1, 3)
    rays = np.c_[np.tile([0.0, 0.0, SENSOR_HEIGHT], (d.shape[0], 1)), d].astype(np.float32)
    hit = s.cast_rays(o3d.core.Tensor(rays))["t_hit"].numpy().astype(float)
    ok = np.isfinite(hit)
    r = hit + noise * rng.standard_normal(hit.size)
    out = np.zeros(int(ok.sum()), VELODYNE_DTYPE)
    p = d[ok] * r[ok, None]
    out["x"], out["y"], out["z"] = p[:, 0], p[:, 1], p[:, 2]
    out["ring"] = np.tile(np.arange(16), cols)[ok]
    out["time"] = np.repeat(np.arange(cols) * 0.1 / cols, 16)[ok]
    out["intensity"] = 50.0
    return out


def distance_to_true_edges(p: np.ndarray, poles: bool = True) -> np.ndarray:
    """Distance of world points to the scene's geometric edges: pole surfaces (unless
    ``poles`` is False), the room's vertical corners, wall-ground junctions, the box's edges."""
    x, y, z = p[:, 0], p[:, 1], p[:, 2]
    d = [np.abs(np.hypot(x - px, y - py) - POLE_RADIUS) for px, py in POLES] if poles else []
    x0, x1, y0, y1 = ROOM
    d += [np.hypot(x - cx, y - cy) for cx in (x0, x1) for cy in (y0, y1)]
    d += [np.hypot(np.minimum(np.abs(x - x0), np.abs(x - x1)), z),
          np.hypot(np.minimum(np.abs(y - y0), np.abs(y - y1)), z)]
    bx0, by0, bx1, by1, bh = BOX
    faces = np.stack([np.minimum(np.abs(x - bx0), np.abs(x - bx1)),
                      np.minimum(np.abs(y - by0), np.abs(y - by1)),
                      np.minimum(np.abs(z), np.abs(z - bh))], 1)
    near_box = (x > bx0 - 0.3) & (x < bx1 + 0.3) & (y > by0 - 0.3) & (y < by1 + 0.3) & (z < bh + 0.3)
    d.append(np.where(near_box, np.sort(faces, 1)[:, 1], np.inf))   # 2nd-nearest face = edge
    return np.min(np.stack(d, 1), 1)


def pole_silhouette_margin(p: np.ndarray) -> np.ndarray:
    """For points on a pole: the azimuth (rad) between the point and the nearer silhouette of
    that pole as the sensor sees it; NaN for points elsewhere."""
    out = np.full(p.shape[0], np.nan)
    for px, py in POLES:
        on = (np.hypot(p[:, 0] - px, p[:, 1] - py) < POLE_RADIUS + 0.03) & (p[:, 2] > 0.05)
        dist = np.hypot(px, py)
        half_width = np.arcsin(POLE_RADIUS / dist)
        offset = np.abs(np.angle(np.exp(1j * (np.arctan2(p[on, 1], p[on, 0]) - np.arctan2(py, px)))))
        out[on] = half_width - offset
    return out


@pytest.fixture(scope="module")
def scene_features():
    pts = vlp16_scan(scene(), noise=0.01, rng=np.random.default_rng(0))
    scan = scan_from_points(pts, 0)
    cloud, _ = ImageProjector(16, 1800).project(scan)
    ci = CloudInfo(0, cloud)
    res = FeatureExtractor(1.0, 0.1, 0.4).extract(ci)
    return ci.xyz() + [0.0, 0.0, SENSOR_HEIGHT], res


def test_edges_lie_on_poles_corners_and_junctions(scene_features):
    xyz, res = scene_features
    e = res.edge_index
    d = distance_to_true_edges(xyz[e])
    # 0.2 m: 3 columns (0.2 deg) at 20 m, the spread of a corner's curvature peak over the
    # 5-neighbour window; edges off the true edges by more are false detections.
    # Precision bound 0.95 (achieved: 1.0 with 1 cm range noise)
    assert e.size > 100
    assert (d < 0.2).mean() > 0.95
    for px, py in POLES:                     # every pole is found
        assert (np.hypot(xyz[e, 0] - px, xyz[e, 1] - py) < POLE_RADIUS + 0.05).sum() >= 5
    x0, x1, y0, y1 = ROOM
    for cx in (x0, x1):                      # every room corner (18-24 m away) is found
        for cy in (y0, y1):
            assert (np.hypot(xyz[e, 0] - cx, xyz[e, 1] - cy) < 0.3).sum() >= 3


def test_flat_points_lie_on_planes_away_from_edges(scene_features):
    xyz, res = scene_features
    f = res.flat_index
    assert f.size > 10000
    # on a pole only where the whole curvature window (5 columns of 0.2 deg each side) is on
    # it: the near, wide poles (>= 12 columns) have a smooth middle; their silhouette never.
    # One column of slack: the silhouette falls anywhere between two columns.
    margin = pole_silhouette_margin(xyz[f])
    on_pole = np.isfinite(margin)
    assert np.all(margin[on_pole] > np.radians(5 * 0.2) - np.radians(0.2))
    # elsewhere 0.1 m from every edge: the window of a flat point must lie on one plane.
    # Precision bound 0.95 (achieved 0.98: points just beside the concave corners and the
    # wall-ground junctions, where the kink is below surfThreshold)
    assert (distance_to_true_edges(xyz[f[~on_pole]], poles=False) > 0.1).mean() > 0.95
    assert np.all(res.labels[res.edge_index] == LABEL_EDGE)
    assert res.n_surface < f.size   # the 0.4 m voxel filter thins the surface cloud


@pytest.mark.realdata
def test_kitti_scan_runs_through_projection_and_features(shared_data):
    d = shared_data("kitti_mini", "07")
    raw = np.fromfile(d / "velodyne" / "000003.bin", np.float32).reshape(-1, 4)
    pts = np.zeros(raw.shape[0], XYZI_DTYPE)
    pts["x"], pts["y"], pts["z"], pts["intensity"] = raw.T
    proj = ImageProjector(64, 2083, max_range=120.0)
    cloud, stats = proj.project(proj.complete(scan_from_points(pts, 0)))
    res = FeatureExtractor(1.0, 0.1, 0.4).extract(CloudInfo(0, cloud))
    # features for mapping: LIO-SAM needs >= 10 edges and >= 100 surface points
    assert res.n_edges > 10 * 10 and res.n_surface > 100 * 10
    assert res.n_edges <= 64 * 6 * 20
