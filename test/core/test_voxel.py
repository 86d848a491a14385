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


def test_run_sorting_gives_numpy_unique_exactly():
    """The voxel labelling sorts runs of equal consecutive keys only: for ordered points (runs),
    unordered ones (no runs), a single point and a single voxel it must be np.unique's result
    exactly, and the centroids bit for bit the plain bincount of np.unique's labels."""
    from adaptive_lio_sam.core.voxel import _unique_inverse_counts, voxel_keys

    rng = np.random.default_rng(3)
    # a ring-like sweep: points in angular order, several per voxel in a row, revisits later
    angle = np.sort(rng.uniform(0, 4 * np.pi, 5000))
    ordered = np.column_stack([8 * np.cos(angle), 8 * np.sin(angle), rng.normal(0, 0.05, 5000)])
    for pts in (ordered, rng.permutation(ordered), ordered[:1], np.zeros((7, 3))):
        keys = voxel_keys(pts, 0.4)
        want = np.unique(keys, return_inverse=True, return_counts=True)
        got = _unique_inverse_counts(keys)
        assert all(np.array_equal(w, g) for w, g in zip(want, got, strict=True))
        _, inverse, counts = want
        out = voxel_downsample(pts, 0.4)
        plain = np.stack([np.bincount(inverse, weights=pts[:, k]) / counts for k in range(3)], axis=1)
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
