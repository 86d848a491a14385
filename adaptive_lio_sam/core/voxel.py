"""Voxel-grid downsampling (PCL's VoxelGrid semantics: one centroid per occupied voxel).

The voxels come out in the order of their keys (:func:`voxel_keys`: x index, then y, then z),
as ``np.unique`` of the keys orders them; each centroid is the sum of its points in input order
(``np.bincount``) over their count.
"""
from __future__ import annotations

import numpy as np

__all__ = ["voxel_keys", "voxel_groups", "voxel_means", "voxel_downsample", "voxel_downsample_indices"]

_BITS = 21
_OFFSET = 1 << (_BITS - 1)
_MASK = (1 << _BITS) - 1
# below this share of runs of equal consecutive keys, the runs are sorted instead of the points
_RUN_SHARE = 0.7


def _axis_indices(x: np.ndarray, y: np.ndarray, z: np.ndarray, leaf: float) -> list[np.ndarray]:
    """The voxel index of each point along each axis, offset by 2^20 and wrapped to 21 bits."""
    out = []
    # column by column, in place: 5x faster than the same integer steps on an (N, 3) array
    for col in (x, y, z):
        c = np.true_divide(col, leaf, dtype=np.float64)
        np.floor(c, out=c)
        index = c.astype(np.int64)
        index += _OFFSET
        index &= _MASK
        out.append(index)
    return out


def voxel_keys(xyz: np.ndarray, leaf: float) -> np.ndarray:
    """One int64 key per point for the voxel of edge ``leaf`` holding it (+-1e6 voxels a side)."""
    xyz = np.asarray(xyz, dtype=np.float64)
    key, iy, iz = _axis_indices(xyz[:, 0], xyz[:, 1], xyz[:, 2], leaf)
    key <<= 2 * _BITS
    iy <<= _BITS
    key |= iy
    key |= iz
    return key


def _dense_keys(indices: list[np.ndarray]) -> tuple[np.ndarray, int]:
    """Keys numbering the cells of the box the points occupy, x slowest and z fastest: the order
    of :func:`voxel_keys` (the same lexicographic order of the indices) in fewer bits. Also the
    number of cells of the box."""
    lo = [int(a.min()) for a in indices]
    size = [int(a.max()) - first + 1 for a, first in zip(indices, lo, strict=True)]
    ix, iy, iz = indices
    key = ix - lo[0]
    key *= size[1]
    key += iy
    key -= lo[1]
    key *= size[2]
    key += iz
    key -= lo[2]
    return key, size[0] * size[1] * size[2]


def _sort_with_order(keys: np.ndarray, n_cells: int) -> tuple[np.ndarray, np.ndarray]:
    """``keys`` sorted and the stable argsort giving them. When the key and the position fit in
    63 bits together, one plain sort of (key << bits | position): several times faster than
    ``argsort``, and stable since ties are broken by position."""
    m = keys.shape[0]
    bits = max(m - 1, 1).bit_length()
    if (n_cells - 1).bit_length() + bits > 63:
        order = np.argsort(keys, kind="stable")
        return keys[order], order
    packed = np.left_shift(keys, bits)
    packed |= np.arange(m)
    packed.sort()
    order = packed & ((1 << bits) - 1)
    packed >>= bits
    return packed, order


def voxel_groups(x: np.ndarray, y: np.ndarray, z: np.ndarray, leaf: float
                 ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The occupied voxels of edge ``leaf > 0`` of the N >= 1 points (x, y, z), ordered by key:
    ``inverse`` (N,) the voxel of each point, ``counts`` the points per voxel and ``first`` the
    index of each voxel's first point (in input order). ``inverse`` and ``counts`` are
    ``np.unique(voxel_keys(...), return_inverse=True, return_counts=True)``'s exactly.

    A ring-ordered scan has a few points per voxel in a row: then only the runs of equal
    consecutive keys are sorted (3-4x fewer than the points)."""
    key, n_cells = _dense_keys(_axis_indices(x, y, z, leaf))
    n = key.shape[0]
    change = np.empty(n, bool)
    change[0] = True
    np.not_equal(key[1:], key[:-1], out=change[1:])
    starts = np.flatnonzero(change)
    runs = starts.shape[0] < _RUN_SHARE * n
    sorted_keys, order = _sort_with_order(key.take(starts) if runs else key, n_cells)
    m = sorted_keys.shape[0]
    new = np.empty(m, bool)
    new[0] = True
    np.not_equal(sorted_keys[1:], sorted_keys[:-1], out=new[1:])
    label = np.cumsum(new)
    label -= 1
    inverse = np.empty(m, np.intp)
    inverse[order] = label
    heads = np.flatnonzero(new)
    if not runs:
        return inverse, np.diff(np.append(heads, m)), order.take(heads)
    lengths = np.diff(np.append(starts, n))
    counts = np.add.reduceat(lengths.take(order), heads)
    return np.repeat(inverse, lengths), counts, starts.take(order.take(heads))


def voxel_means(inverse: np.ndarray, counts: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Mean of ``values`` (N,) per voxel of :func:`voxel_groups` (summed in input order)."""
    return np.bincount(inverse, weights=values, minlength=counts.shape[0]) / counts


def voxel_downsample(xyz: np.ndarray, leaf: float, values: np.ndarray | None = None):
    """Centroid of the points in each occupied voxel.

    ``values`` (N,) or (N, K) are averaged the same way and returned as a second result.
    ``leaf <= 0`` returns the input unchanged.
    """
    xyz = np.asarray(xyz, dtype=np.float64)
    if leaf <= 0 or xyz.shape[0] == 0:
        return (xyz, values) if values is not None else xyz
    inverse, counts, _ = voxel_groups(xyz[:, 0], xyz[:, 1], xyz[:, 2], leaf)
    n = counts.shape[0]
    out = np.empty((n, 3))
    for k in range(3):
        out[:, k] = voxel_means(inverse, counts, xyz[:, k])
    if values is None:
        return out
    vals = np.asarray(values, dtype=np.float64)
    flat = vals.reshape(vals.shape[0], -1)
    avg = np.stack([voxel_means(inverse, counts, flat[:, j]) for j in range(flat.shape[1])], axis=1)
    return out, avg.reshape((n,) + vals.shape[1:])


def voxel_downsample_indices(xyz: np.ndarray, leaf: float) -> np.ndarray:
    """Index of one representative point per voxel (the first one in input order), for when the
    original points (with their fields) must be kept rather than centroids."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if leaf <= 0 or xyz.shape[0] == 0:
        return np.arange(xyz.shape[0])
    return np.sort(voxel_groups(xyz[:, 0], xyz[:, 1], xyz[:, 2], leaf)[2])
