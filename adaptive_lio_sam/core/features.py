"""Edge and surface features of a deskewed scan (LIO-SAM's ``featureExtraction``), without ROS.

Works on a cloud info ordered by ring then column (see :mod:`.cloud_info`):

- curvature of each point from the ranges of its 5 neighbours on each side within its ring:
  ``c = (sum(r[i-5..i+5]) - 11 r[i])^2`` (points closer than 5 to a ring's end have none);
- masks: points behind an occlusion boundary (a range jump over 0.3 m between neighbours
  less than 10 columns apart marks the 6 points on the far side) and points on surfaces
  nearly parallel to the beam (both neighbours differ by more than 2 % of the range);
- each ring split into 6 sectors; per sector at most 20 edge points with curvature above
  ``edgeThreshold``, greedily from the largest, each suppressing its 5 neighbours on each
  side unless a column gap over 10 separates them;
- flat points: unmasked, unsuppressed points with curvature below ``surfThreshold``
  (``LABEL_SURFACE`` in the labelled scan);
- the surface cloud for mapping, as LIO-SAM builds it: every non-edge point of each ring's
  interior, voxel-filtered per ring with ``odometrySurfLeafSize``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .cloud_info import CLOUD_INFO_DTYPE, LABEL_EDGE, LABEL_NONE, LABEL_SURFACE, CloudInfo
from .scan_geometry import column_ranges
from .voxel import voxel_groups, voxel_means

__all__ = [
    "FeatureExtractor",
    "FeatureResult",
    "ring_positions",
    "curvature",
    "unreliable_mask",
    "get_feature_extractor",
]

NEIGHBOURS = 5
# LIO-SAM's constants (featureExtraction.cpp)
OCCLUSION_DEPTH_JUMP = 0.3      # m
OCCLUSION_MAX_COLUMN_GAP = 10   # columns
PARALLEL_BEAM_RATIO = 0.02
SUPPRESSION_MAX_COLUMN_GAP = 10
# voxel keys hold +-2^20 voxels per axis (core/voxel.py)
_VOXEL_KEY_REACH = float(1 << 20) - 4.0


def ring_positions(ring: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Position of each point within its ring and the length of that ring, for a ring-sorted
    cloud: both (N,) int64."""
    ring = np.asarray(ring)
    n = ring.shape[0]
    if n == 0:
        return np.zeros(0, np.int64), np.zeros(0, np.int64)
    if np.any(ring[1:] < ring[:-1]):
        raise ValueError("the cloud info is not ordered by ring: features need LIO-SAM's "
                         "ring-then-column order (as image projection produces it)")
    starts = np.flatnonzero(np.r_[True, ring[1:] != ring[:-1]])
    lengths = np.diff(np.r_[starts, n])
    position = np.arange(n)
    position -= np.repeat(starts, lengths)
    return position, np.repeat(lengths, lengths)


