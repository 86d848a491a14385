"""Voxel-grid downsampling (PCL's VoxelGrid semantics: one centroid per occupied voxel)."""
from __future__ import annotations

import numpy as np

__all__ = ["voxel_keys", "voxel_downsample", "voxel_downsample_indices"]

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1


def voxel_keys(xyz: np.ndarray, leaf: float) -> np.ndarray:
    """One int64 key per point for the voxel of edge ``leaf`` holding it (+-1e6 voxels a side)."""
    ijk = np.floor(np.asarray(xyz, dtype=np.float64) / leaf).astype(np.int64) + _OFFSET
    ijk &= _MASK
    return (ijk[:, 0] << (2 * _BITS)) | (ijk[:, 1] << _BITS) | ijk[:, 2]


def voxel_downsample(xyz: np.ndarray, leaf: float, values: np.ndarray | None = None):
    """Centroid of the points in each occupied voxel.

    ``values`` (N,) or (N, K) are averaged the same way and returned as a second result.
    ``leaf <= 0`` returns the input unchanged.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if leaf <= 0 or xyz.shape[0] == 0:
        return (xyz, values) if values is not None else xyz
    _, inverse, counts = np.unique(voxel_keys(xyz, leaf), return_inverse=True, return_counts=True)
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
