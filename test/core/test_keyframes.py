"""KeyframeStore's map-frame cache: bounded (least recently used evicted), always equal to the
stored cloud moved by the current pose, and invalidated by a pose change."""
import numpy as np
import pytest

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


def _lio_sam_selection(positions, stamps, now, radius, density, recent_seconds):
    """LIO-SAM's extractNearby written out plainly: per density voxel of the positions within
    the radius, the keyframes nearest the voxel's centroid (several on an exact tie, e.g. two
    keyframes in one voxel: which one a KD-tree returns is arbitrary); and the recent ones."""
    from adaptive_lio_sam.core.voxel import voxel_downsample

    near = [i for i in range(len(positions))
            if np.linalg.norm(positions[i] - positions[-1]) <= radius]
    per_voxel = []
    for c in voxel_downsample(positions[near], density):
        d = {i: np.linalg.norm(positions[i] - c) for i in near}
        per_voxel.append({i for i in near if d[i] <= min(d.values()) + 1e-9})
    recent = {i for i in range(len(stamps)) if now - stamps[i] < recent_seconds}
    return per_voxel, recent


def _is_lio_sam_selection(got, per_voxel, recent) -> bool:
    got = set(got)
    return (recent <= got and all(got & tied for tied in per_voxel)
            and got <= recent.union(*per_voxel)
            and len(got - recent) <= len(per_voxel))


def _revisiting_route(n_out: int = 120):
    """Out along x at 1 m per keyframe and second, then back 1.5 m beside the outward pass:
    near the end both passes lie within the search radius."""
    rng = np.random.default_rng(3)
    out = np.column_stack([np.arange(n_out, dtype=float), np.zeros(n_out), np.zeros(n_out)])
    back = out[::-1] + [0.0, 1.5, 0.0]
    positions = np.concatenate([out, back]) + rng.normal(0, 0.05, (2 * n_out, 3))
    return positions, np.arange(2.0 * n_out)


def test_no_cap_is_lio_sam_selection_exactly():
    from adaptive_lio_sam.core.keyframes import surrounding_keyframes

    positions, stamps = _revisiting_route()
    for k in (1, 5, 60, 130, 200, 240):
        p, s = positions[:k], stamps[:k]
        plain = surrounding_keyframes(p, s, s[-1], search_radius=50.0, density=2.0,
                                      recent_seconds=10.0)
        assert _is_lio_sam_selection(plain.tolist(), *_lio_sam_selection(p, s, s[-1], 50.0, 2.0,
                                                                         10.0)), k
        for cap in (0, len(plain), 10 ** 6):    # 0 = no cap; caps that do not bind
            got = surrounding_keyframes(p, s, s[-1], search_radius=50.0, density=2.0,
                                        recent_seconds=10.0, max_count=cap)
            assert got.tolist() == plain.tolist(), (k, cap)


@pytest.mark.parametrize("cap", [12, 25, 40])
def test_cap_keeps_the_recent_window_and_the_nearest_keyframes(cap):
    from adaptive_lio_sam.core.keyframes import surrounding_keyframes

    positions, stamps = _revisiting_route()
    full = surrounding_keyframes(positions, stamps, stamps[-1], search_radius=50.0, density=2.0,
                                 recent_seconds=10.0)
    assert len(full) > 40            # both passes: the cap binds at every value tried
    got = surrounding_keyframes(positions, stamps, stamps[-1], search_radius=50.0, density=2.0,
                                recent_seconds=10.0, max_count=cap)
    assert len(got) == cap
    assert set(got.tolist()) <= set(full.tolist())
    recent = set(np.flatnonzero(stamps[-1] - stamps < 10.0).tolist())
    assert recent <= set(got.tolist())
    # every keyframe dropped is at least as far from the newest as every older one kept
    d = np.linalg.norm(positions - positions[-1], axis=1)
    kept_old = [i for i in got if i not in recent]
    dropped = sorted(set(full.tolist()) - set(got.tolist()))
    assert dropped and kept_old
    assert d[dropped].min() >= d[kept_old].max()
    # both passes are still in: the nearest keyframes of the outward one lie 1.5 m beside
    assert any(i < 120 for i in got)


def test_cap_smaller_than_the_recent_window_keeps_the_newest():
    from adaptive_lio_sam.core.keyframes import surrounding_keyframes

    positions, stamps = _revisiting_route()
    got = surrounding_keyframes(positions, stamps, stamps[-1], search_radius=50.0, density=2.0,
                                recent_seconds=10.0, max_count=4)
    assert got.tolist() == [236, 237, 238, 239]


def test_snapshot_clouds_are_the_gathered_clouds_and_fill_the_cache():
    from adaptive_lio_sam.core.keyframes import clouds_of_snapshot

    store = _store(8, limit=16)
    store.map_clouds(2)                                      # one cached, the others not
    idx = np.array([0, 2, 5, 7])
    snap = store.snapshot(idx)
    parts = clouds_of_snapshot(snap)                         # what a worker thread computes
    for (c, s), (c0, s0) in zip(parts, store.gather(idx), strict=True):
        np.testing.assert_array_equal(c, c0)
        np.testing.assert_array_equal(s, s0)
    fresh = _store(8, limit=16)
    snap = fresh.snapshot(idx)
    fresh.fill_cache(snap, clouds_of_snapshot(snap), fresh.version)
    assert set(fresh._map_cache) == {0, 2, 5, 7}
    # poses changed since the snapshot: its clouds are stale and must not be cached
    stale = _store(8, limit=16)
    snap = stale.snapshot(idx)
    moved = stale.poses.copy()
    moved[:, 0, 3] += 0.5
    stale.set_poses(moved)
    stale.fill_cache(snap, clouds_of_snapshot(snap), stale.version - 1)
    assert not stale._map_cache
