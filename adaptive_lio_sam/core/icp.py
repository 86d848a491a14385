"""Point-to-point ICP for loop closure (PCL's IterativeClosestPoint as LIO-SAM uses it).

numpy + pykdtree instead of open3d's ``registration_icp``, with the same iteration: match every
source point to its nearest target point within ``max_correspondence_distance``, apply the
closed-form rigid fit of the matches (Kabsch / Umeyama without scale), stop when the fraction of
matched points and their RMS distance both change by less than the relative tolerances, or after
``max_iterations`` updates; the result is evaluated after the last update. Importing open3d costs
a process about 270 MB resident and 1.8 s CPU, which the map optimization node no longer pays;
one alignment of a 5.8k-point scan to a 50k-point submap (19 iterations) takes ~175 ms CPU here
against open3d's ~150 ms (which spreads its search over every core).

``coarse_to_fine_icp`` runs that iteration over a shrinking correspondence distance (a guess
metres off needs a wide one to be pulled in; only a tight one leaves out the points that have
no counterpart, which otherwise pull the fit), and ``overlap`` judges an alignment by the
matches within a tight distance: the fraction of source points that have one and their RMS.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pykdtree.kdtree import KDTree

from .geometry import so3_exp
from .local_map import pin_knn_threads

__all__ = ["IcpResult", "IcpTarget", "Overlap", "coarse_to_fine_icp", "overlap", "point_to_plane_icp",
           "point_to_point_icp", "rigid_fit"]


@dataclass(frozen=True)
class IcpResult:
    transformation: np.ndarray  # 4x4: target <- source (applied on top of the initial guess)
    fitness: float              # matched source points / source points
    inlier_rmse: float          # RMS distance of the matches (inf when none)
    correspondences: int
    iterations: int
    # point-to-plane only: the smallest eigenvalue of the mean n n^T of the final matches'
    # normals, the fraction of them that constrains the weakest direction of translation (1/3
    # at best; near 0 in a corridor, where a shift along it changes nothing)
    weakest_constraint: float = math.nan


class IcpTarget:
    """A target cloud with its KD-tree, built once for several alignments and evaluations."""

    def __init__(self, points: np.ndarray) -> None:
        self.points = np.ascontiguousarray(points, dtype=np.float64)
        self.tree = KDTree(self.points) if self.points.shape[0] else None
        self._normals: np.ndarray | None = None

    def normals_at(self, index: np.ndarray, k: int = 8) -> np.ndarray:
        """Unit normals (len(index), 3) of the target points ``index``: the eigenvector of the
        smallest eigenvalue of the covariance of each point's ``k`` nearest neighbours. Computed
        when first asked for and kept (a loop's matches touch a few thousand of the submap's
        15-55k points: all of them would cost 0.1-0.4 s)."""
        if self._normals is None:
            self._normals = np.full(self.points.shape, np.nan)
        need = np.unique(index[np.isnan(self._normals[index, 0])])
        if need.size:
            pin_knn_threads(1)
            kk = min(k, self.points.shape[0])
            _, idx = self.tree.query(self.points[need], k=kk)
            nb = self.points[idx.reshape(need.size, kk)]
            centred = nb - nb.mean(axis=1, keepdims=True)
            _, vecs = np.linalg.eigh(np.einsum("nki,nkj->nij", centred, centred))
            self._normals[need] = vecs[:, :, 0]
        return self._normals[index]


@dataclass(frozen=True)
class Overlap:
    ratio: float        # source points with a target point within the distance / source points
    rmse: float         # RMS distance of those matches (inf when none)
    matched: int


def rigid_fit(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """The 4x4 rigid transform minimizing sum |T src_i - dst_i|^2 (paired (N, 3) arrays)."""
    mu_s, mu_d = src.mean(axis=0), dst.mean(axis=0)
    cov = (dst - mu_d).T @ (src - mu_s)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d if d != 0 else 1.0]) @ vt
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = mu_d - rot @ mu_s
    return out


def _match(tree: KDTree, pts: np.ndarray, max_dist: float) -> tuple[np.ndarray, np.ndarray]:
    dist, idx = tree.query(pts, k=1, distance_upper_bound=max_dist)
    ok = np.isfinite(dist) & (dist <= max_dist)
    return np.flatnonzero(ok), idx[ok].astype(np.int64)


def _transformed(points: np.ndarray, t: np.ndarray) -> np.ndarray:
    return points @ t[:3, :3].T + t[:3, 3]


def overlap(source: np.ndarray, target: IcpTarget, transformation: np.ndarray,
            distance: float) -> Overlap:
    """How much of ``source`` (N, 3), moved by ``transformation``, lies on ``target``: the
    fraction of its points with a target point within ``distance`` and their RMS distance."""
    src = np.asarray(source, dtype=np.float64)
    if src.shape[0] == 0 or target.tree is None:
        return Overlap(0.0, math.inf, 0)
    pin_knn_threads(1)
    dist, _ = target.tree.query(_transformed(src, transformation), k=1, distance_upper_bound=distance)
    d = dist[np.isfinite(dist) & (dist <= distance)]
    if d.size == 0:
        return Overlap(0.0, math.inf, 0)
    return Overlap(d.size / src.shape[0], float(np.sqrt(np.mean(d * d))), int(d.size))


def coarse_to_fine_icp(source: np.ndarray, target: IcpTarget, distances, *,
                       initial: np.ndarray | None = None, max_iterations: int = 30) -> IcpResult:
    """``point_to_point_icp`` at each correspondence distance of ``distances`` in turn (widest
    first), each stage starting from the one before; ``iterations`` counts all updates."""
    transform = np.eye(4) if initial is None else np.asarray(initial, dtype=np.float64)
    result, iterations = None, 0
    for d in distances:
        result = point_to_point_icp(source, target, float(d), initial=transform,
                                    max_iterations=max_iterations)
        iterations += result.iterations
        transform = result.transformation
    if result is None:
        raise ValueError("coarse_to_fine_icp needs at least one correspondence distance")
    return IcpResult(result.transformation, result.fitness, result.inlier_rmse,
                     result.correspondences, iterations)


def point_to_plane_icp(source: np.ndarray, target: IcpTarget, max_correspondence_distance: float,
                       *, initial: np.ndarray | None = None, max_iterations: int = 30,
                       tolerance: float = 1e-6) -> IcpResult:
    """Gauss-Newton on the distances of the source points to the tangent planes of their
    nearest target points (within ``max_correspondence_distance``): no bias from how the two
    clouds sample the same surfaces, which a point-to-point fit keeps. Stops when an update is
    below ``tolerance`` (rad and m) or after ``max_iterations``; fitness and RMSE are the
    point-to-point ones of the final matches, as ``point_to_point_icp`` reports them."""
    src0 = np.ascontiguousarray(source, dtype=np.float64)
    transform = np.eye(4) if initial is None else np.asarray(initial, dtype=np.float64).copy()
    if src0.shape[0] == 0 or target.tree is None:
        return IcpResult(transform, 0.0, math.inf, 0, 0)
    pin_knn_threads(1)
    iterations = 0
    for _ in range(max_iterations):
        pts = _transformed(src0, transform)
        i_src, i_tgt = _match(target.tree, pts, max_correspondence_distance)
        if i_src.size < 6:
            break
        p, n = pts[i_src], target.normals_at(i_tgt)
        r = np.einsum("ij,ij->i", p - target.points[i_tgt], n)
        jac = np.hstack([np.cross(p, n), n])
        step = np.linalg.lstsq(jac.T @ jac, -jac.T @ r, rcond=None)[0]
        update = np.eye(4)
        update[:3, :3] = so3_exp(step[:3])
        update[:3, 3] = step[3:]
        transform = update @ transform
        iterations += 1
        if np.abs(step).max() < tolerance:
            break
    pts = _transformed(src0, transform)
    i_src, i_tgt = _match(target.tree, pts, max_correspondence_distance)
    if i_src.size == 0:
        return IcpResult(transform, 0.0, math.inf, 0, iterations)
    d = pts[i_src] - target.points[i_tgt]
    n = target.normals_at(i_tgt)
    weakest = float(np.linalg.eigvalsh(n.T @ n / i_src.size)[0])
    return IcpResult(transform, i_src.size / src0.shape[0],
                     float(np.sqrt(np.einsum("ij,ij->", d, d) / i_src.size)), int(i_src.size), iterations,
                     weakest)


def point_to_point_icp(source: np.ndarray, target: np.ndarray | IcpTarget,
                       max_correspondence_distance: float,
                       *, initial: np.ndarray | None = None, max_iterations: int = 100,
                       relative_fitness: float = 1e-6, relative_rmse: float = 1e-6) -> IcpResult:
    """Align ``source`` (N, 3) to ``target`` (M, 3, or an IcpTarget); see the module docstring."""
    src0 = np.ascontiguousarray(source, dtype=np.float64)
    target = target if isinstance(target, IcpTarget) else IcpTarget(target)
    tgt, tree = target.points, target.tree
    transform = np.eye(4) if initial is None else np.asarray(initial, dtype=np.float64).copy()
    if src0.shape[0] == 0 or tree is None:
        return IcpResult(transform, 0.0, math.inf, 0, 0)
    # one query thread, as the registration's: the loop worker shares the cores with mapping
    pin_knn_threads(1)

    def evaluate(t: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray, float, float]:
        pts = _transformed(src0, t)
        i_src, i_tgt = _match(tree, pts, max_correspondence_distance)
        if i_src.size == 0:
            return pts, i_src, i_tgt, 0.0, math.inf
        r = pts[i_src] - tgt[i_tgt]
        rmse = float(np.sqrt(np.einsum("ij,ij->", r, r) / i_src.size))
        return pts, i_src, i_tgt, i_src.size / src0.shape[0], rmse

    pts, i_src, i_tgt, fitness, rmse = evaluate(transform)
    iterations = 0
    for _ in range(max_iterations):
        if i_src.size < 3:
            break
        transform = rigid_fit(pts[i_src], tgt[i_tgt]) @ transform
        iterations += 1
        prev_fitness, prev_rmse = fitness, rmse
        pts, i_src, i_tgt, fitness, rmse = evaluate(transform)
        if abs(prev_fitness - fitness) < relative_fitness and abs(prev_rmse - rmse) < relative_rmse:
            break
    return IcpResult(transform, fitness, rmse, int(i_src.size), iterations)
