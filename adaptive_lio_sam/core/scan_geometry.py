"""What a spinning lidar's geometry says about each point, for clouds that lack a field and
for the range image: the column from the azimuth (:func:`azimuth_columns`, LIO-SAM's formula;
:func:`sequential_columns` for Livox), the ring from the elevation angle
(:class:`ElevationRings`, a 1D clustering that copes with non-uniform beam spacing and a laser
mount offset) and the time from the azimuth and the spin direction (:func:`times_from_azimuth`).
No ROS.
"""
from __future__ import annotations

from collections import deque

import numpy as np

from .raw_scan import CloudFormatError

__all__ = [
    "DEFAULT_SWEEP",
    "StampPeriod",
    "ElevationRings",
    "times_from_azimuth",
    "azimuth_columns",
    "azimuth_columns_xy",
    "point_ranges",
    "sequential_columns",
]

# --------------------------------------------------------------------------------------------
# Fallbacks: rings from elevation, times from azimuth
# --------------------------------------------------------------------------------------------
def _lloyd_1d(x_sorted: np.ndarray, centers: np.ndarray, iters: int) -> np.ndarray:
    k = centers.shape[0]
    for _ in range(iters):
        label = np.searchsorted(0.5 * (centers[1:] + centers[:-1]), x_sorted)
        count = np.bincount(label, minlength=k)
        total = np.bincount(label, weights=x_sorted, minlength=k)
        new = np.sort(np.where(count > 0, total / np.maximum(count, 1), centers))
        if np.allclose(new, centers, rtol=0, atol=1e-9):
            return new
        centers = new
    return centers