def curvature(rng: np.ndarray, position: np.ndarray, length: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """LIO-SAM's curvature (N,) and the mask of points that have one (5 neighbours each side
    in the same ring); points without one get 0."""
    rng = np.asarray(rng, dtype=np.float64)
    n = rng.shape[0]
    valid = (position >= NEIGHBOURS) & (position < length - NEIGHBOURS)
    out = np.zeros(n)
    idx = np.flatnonzero(valid)
    if idx.size:
        csum = np.empty(n + 1)      # [0, cumsum(rng)]
        csum[0] = 0.0
        np.cumsum(rng, out=csum[1:])
        window = csum.take(idx + (NEIGHBOURS + 1))
        window -= csum.take(idx - NEIGHBOURS)
        diff = rng.take(idx)
        diff *= 2 * NEIGHBOURS + 1
        np.subtract(window, diff, out=diff)
        diff *= diff
        out[idx] = diff
    return out, valid


def unreliable_mask(rng: np.ndarray, column: np.ndarray, ring: np.ndarray) -> np.ndarray:
    """Points that must not become features: occluded ones and beam-parallel ones (N,) bool."""
    rng = np.asarray(rng, dtype=np.float64)
    column = np.asarray(column, dtype=np.int64)
    n = rng.shape[0]
    if n < 2:
        return np.zeros(n, bool)
    same = ring[1:] == ring[:-1]
    close = same & (np.abs(column[1:] - column[:-1]) < OCCLUSION_MAX_COLUMN_GAP)
    d1, d2 = rng[:-1], rng[1:]
    # difference array: +1 where a marked run starts, -1 one past its end
    marks = np.zeros(n + NEIGHBOURS + 3, np.int64)
    far_first = np.flatnonzero(close & (d1 - d2 > OCCLUSION_DEPTH_JUMP))      # i far, i+1 near
    np.add.at(marks, np.maximum(far_first - NEIGHBOURS, 0), 1)
    np.add.at(marks, far_first + 1, -1)
    far_second = np.flatnonzero(close & (d2 - d1 > OCCLUSION_DEPTH_JUMP))     # i near, i+1 far
    np.add.at(marks, far_second + 1, 1)
    np.add.at(marks, np.minimum(far_second + NEIGHBOURS + 2, n), -1)
    mask = np.cumsum(marks)[:n] > 0
    # beam parallel to the surface: both neighbours (same ring) differ by > 2 % of the range
    inner = np.zeros(n, bool)
    inner[1:-1] = same[:-1] & same[1:]
    left = np.empty(n)      # |previous range - range|, the previous of the first being 0
    left[0] = 0.0 - rng[0]
    np.subtract(rng[:-1], rng[1:], out=left[1:])
    np.abs(left, out=left)
    right = np.empty(n)     # |next range - range|, the next of the last being 0
    right[-1] = 0.0 - rng[-1]
    np.subtract(rng[1:], rng[:-1], out=right[:-1])
    np.abs(right, out=right)
    mask |= inner & (left > PARALLEL_BEAM_RATIO * rng) & (right > PARALLEL_BEAM_RATIO * rng)
    return mask


def _suppression_extents(column: np.ndarray, ring: np.ndarray, index: np.ndarray
                         ) -> tuple[np.ndarray, np.ndarray]:
    """How many neighbours (0..5) forward / backward the points ``index`` suppress when picked:
    the run stops at the first column gap over 10 (LIO-SAM's rule) or at the ring's end."""
    n = column.shape[0]
    linked = np.zeros(n + 1, bool)   # linked[i]: point i and i+1 are within the gap
    if n > 1:
        linked[:-2] = ((ring[1:] == ring[:-1])
                       & (np.abs(column[1:] - column[:-1]) <= SUPPRESSION_MAX_COLUMN_GAP))
    fwd = np.zeros(index.shape[0], np.int64)
    bwd = np.zeros(index.shape[0], np.int64)
    run_f = np.ones(index.shape[0], bool)
    run_b = np.ones(index.shape[0], bool)
    for step in range(1, NEIGHBOURS + 1):
        run_f &= linked[np.minimum(index + step - 1, n)]
        fwd += run_f
        run_b &= (index - step >= 0) & linked[np.maximum(index - step, 0)]
        bwd += run_b
    return fwd, bwd


def _first_independent_set(conflicts: tuple[np.ndarray, np.ndarray], dropped: np.ndarray) -> np.ndarray:
    """The set a sequential greedy over positions 0, 1, ... picks when a pick excludes its
    conflicting positions and ``dropped`` ones are never picked, in parallel rounds: a position
    is picked once every open position it conflicts with comes after it."""
    earlier, later = conflicts
    state = np.where(dropped, 2, 0).astype(np.int8)      # 0 open, 1 picked, 2 excluded
    while True:
        live = (state.take(earlier) == 0) & (state.take(later) == 0)
        earlier, later = earlier[live], later[live]
        blocked = np.zeros(state.shape[0], bool)
        blocked[later] = True
        new = (state == 0) & ~blocked
        state[new] = 1
        if earlier.shape[0] == 0:
            return state == 1
        state[later[new.take(earlier)]] = 2


@dataclass
class FeatureResult:
    """Features of one scan.

    ``labels`` (N,) labels the input points: LABEL_EDGE, LABEL_SURFACE (flat points) or
    LABEL_NONE; ``curvature`` (N,); ``edge_index`` indices of the edge points in the input;
    ``feature_cloud`` is the cloud info for mapping: the edge points (LABEL_EDGE) followed by
    the voxel-filtered surface cloud (LABEL_SURFACE).
    """

    labels: np.ndarray
    curvature: np.ndarray
    edge_index: np.ndarray
    feature_cloud: CloudInfo

    @property
    def n_edges(self) -> int:
        return int(self.edge_index.shape[0])

    @property
    def n_surface(self) -> int:
        return int(np.count_nonzero(self.feature_cloud.points["label"] == LABEL_SURFACE))

    @property
    def flat_index(self) -> np.ndarray:
        return np.flatnonzero(self.labels == LABEL_SURFACE)


class FeatureExtractor:
    """LIO-SAM's feature extraction (see the module docstring)."""

    def __init__(self, edge_threshold: float = 1.0, surf_threshold: float = 0.1,
                 surf_leaf_size: float = 0.4, *, n_sectors: int = 6, max_edges_per_sector: int = 20) -> None:
        self.edge_threshold = edge_threshold
        self.surf_threshold = surf_threshold
        self.surf_leaf_size = surf_leaf_size
        self.n_sectors = n_sectors
        self.max_edges_per_sector = max_edges_per_sector

    def extract(self, ci: CloudInfo) -> FeatureResult:
        pts = ci.points
        n = pts.shape[0]
        ring = pts["ring"].astype(np.int64)
        column = pts["column"].astype(np.int64)
        rng = pts["range"].astype(np.float64)
        position, length = ring_positions(ring)
        curv, valid = curvature(rng, position, length)
        picked = unreliable_mask(rng, column, ring) | ~valid
        edge_index, picked = self._pick_edges(curv, valid, picked, position, length, ring, column)

        labels = np.full(n, LABEL_NONE, np.uint8)
        labels[~picked & (curv < self.surf_threshold)] = LABEL_SURFACE
        labels[edge_index] = LABEL_EDGE

        # mapping's surface cloud: all non-edge interior points, voxel-filtered ring by ring
        surface = valid & (labels != LABEL_EDGE)
        surf = self._downsample_per_ring(pts, np.flatnonzero(surface), ring)
        # field by field: the input may be a view with the same fields but another layout
        # (a received message), and concatenating structured arrays would repack them
        feature_points = _empty_points(edge_index.shape[0] + surf.shape[0])
        for name in CLOUD_INFO_DTYPE.names:
            feature_points[name][:edge_index.shape[0]] = pts[name][edge_index]
            feature_points[name][edge_index.shape[0]:] = surf[name]
        feature_points["label"][:edge_index.shape[0]] = LABEL_EDGE
        feature_cloud = CloudInfo(stamp_ns=ci.stamp_ns, points=feature_points, meta=ci.meta,
                                  frame_id=ci.frame_id)
        return FeatureResult(labels=labels, curvature=curv, edge_index=edge_index,
                             feature_cloud=feature_cloud)

    def _pick_edges(self, curv: np.ndarray, valid: np.ndarray, picked: np.ndarray,
                    position: np.ndarray, length: np.ndarray, ring: np.ndarray,
                    column: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Edge indices (sorted) and the updated mask of points no longer available."""
        candidates = np.flatnonzero(valid & ~picked & (curv > self.edge_threshold))
        if candidates.size == 0:
            return np.zeros(0, np.int64), picked
        # sector of each candidate: 6 equal runs of the ring's interior (the integer division
        # for the candidates only: over the whole cloud it took a third of the edge picking)
        interior = np.maximum(length.take(candidates) - 2 * NEIGHBOURS, 1)
        sector = position.take(candidates) - NEIGHBOURS
        sector *= self.n_sectors
        sector //= interior
        np.minimum(sector, self.n_sectors - 1, out=sector)
        sector += ring.take(candidates) * self.n_sectors
        order = np.lexsort((-curv[candidates], sector))
        candidates, sector = candidates[order], sector[order]
        fwd, bwd = _suppression_extents(column, ring, candidates)
        # conflicts: candidates within each other's suppression run (the relation is symmetric:
        # both runs stop at the same column gaps), as (earlier, later) positions in pick order
        slot = np.full(picked.shape[0] + NEIGHBOURS + 1, -1, np.int64)
        slot[candidates] = np.arange(candidates.shape[0])
        first, second = [], []
        for step in range(1, NEIGHBOURS + 1):
            partner = slot.take(candidates + step)
            near = np.flatnonzero((fwd >= step) & (partner >= 0))
            first.append(near)
            second.append(partner.take(near))
        a, b = np.concatenate(first), np.concatenate(second)
        conflicts = (np.minimum(a, b), np.maximum(a, b))
        # the sequential greedy (sector by sector, each from its largest curvature, at most
        # max_edges_per_sector) is the first independent set in pick order of the candidates
        # that come before their sector's last allowed pick; iterate to that fixed point
        heads = np.flatnonzero(np.r_[True, sector[1:] != sector[:-1]])
        dropped = np.zeros(candidates.shape[0], bool)
        while True:
            chosen = _first_independent_set(conflicts, dropped)
            # chosen before each candidate within its sector
            before = np.cumsum(chosen)
            before -= chosen
            before -= np.repeat(before.take(heads), np.diff(np.r_[heads, before.shape[0]]))
            capped = before >= self.max_edges_per_sector
            # a newly capped candidate chosen without the cap may have suppressed one that is
            # not capped: only then (or when the cap shrank) can the set change
            lost = chosen & capped & ~dropped
            chosen &= ~capped
            if not np.any(dropped & ~capped) and not np.any(
                    (lost.take(conflicts[0]) & ~capped.take(conflicts[1]))
                    | (lost.take(conflicts[1]) & ~capped.take(conflicts[0]))):
                break
            dropped = capped
        edges = candidates[chosen]
        # the points the edges suppress (themselves included), and those taken before
        offsets = np.arange(-NEIGHBOURS, NEIGHBOURS + 1)
        inside = (offsets >= -bwd[chosen][:, None]) & (offsets <= fwd[chosen][:, None])
        taken = picked.copy()
        taken[(edges[:, None] + offsets)[inside]] = True
        return np.sort(edges), taken

    def _downsample_per_ring(self, pts: np.ndarray, index: np.ndarray, ring: np.ndarray) -> np.ndarray:
        """PCL VoxelGrid on each ring's points separately, as LIO-SAM, in one pass: every ring
        is shifted along x by a whole number of voxels past the others, which keeps the voxel
        grid and separates the rings."""
        if index.size == 0:
            return np.zeros(0, CLOUD_INFO_DTYPE)
        sel_ring = ring.take(index)
        sel = pts.take(index)       # the selected points' records in one gather
        leaf = self.surf_leaf_size
        if leaf <= 0:
            return _surface_points(sel, sel_ring, *(sel[a].astype(np.float64) for a in "xyz"))
        x = sel["x"].astype(np.float64)
        span = x.max() - x.min()
        shift = (np.ceil(span / leaf) + 2.0) * leaf
        reach = (np.abs(x).max() + sel_ring.max() * shift) / leaf
        if reach >= _VOXEL_KEY_REACH:   # rings too far apart for the voxel keys: ring by ring
            starts = np.flatnonzero(np.r_[True, sel_ring[1:] != sel_ring[:-1]]).tolist()
            parts = [_voxel_surface(sel[a:b], sel_ring[a:b], x[a:b], leaf)
                     for a, b in zip(starts, starts[1:] + [index.shape[0]], strict=True)]
            out = _empty_points(sum(p.shape[0] for p in parts))
            for name in CLOUD_INFO_DTYPE.names:    # np.concatenate would repack the records
                out[name] = np.concatenate([p[name] for p in parts])
            return out
        x += sel_ring * shift
        return _voxel_surface(sel, sel_ring, x, leaf, shift)


def _voxel_surface(sel: np.ndarray, sel_ring: np.ndarray, x: np.ndarray, leaf: float,
                   shift: float = 0.0) -> np.ndarray:
    """The voxel centroids of the records ``sel`` with x coordinates ``x`` (float64, each ring
    shifted by ``shift`` times its number): the averaged fields, the voxel's ring (one per
    voxel, and the mean of equal small integers is exactly that integer: its first point's)."""
    inverse, counts, first = voxel_groups(x, sel["y"], sel["z"], leaf)
    out_ring = sel_ring.take(first)
    cx = voxel_means(inverse, counts, x)
    if shift:
        cx -= out_ring * shift
    return _surface_points(sel, out_ring, cx, voxel_means(inverse, counts, sel["y"]),
                           voxel_means(inverse, counts, sel["z"]), inverse, counts)


def _surface_points(sel: np.ndarray, out_ring: np.ndarray, cx: np.ndarray, cy: np.ndarray,
                    cz: np.ndarray, inverse: np.ndarray | None = None,
                    counts: np.ndarray | None = None) -> np.ndarray:
    """Surface records from float64 coordinates: the other fields averaged over the voxels
    ``inverse`` (or copied from ``sel`` without them), the range from the float64 coordinates."""
    out = _empty_points(cx.shape[0])
    out["x"], out["y"], out["z"] = cx, cy, cz
    for name in ("intensity", "time", "column"):
        value = sel[name] if inverse is None else voxel_means(inverse, counts, sel[name])
        out[name] = np.rint(value) if name == "column" else value
    out["ring"] = out_ring
    out["range"] = column_ranges(cx, cy, cz)     # np.linalg.norm of the (N, 3) points, bit for bit
    out["label"] = LABEL_SURFACE
    return out


def _empty_points(n: int) -> np.ndarray:
    """A CLOUD_INFO_DTYPE array whose fields are all written by the caller: only the word of
    label + padding is zeroed (so that the serialized bytes never carry stale memory)."""
    out = np.empty(n, CLOUD_INFO_DTYPE)
    out.view(np.uint32).reshape(n, CLOUD_INFO_DTYPE.itemsize // 4)[:, -1] = 0
    return out


def get_feature_extractor(params) -> FeatureExtractor:
    """The extractor configured by LIO-SAM's parameters."""
    return FeatureExtractor(params.edgeThreshold, params.surfThreshold, params.odometrySurfLeafSize)
