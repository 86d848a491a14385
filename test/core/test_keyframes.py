"""KeyframeStore's map-frame cache: bounded (least recently used evicted), always equal to the
stored cloud moved by the current pose, and invalidated by a pose change."""
import numpy as np

from adaptive_lio_sam.core.geometry import make_pose, so3_exp, transform_points
from adaptive_lio_sam.core.keyframes import KeyframeStore


def _store(n: int, limit: int) -> KeyframeStore:
    rng = np.random.default_rng(0)
    store = KeyframeStore(cache_limit=limit)
    for i in range(n):
        pose = make_pose(so3_exp(np.array([0.0, 0.0, 0.1 * i])), np.array([float(i), 0.0, 0.0]))
        store.add(float(i), pose, rng.normal(size=(20, 3)), rng.normal(size=(50, 3)))
    return store


def test_map_cache_is_bounded_and_keeps_the_recently_used():
    store = _store(10, limit=4)
    for i in range(10):
        store.map_clouds(i)
    assert store.cache_bytes() == 4 * (20 + 50) * 3 * 4      # 4 keyframes, float32 x, y, z (map)
    store.map_clouds(6)                                      # 6 becomes the most recent
    store.map_clouds(0)                                      # evicts the least recent: 7
    assert set(store._map_cache) == {8, 9, 6, 0}
    # one stored copy per keyframe, whatever the cache holds, in int16 grid coordinates
    assert store.cloud_bytes() == 10 * (20 + 50) * 3 * 2


def test_cached_clouds_follow_the_current_poses():
    store = _store(5, limit=3)
    for _ in range(2):
        for i in (0, 3, 1, 4, 0, 2):
            corner, surf = store.map_clouds(i)
            c0, s0 = store.clouds(i)
            np.testing.assert_allclose(corner, transform_points(store.poses[i], c0), atol=1e-5)
            np.testing.assert_allclose(surf, transform_points(store.poses[i], s0), atol=1e-5)
        moved = store.poses.copy()
        moved[:, 2, 3] += 1.0                                # a correction lifts every keyframe
        store.set_poses(moved)
    assert store.map_clouds(2)[1][:, 2].mean() > store.clouds(2)[1][:, 2].mean() + 1.5


def test_local_map_selection_thins_recent_keyframes_only_outside_the_recent_window():
    from adaptive_lio_sam.core.keyframes import surrounding_keyframes

    # a straight run, one keyframe per metre and per second: 20 keyframes, 2 m density voxels
    positions = np.column_stack([np.arange(20.0), np.zeros(20), np.zeros(20)])
    stamps = np.arange(20.0)
    with_recent = surrounding_keyframes(positions, stamps, 19.0, search_radius=50.0, density=2.0,
                                        recent_seconds=10.0)
    thinned = surrounding_keyframes(positions, stamps, 19.0, search_radius=50.0, density=2.0,
                                    recent_seconds=0.0)
    # LIO-SAM's window: every keyframe of the last 10 s (stamps 10-19) is in, unthinned
    assert set(range(10, 20)) <= set(with_recent.tolist())
    # without it: about one keyframe per 2 m voxel over the whole run
    assert 9 <= len(thinned) <= 11
    assert np.all(np.diff(positions[thinned, 0]) >= 1.0)
    assert len(with_recent) > len(thinned)


def test_stored_clouds_round_to_the_grid_and_far_clouds_stay_exact():
    from adaptive_lio_sam.core.keyframes import CLOUD_STEP

    rng = np.random.default_rng(1)
    near = rng.uniform(-120.0, 120.0, size=(500, 3))
    far = near.copy()
    far[0] = [250.0, 0.0, 0.0]                     # one point beyond the int16 grid's reach
    store = KeyframeStore()
    store.add(0.0, np.eye(4), near, far)
    corner, surf = store.clouds(0)
    # within half a grid step (plus float32 rounding at 120 m) of what was stored
    assert np.abs(corner - near).max() <= CLOUD_STEP / 2 + 1e-5
    assert np.abs(corner - near).max() > 1e-4           # it was rounded: the grid is in use
    np.testing.assert_array_equal(surf, far.astype(np.float32))   # kept as float32
    assert store.cloud_bytes() == 500 * 3 * 2 + 500 * 3 * 4