def _merge_split_move(x_sorted: np.ndarray, centers: np.ndarray) -> np.ndarray | None:
    """The best "merge two neighbouring clusters, split another in two" move if it lowers the
    squared error, else None. Lloyd's iterations alone can keep one beam split in two halves
    while two other beams share a cluster; this move undoes exactly that."""
    n, k = x_sorted.shape[0], centers.shape[0]
    edges = np.r_[0, np.searchsorted(x_sorted, 0.5 * (centers[1:] + centers[:-1])), n]
    c1 = np.r_[0.0, np.cumsum(x_sorted)]
    c2 = np.r_[0.0, np.cumsum(x_sorted * x_sorted)]

    def sse(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        cnt = np.maximum(b - a, 1)
        s = c1[b] - c1[a]
        return np.maximum(c2[b] - c2[a] - s * s / cnt, 0.0)

    own = sse(edges[:-1], edges[1:])
    merge_cost = sse(edges[:-2], edges[2:]) - own[:-1] - own[1:]
    # best split of every cluster: try every cut position m inside it (vectorized over all m)
    # both halves must look like a beam (a quarter of the mean share at least): cutting off a
    # few outliers would lower the error too, without being a beam
    min_size = max(1, n // (4 * k))
    m = np.arange(1, n)
    cluster = np.searchsorted(edges, m, side="right") - 1
    inside = (m - edges[cluster] >= min_size) & (edges[cluster + 1] - m >= min_size)
    m, cluster = m[inside], cluster[inside]
    if m.size == 0:
        return None
    cost = sse(edges[cluster], m) + sse(m, edges[cluster + 1])
    best_cost = np.full(k, np.inf)
    np.minimum.at(best_cost, cluster, cost)
    gain = own - best_cost
    j = int(np.argmin(merge_cost))
    gain[[j, j + 1]] = -np.inf          # the split must be of another cluster
    i = int(np.argmax(gain))
    if not gain[i] > merge_cost[j] * (1 + 1e-9) + 1e-15:
        return None
    sel = cluster == i
    cut = int(m[sel][np.argmin(cost[sel])])
    a, b = edges[i], edges[i + 1]
    halves = [x_sorted[a:cut].mean(), x_sorted[cut:b].mean()]
    merged = x_sorted[edges[j]:edges[j + 2]].mean()
    keep = np.delete(centers, [i, j, j + 1])
    return np.sort(np.r_[keep, halves, merged])


def _kmeans_1d(x_sorted: np.ndarray, k: int, centers: np.ndarray | None = None,
               iters: int = 50, repair: bool = True) -> np.ndarray:
    """k-means on sorted 1D data; starts from equal-count groups, which puts one centre per
    beam whatever the (non-uniform) beam spacing, as every beam fires equally often, then
    repairs split/merged beams with :func:`_merge_split_move` while that lowers the error."""
    n = x_sorted.shape[0]
    if centers is None:
        centers = x_sorted[((np.arange(k) + 0.5) * n / k).astype(np.int64)]
    centers = _lloyd_1d(x_sorted, centers, iters)
    for _ in range(k if repair else 0):
        moved = _merge_split_move(x_sorted, centers)
        if moved is None:
            break
        centers = _lloyd_1d(x_sorted, moved, iters)
    return centers


class ElevationRings:
    """Ring numbers from elevation angles, for clouds without a ring field.

    Beams are clustered in ``tan(elevation)`` seen from a point ``vertical_offset`` above the
    origin: multi-block sensors like the HDL-64 report points from lasers mounted about 0.2 m
    above their frame's origin, which smears the apparent elevation of near points across
    neighbouring beams. The offset is chosen, once, as the one that fills the range image
    best (each beam fires once per column, so the right rows collide least). Ring 0 is the
    lowest beam (Velodyne's numbering). Later scans reuse the centres, refined by one Lloyd step.
    """

    def __init__(self, n_scan: int, horizon_scan: int,
                 offsets: tuple[float, ...] = tuple(np.round(np.arange(-0.3, 0.301, 0.05), 3))) -> None:
        self.n_scan = n_scan
        self.horizon_scan = horizon_scan
        self.offsets = tuple(sorted(offsets, key=abs))
        self.vertical_offset = 0.0
        self.centers: np.ndarray | None = None

    @property
    def fitted(self) -> bool:
        return self.centers is not None

    def _slope(self, xyz: np.ndarray, offset: float) -> np.ndarray:
        rxy = np.maximum(np.hypot(xyz[:, 0], xyz[:, 1]), 1e-6)
        return (xyz[:, 2] - offset) / rxy

    def fit(self, xyz: np.ndarray) -> ElevationRings:
        xyz = np.asarray(xyz, dtype=float)
        if xyz.shape[0] < 2 * self.n_scan:
            raise CloudFormatError(f"{xyz.shape[0]} points are too few to estimate {self.n_scan} "
                                   "rings from elevation angles")
        cols = azimuth_columns(xyz, self.horizon_scan)
        # centres from a quarter of the points (sorted, so every beam keeps its share): 4x faster
        stride = max(1, min(4, xyz.shape[0] // (50 * self.n_scan)))
        best = None
        for offset in self.offsets:
            s = self._slope(xyz, offset)
            centers = _kmeans_1d(np.sort(s)[::stride], self.n_scan)
            label = np.searchsorted(0.5 * (centers[1:] + centers[:-1]), s)
            occupied = np.zeros(self.n_scan * self.horizon_scan, bool)
            occupied[label * self.horizon_scan + cols] = True
            filled = int(occupied.sum())
            # ties go to the smallest offset (sorted by |offset|): a strict gain is needed
            if best is None or filled > best[0]:
                best = (filled, offset, centers)
        _, self.vertical_offset, self.centers = best
        return self

    def assign(self, xyz: np.ndarray, refine: bool = True) -> np.ndarray:
        """Ring of each point (N,) int64; fits on first use."""
        xyz = np.asarray(xyz, dtype=float)
        if self.centers is None:
            self.fit(xyz)
        s = self._slope(xyz, self.vertical_offset)
        if refine and s.shape[0] >= 2 * self.n_scan:
            self.centers = _kmeans_1d(np.sort(s), self.n_scan, self.centers, iters=1, repair=False)
        return np.searchsorted(0.5 * (self.centers[1:] + self.centers[:-1]), s).astype(np.int64)


# s, the sweep of a cloud without per-point time before any stamp spacing is known (10 Hz)
DEFAULT_SWEEP = 0.1


class StampPeriod:
    """A spinning lidar's sweep length from its clouds' stamps: the median spacing of recent
    distinct stamps. Every cloud must be counted, whatever is done with it: counting only the
    processed ones (the mapping gate skips some) would make the sweep look longer."""

    def __init__(self, default: float = DEFAULT_SWEEP, window: int = 50) -> None:
        self.default = default
        self._last_ns: int | None = None
        self._spacings: deque[int] = deque(maxlen=window)

    def add(self, stamp_ns: int) -> None:
        """One cloud's stamp (ns); repeated or older stamps do not count."""
        stamp_ns = int(stamp_ns)
        if self._last_ns is not None and 0 < stamp_ns - self._last_ns < 1_000_000_000:
            self._spacings.append(stamp_ns - self._last_ns)
        if self._last_ns is None or stamp_ns > self._last_ns:
            self._last_ns = stamp_ns

    @property
    def seconds(self) -> float:
        return float(np.median(self._spacings)) * 1e-9 if self._spacings else self.default


def times_from_azimuth(xyz: np.ndarray, scan_period: float) -> tuple[np.ndarray, bool]:
    """Per-point times (N,) in [0, scan_period) from the azimuth swept since the first point,
    and whether the spin was taken as clockwise (seen from above, the Velodyne/Ouster default).

    The direction is read from the storage order (the sign of the typical azimuth step
    between consecutive points); an order without a dominant direction is taken as clockwise.
    """
    xyz = np.asarray(xyz, dtype=float)
    if xyz.shape[0] == 0:
        return np.zeros(0), True
    az = np.arctan2(xyz[:, 1], xyz[:, 0])
    step = np.angle(np.exp(1j * np.diff(az)))
    # lasers of one column share an azimuth: only the steps between columns tell the direction
    moving = step[np.abs(step) > 1e-6]
    clockwise = not (moving.size and np.count_nonzero(moving > 0) > 0.6 * moving.size)
    swept = (az[0] - az) if clockwise else (az - az[0])
    return np.mod(swept, 2 * np.pi) / (2 * np.pi) * scan_period, clockwise


def _round_half_away(v: np.ndarray) -> np.ndarray:
    # C++ round(), which LIO-SAM's column formula uses (numpy rounds half to even)
    return np.sign(v) * np.floor(np.abs(v) + 0.5)


def azimuth_columns(xyz: np.ndarray, horizon_scan: int) -> np.ndarray:
    """LIO-SAM's column of each point for spinning lidars (Velodyne, Ouster): column 0 at the
    back, increasing clockwise seen from above."""
    return azimuth_columns_xy(xyz[:, 0], xyz[:, 1], horizon_scan)


def azimuth_columns_xy(x: np.ndarray, y: np.ndarray, horizon_scan: int) -> np.ndarray:
    """:func:`azimuth_columns` from the x and y columns (N,)."""
    # in place (a scan's worth of temporaries costs as much as the arithmetic): the same as
    # -_round_half_away((degrees(arctan2(x, y)) - 90) / (360 / horizon_scan)) + horizon_scan // 2
    v = np.arctan2(x, y)
    np.degrees(v, out=v)
    v -= 90.0
    v /= 360.0 / horizon_scan
    col = np.abs(v)
    col += 0.5
    np.floor(col, out=col)
    col *= np.sign(v, out=v)
    np.negative(col, out=col)
    col += horizon_scan // 2
    col[col >= horizon_scan] -= horizon_scan
    return col.astype(np.int64)


def point_ranges(xyz: np.ndarray) -> np.ndarray:
    """``np.linalg.norm(xyz, axis=1)`` of (N, 3) points, bit for bit (the same sum in the same
    order), in a fifth of its time (no reduction machinery over rows of three)."""
    return column_ranges(xyz[:, 0], xyz[:, 1], xyz[:, 2])


def column_ranges(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> np.ndarray:
    """:func:`point_ranges` of points given as coordinate columns (N,) each."""
    out = x * x
    out += y * y
    out += z * z
    return np.sqrt(out, out=out)


def sequential_columns(ring: np.ndarray) -> np.ndarray:
    """Livox: the n-th point of a ring (in arrival order) goes to column n."""
    ring = np.asarray(ring, dtype=np.int64)
    if ring.shape[0] == 0:
        return np.zeros(0, np.int64)
    order = np.argsort(ring, kind="stable")
    sorted_ring = ring[order]
    first = np.searchsorted(sorted_ring, sorted_ring, side="left")
    col = np.empty(ring.shape[0], np.int64)
    col[order] = np.arange(ring.shape[0]) - first
    return col
