"""Keyframes of map optimization: poses, their downsampled feature clouds, and the selection of
the surrounding keyframes that make the local map (LIO-SAM's extractSurroundingKeyFrames).

Clouds are stored once, in the lidar frame, as int16 coordinates on a 5 mm grid (+-163 m; a
cloud reaching farther stays float32), half the bytes of float32: memory grows with the
number of keyframes, not scans, and the 2.5 mm rounding is far below the map's 0.2-0.4 m voxels
and a lidar's range noise; their map-frame copies are cached for the most recently used
``cache_limit`` keyframes (the local map's and loop closure's working set; a miss costs one
transform of a few thousand points, ~0.1 ms) and dropped when the poses change (a loop closure
or GPS correction). So a long run holds one copy of every keyframe cloud plus a bounded cache,
not two copies of everything.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from pykdtree.kdtree import KDTree

from .geometry import pose_inverse, rot_to_rpy, transform_points
from .voxel import voxel_downsample

__all__ = ["KeyframeStore", "clouds_of_snapshot", "keyframe_needed", "merge_clouds",
           "surrounding_keyframes"]


def keyframe_needed(last_keyframe_pose: np.ndarray | None, pose: np.ndarray, *,
                     dist_threshold: float, angle_threshold: float) -> bool:
    """LIO-SAM's saveFrame: a new keyframe when the motion since the last one exceeds the
    distance threshold or any of roll/pitch/yaw exceeds the angle threshold."""
    if last_keyframe_pose is None:
        return True
    rel = pose_inverse(last_keyframe_pose) @ pose
    rpy = rot_to_rpy(rel[:3, :3])
    return bool(np.linalg.norm(rel[:3, 3]) >= dist_threshold or np.any(np.abs(rpy) >= angle_threshold))


# Keyframe cloud storage grid (m per int16 step)
CLOUD_STEP = 0.005
_INT16_REACH = CLOUD_STEP * np.iinfo(np.int16).max


def _pack(points: np.ndarray) -> np.ndarray:
    """int16 grid coordinates of a lidar-frame cloud, or float32 when it reaches too far."""
    pts = np.asarray(points, dtype=np.float32)
    if pts.size and float(np.abs(pts).max()) >= _INT16_REACH:
        return pts
    return np.rint(pts * (1.0 / CLOUD_STEP)).astype(np.int16)


def _unpack(stored: np.ndarray) -> np.ndarray:
    if stored.dtype == np.int16:
        return stored.astype(np.float32) * np.float32(CLOUD_STEP)
    return stored


@dataclass
class _Clouds:
    corner: np.ndarray  # (N, 3) lidar frame, int16 grid (see _pack) or float32
    surf: np.ndarray


class KeyframeStore:
    """Poses (K, 4, 4) map <- lidar, stamps, and per-keyframe feature clouds."""

    def __init__(self, cache_limit: int = 256) -> None:
        self._poses = np.zeros((0, 4, 4))
        self._stamps: list[float] = []
        self._clouds: list[_Clouds] = []
        self._map_cache: dict[int, tuple[np.ndarray, np.ndarray]] = {}
        self._cache_limit = cache_limit
        self.version = 0  # bumps whenever poses change: local maps built before are stale

    def __len__(self) -> int:
        return len(self._stamps)

    @property
    def poses(self) -> np.ndarray:
        return self._poses

    @property
    def positions(self) -> np.ndarray:
        return self._poses[:, :3, 3]

    @property
    def stamps(self) -> np.ndarray:
        return np.asarray(self._stamps)

    def add(self, stamp: float, pose: np.ndarray, corner: np.ndarray, surf: np.ndarray) -> int:
        self._poses = np.concatenate([self._poses, np.asarray(pose, dtype=float)[None]], axis=0)
        self._stamps.append(float(stamp))
        self._clouds.append(_Clouds(_pack(corner), _pack(surf)))
        self.version += 1
        return len(self._stamps) - 1

    def set_poses(self, poses: np.ndarray) -> None:
        """Replace all poses (after an optimization that moved them)."""
        poses = np.asarray(poses, dtype=float)
        if poses.shape != self._poses.shape:
            raise ValueError(f"expected {self._poses.shape[0]} poses, got {poses.shape[0]}")
        moved = np.abs(poses - self._poses).max(axis=(1, 2)) > 1e-9 if len(poses) else np.zeros(0, bool)
        self._poses = poses
        if moved.any():
            for i in np.flatnonzero(moved):
                self._map_cache.pop(int(i), None)
            self.version += 1

    def clouds(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Corner and surface cloud of a keyframe in its lidar frame (float32)."""
        c = self._clouds[index]
        return _unpack(c.corner), _unpack(c.surf)

    def map_clouds(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """Corner and surface cloud of a keyframe in the map frame (cached, least recently used
        evicted first)."""
        hit = self._map_cache.pop(index, None)
        if hit is not None:
            self._map_cache[index] = hit  # most recently used last (dicts keep insertion order)
        else:
            while len(self._map_cache) >= self._cache_limit:
                del self._map_cache[next(iter(self._map_cache))]
            corner, surf = self.clouds(index)
            t = self._poses[index]
            hit = (transform_points(t, corner).astype(np.float32),
                   transform_points(t, surf).astype(np.float32))
            self._map_cache[index] = hit
        return hit

    def assemble(self, indices: np.ndarray, corner_leaf: float, surf_leaf: float
                 ) -> tuple[np.ndarray, np.ndarray]:
        """Map-frame corner and surface points of ``indices``, voxel-downsampled."""
        return merge_clouds(self.gather(indices), corner_leaf, surf_leaf)

    def gather(self, indices: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        """The map-frame (corner, surface) clouds of ``indices``: a snapshot that another thread
        may merge while this store goes on changing (the arrays are never modified)."""
        return [self.map_clouds(int(i)) for i in indices]

    def snapshot(self, indices: np.ndarray) -> list[tuple]:
        """What :meth:`gather` returns, with the transforms left to do: per keyframe its cached
        map-frame clouds, or its stored clouds and pose, for :func:`clouds_of_snapshot` in
        another thread (after a correction, the ~0.1 ms per keyframe of every selected
        keyframe no longer lands in the mapping cycle)."""
        out = []
        for i in indices:
            i = int(i)
            hit = self._map_cache.pop(i, None)
            if hit is not None:
                self._map_cache[i] = hit
                out.append((i, hit, None, None))
            else:
                c = self._clouds[i]
                out.append((i, None, self._poses[i].copy(), (c.corner, c.surf)))
        return out

    def fill_cache(self, snapshot: list[tuple], parts: list[tuple[np.ndarray, np.ndarray]],
                   version: int) -> None:
        """Cache the map-frame clouds ``clouds_of_snapshot`` made from ``snapshot``, when the
        poses are still those of ``version`` (the store's version when it was taken)."""
        if version != self.version:
            return
        for (i, hit, _, _), part in zip(snapshot, parts, strict=True):
            if hit is None and i not in self._map_cache:
                while len(self._map_cache) >= self._cache_limit:
                    del self._map_cache[next(iter(self._map_cache))]
                self._map_cache[i] = part

    def cloud_bytes(self) -> int:
        """Bytes of the stored (lidar-frame) keyframe clouds."""
        return sum(c.corner.nbytes + c.surf.nbytes for c in self._clouds)

    def cache_bytes(self) -> int:
        """Bytes of the cached map-frame copies (at most ``cache_limit`` keyframes)."""
        return sum(a.nbytes + b.nbytes for a, b in self._map_cache.values())


def clouds_of_snapshot(snapshot: list[tuple]) -> list[tuple[np.ndarray, np.ndarray]]:
    """The map-frame (corner, surface) clouds of a :meth:`KeyframeStore.snapshot`, computed as
    :meth:`KeyframeStore.map_clouds` does (the same numbers)."""
    parts = []
    for _, hit, pose, packed in snapshot:
        if hit is None:
            corner, surf = _unpack(packed[0]), _unpack(packed[1])
            hit = (transform_points(pose, corner).astype(np.float32),
                   transform_points(pose, surf).astype(np.float32))
        parts.append(hit)
    return parts


def merge_clouds(parts: list[tuple[np.ndarray, np.ndarray]], corner_leaf: float,
                 surf_leaf: float) -> tuple[np.ndarray, np.ndarray]:
    """Concatenated corner and surface clouds, voxel-downsampled (LIO-SAM's local map)."""
    if not parts:
        return np.zeros((0, 3)), np.zeros((0, 3))
    corner = np.concatenate([p[0] for p in parts])
    surf = np.concatenate([p[1] for p in parts])
    return voxel_downsample(corner, corner_leaf), voxel_downsample(surf, surf_leaf)


def surrounding_keyframes(positions: np.ndarray, stamps: np.ndarray, now: float, *,
                          search_radius: float, density: float,
                          recent_seconds: float = 10.0, max_count: int = 0) -> np.ndarray:
    """LIO-SAM's extractNearby: keyframes within ``search_radius`` of the latest keyframe,
    thinned to one per ``density`` voxel (the keyframe nearest each voxel centroid), plus every
    keyframe of the last ``recent_seconds`` (the robot may be turning in place).

    ``max_count`` > 0 caps the selection (LIO-SAM has no cap: 0): the recent window first
    (the newest of it when the window alone is larger), then the thinned keyframes nearest to
    the latest one. Where a route comes back past itself, the search radius holds both passes
    and the local map twice the keyframes; the cap keeps the cost of a cycle bounded there."""
    n = positions.shape[0]
    if n == 0:
        return np.zeros(0, dtype=int)
    center = positions[-1]
    d = np.linalg.norm(positions - center, axis=1)
    near = np.flatnonzero(d <= search_radius)
    chosen = set()
    if near.size:
        centroids = voxel_downsample(positions[near], density)
        tree = KDTree(positions[near].astype(np.float64))
        _, idx = tree.query(np.asarray(centroids, dtype=np.float64), k=1)
        chosen.update(int(near[i]) for i in np.atleast_1d(idx))
    recent = np.flatnonzero(now - np.asarray(stamps) < recent_seconds)
    chosen.update(int(i) for i in recent)
    selection = np.array(sorted(chosen), dtype=int)
    if max_count > 0 and selection.size > max_count:
        selection = _cap_selection(selection, recent, d, max_count)
    return selection


def _cap_selection(selection: np.ndarray, recent: np.ndarray, distance: np.ndarray,
                   max_count: int) -> np.ndarray:
    """At most ``max_count`` of ``selection`` (sorted keyframe indices): the ``recent`` ones
    (newest first), then the others by ``distance`` to the latest keyframe, nearest first
    (ties: the newer keyframe)."""
    newest_first = recent[::-1][:max_count]
    others = np.setdiff1d(selection, recent)
    # lexsort: the last key is the primary one; -index prefers the newer keyframe on a tie
    order = np.lexsort((-others, distance[others]))
    keep = np.concatenate([newest_first, others[order][:max_count - newest_first.size]])
    return np.sort(keep).astype(int)
