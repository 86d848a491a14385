from __future__ import annotations

import numpy as np

from adaptive_lio_sam.core.voxel import voxel_downsample, voxel_downsample_indices


def test_one_centroid_per_voxel():
    rng = np.random.default_rng(1)
    centers = np.array([[0.5, 0.5, 0.5], [10.5, -3.5, 2.5], [-0.5, -0.5, -0.5]])
    pts = np.concatenate([c + rng.uniform(-0.4, 0.4, size=(50, 3)) for c in centers])
    out, val = voxel_downsample(pts, 1.0, values=np.repeat([1.0, 2.0, 3.0], 50))
    assert out.shape == (3, 3)
    order = np.argsort(val)
    assert np.allclose(val[order], [1, 2, 3])
    for k in range(len(centers)):
        assert np.allclose(out[order][k], pts[50 * k:50 * (k + 1)].mean(axis=0))


def test_negative_coordinates_and_indices():
    pts = np.array([[-0.1, 0, 0], [0.1, 0, 0], [-0.2, 0, 0]])
    assert voxel_downsample(pts, 1.0).shape[0] == 2  # -0.1 and -0.2 share the voxel [-1, 0)
    assert list(voxel_downsample_indices(pts, 1.0)) == [0, 1]


def test_zero_leaf_is_identity():
    pts = np.random.default_rng(0).normal(size=(10, 3))
    assert np.array_equal(voxel_downsample(pts, 0.0), pts)


def test_voxel_groups_give_numpy_unique_exactly():
    """The voxel labelling sorts runs of equal consecutive keys only, and sorts compact keys with
    the positions packed in: for ordered points (runs), unordered ones (no runs), a single point,
    a single voxel and points wider apart than the packed sort can hold (the argsort path) it
    must be np.unique's result exactly, ``first`` each voxel's first point, and the centroids
    bit for bit the plain bincount of np.unique's labels."""
    from adaptive_lio_sam.core.voxel import voxel_groups, voxel_keys

    rng = np.random.default_rng(3)
    # a ring-like sweep: points in angular order, several per voxel in a row, revisits later
    angle = np.sort(rng.uniform(0, 4 * np.pi, 5000))
    ordered = np.column_stack([8 * np.cos(angle), 8 * np.sin(angle), rng.normal(0, 0.05, 5000)])
    wide = rng.normal(0.0, 2e5, (4000, 3))    # ~2^40 cells of 0.4 m: + 12 bits of position > 63
    wide[:2000] = np.repeat(wide[:1000], 2, axis=0)  # runs there too
    for pts in (ordered, rng.permutation(ordered), ordered[:1], np.zeros((7, 3)), wide, wide[::-1]):
        keys = voxel_keys(pts, 0.4)
        unique, *want = np.unique(keys, return_inverse=True, return_counts=True)
        inverse, counts, first = voxel_groups(pts[:, 0], pts[:, 1], pts[:, 2], 0.4)
        assert np.array_equal(inverse, want[0]) and np.array_equal(counts, want[1])
        assert np.array_equal(keys[first], unique)
        assert np.array_equal(first, [np.flatnonzero(inverse == v)[0] for v in range(unique.shape[0])])
        out = voxel_downsample(pts, 0.4)
        plain = np.stack([np.bincount(want[0], weights=pts[:, k]) / want[1] for k in range(3)], axis=1)
        assert out.tobytes() == plain.tobytes()


def test_voxel_keys_pack_the_floor_indices():
    """Each key packs floor(x / leaf), floor(y / leaf), floor(z / leaf) (offset by 2^20, 21 bits
    each): equal keys exactly for points of one voxel, negative coordinates included."""
    from adaptive_lio_sam.core.voxel import voxel_keys

    rng = np.random.default_rng(4)
    xyz = rng.normal(0.0, 50.0, (3000, 3))
    ijk = np.floor(xyz / 0.4).astype(np.int64) + (1 << 20)
    want = (ijk[:, 0] << 42) | (ijk[:, 1] << 21) | ijk[:, 2]
    assert np.array_equal(voxel_keys(xyz, 0.4), want)
    assert voxel_keys(np.zeros((0, 3)), 0.4).shape == (0,)
