"""Voxel-grid downsampling (PCL's VoxelGrid semantics: one centroid per occupied voxel)."""
from __future__ import annotations

import numpy as np

__all__ = ["voxel_keys", "voxel_downsample", "voxel_downsample_indices"]

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def voxel_keys(xyz: np.ndarray, leaf: float) -> np.ndarray:
    """One int64 key per point for the voxel of edge ``leaf`` holding it (+-1e6 voxels a side)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    # column by column, in place: 5x faster than the same integer steps on the (N, 3) array
    key = None
    for axis, shift in ((0, 2 * _BITS), (1, _BITS), (2, 0)):
        c = xyz[:, axis] / leaf
        np.floor(c, out=c)
        index = c.astype(np.int64)
        index += _OFFSET
        index &= _MASK
        if shift:
            index <<= shift
        if key is None:
            key = index
        else:
            key |= index
    return key


def _unique_inverse_counts(keys: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``np.unique(keys, return_inverse=True, return_counts=True)``, sorting only the runs of
    equal consecutive keys: a ring-ordered scan has a few points per voxel in a row, so there
    are 3-4x fewer runs than points (the same result, in half the time)."""
    n = keys.shape[0]
    change = np.empty(n, bool)
    change[0] = True
    np.not_equal(keys[1:], keys[:-1], out=change[1:])
    starts = np.flatnonzero(change)
    if starts.shape[0] > 0.7 * n:   # hardly any runs (unordered points): sort them all
        return np.unique(keys, return_inverse=True, return_counts=True)
    unique, run_inverse = np.unique(keys[starts], return_inverse=True)
    inverse = np.repeat(run_inverse, np.diff(np.append(starts, n)))
    return unique, inverse, np.bincount(inverse, minlength=unique.shape[0])


def voxel_downsample(xyz: np.ndarray, leaf: float, values: np.ndarray | None = None):
    """Centroid of the points in each occupied voxel.

    ``values`` (N,) or (N, K) are averaged the same way and returned as a second result.
    ``leaf <= 0`` returns the input unchanged.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if leaf <= 0 or xyz.shape[0] == 0:
        return (xyz, values) if values is not None else xyz
    _, inverse, counts = _unique_inverse_counts(voxel_keys(xyz, leaf))
    n = counts.shape[0]
    out = np.empty((n, 3))
    for k in range(3):
        out[:, k] = np.bincount(inverse, weights=xyz[:, k], minlength=n) / counts
    if values is None:
        return out
    vals = np.asarray(values, dtype=np.float64)
    flat = vals.reshape(vals.shape[0], -1)
    avg = np.stack([np.bincount(inverse, weights=flat[:, j], minlength=n) / counts
                    for j in range(flat.shape[1])], axis=1)
    return out, avg.reshape((n,) + vals.shape[1:])


def voxel_downsample_indices(xyz: np.ndarray, leaf: float) -> np.ndarray:
    """Index of one representative point per voxel (the first one in input order), for when the
    original points (with their fields) must be kept rather than centroids."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if leaf <= 0 or xyz.shape[0] == 0:
        return np.arange(xyz.shape[0])
    _, first = np.unique(voxel_keys(xyz, leaf), return_index=True)
    return np.sort(first)
