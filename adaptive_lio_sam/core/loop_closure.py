"""Radius-search loop closure (LIO-SAM's detectLoopClosureDistance + performLoopClosure).

The newest keyframe is matched against the nearest keyframe that is within
``historyKeyframeSearchRadius`` and older than ``historyKeyframeSearchTimeDiff``; the newest
keyframe's cloud is aligned by ICP to a submap of the candidate's ``historyKeyframeSearchNum``
neighbours. Two ways to align and judge it (``fitness``):

``lio_sam``
    LIO-SAM's: one point-to-point ICP with a correspondence distance of twice the search
    radius (30 m), accepted when its fitness (PCL's getFitnessScore: the mean squared distance
    of the source points to their nearest submap point, over every point within those 30 m) is
    below ``historyKeyframeFitnessScore``. A keyframe that sees beyond the submap (partial
    overlap: the usual case when the loop comes back metres off or from another direction)
    counts its unmatched points at metres each and is rejected, and the same points pull the
    alignment towards a wrong minimum.

``overlap``
    Coarse-to-fine point-to-point ICP (correspondence distances 8, 4, 2, 1 x ``inlier_distance``;
    a first stage of 16 x, 8 m, let the points that see beyond the submap pull far candidates
    into wrong minima), then point-to-plane at ``inlier_distance``, from the drifted pose and,
    until one passes, from yaw offsets of up to ``yaw_search`` degrees about the keyframe (a
    guess that is also degrees off); the hypothesis with the largest overlap is kept. The loop
    is judged on the overlap actually matched: the fraction of the keyframe's points within
    ``inlier_distance`` of the submap (at least ``min_overlap``) and their RMS distance (at most
    ``max_rmse``). A false loop is worse than none: the matches must constrain every direction
    of translation (at least ``min_constraint`` of them along the weakest one, the smallest
    eigenvalue of the mean n n^T of their normals: a corridor does not tell how far along it the
    keyframe is), and the correction must be plausible against the drift the odometry can have
    accumulated between the two keyframes: its translation at most 1 m + ``max_drift_ratio`` x
    the path length between them, its rotation at most max(5 deg, 2 x that translation budget /
    path length), the heading error that drifts the position that far.

The factor's variances are the fitness (LIO-SAM's) or the squared inlier RMS (overlap). Every
attempt is kept in ``attempts`` (a :class:`LoopAttempt`: candidate, both scores, ICP
iterations, the correction found, its CPU time, why it was rejected) and counted in
``summary()``.
"""
from __future__ import annotations

import math
import time
from collections import Counter
from dataclasses import asdict, dataclass

import numpy as np

from .geometry import make_pose, pose_inverse, so3_exp, so3_log
from .icp import IcpTarget, coarse_to_fine_icp, overlap, point_to_plane_icp, point_to_point_icp
from .keyframes import KeyframeStore
from .voxel import voxel_downsample

__all__ = ["FITNESS_MODES", "LoopAttempt", "LoopClosure", "LoopConstraint", "LoopJob",
           "loop_closure_from_params"]

FITNESS_MODES = ("lio_sam", "overlap")
_SCHEDULE = (8.0, 4.0, 2.0, 1.0)   # x inlier_distance, widest first
# point-to-point updates per stage at most: a stage need not converge (10 gave the same
# alignments as 30, with 40 % of the updates, on the drifted runs' candidates)
_STAGE_ITERATIONS = 10
_FINE_ITERATIONS = 30              # point-to-plane updates at most
_MIN_SOURCE, _MIN_TARGET = 300, 1000   # points, LIO-SAM's "too few points" guard


@dataclass
class LoopConstraint:
    index_from: int          # the newer keyframe
    index_to: int            # the older keyframe
    relative_pose: np.ndarray  # T_from^-1 T_to after correction
    fitness: float           # the factor's variance (see the module docstring)
    correction: np.ndarray   # map-frame correction ICP applied to the newer keyframe


@dataclass
class LoopAttempt:
    """One candidate and what became of it (``reason``: accepted, too_few_points, fitness,
    overlap, rmse, degenerate or implausible)."""
    index_from: int
    index_to: int
    distance_m: float        # between the two keyframes' (drifted) positions
    path_m: float            # path length between them
    source_points: int
    target_points: int
    reason: str
    lio_sam_fitness: float   # m^2, LIO-SAM's score of the final alignment
    overlap: float           # fraction of source points within inlier_distance
    inlier_rmse: float       # m
    iterations: int          # ICP updates over all stages and hypotheses
    yaw_start_deg: float     # the initial yaw offset of the kept hypothesis
    correction_m: float      # how far the correction moves the newer keyframe
    correction_deg: float
    cpu_ms: float = 0.0      # CPU time of the attempt (its thread's)
    weakest_constraint: float = math.nan  # overlap: see IcpResult.weakest_constraint

    @property
    def accepted(self) -> bool:
        return self.reason == "accepted"

    def as_dict(self) -> dict:
        return {k: (round(v, 4) if isinstance(v, float) and math.isfinite(v) else v)
                for k, v in asdict(self).items()}


class LoopClosure:
    def __init__(self, *, search_radius: float, time_diff: float, search_num: int,
                 fitness_threshold: float, leaf_size: float, max_icp_iterations: int = 100,
                 fitness: str = "overlap", inlier_distance: float = 0.5, min_overlap: float = 0.7,
                 max_rmse: float = 0.3, yaw_search: float = 10.0, max_drift_ratio: float = 0.05,
                 min_constraint: float = 0.02) -> None:
        if fitness not in FITNESS_MODES:
            raise ValueError(f"loop closure fitness {fitness!r} is not one of {', '.join(FITNESS_MODES)}")
        self.search_radius = search_radius
        self.time_diff = time_diff
        self.search_num = search_num
        self.fitness_threshold = fitness_threshold
        self.leaf_size = leaf_size
        self.max_icp_iterations = max_icp_iterations
        self.fitness = fitness
        self.inlier_distance = inlier_distance
        self.min_overlap = min_overlap
        self.max_rmse = max_rmse
        self.yaw_search = yaw_search
        self.max_drift_ratio = max_drift_ratio
        self.min_constraint = min_constraint
        self.closed: dict[int, int] = {}  # newer keyframe -> older, one loop per keyframe
        # (newer, older, store version) of the last rejected attempt: the same clouds at the
        # same poses would be rejected again (a robot standing still adds no keyframe)
        self._rejected: tuple[int, int, int] | None = None
        self.attempts: list[LoopAttempt] = []

    @property
    def n_attempts(self) -> int:
        return len(self.attempts)

    @property
    def n_rejected(self) -> int:
        return sum(not a.accepted for a in self.attempts)

    def summary(self) -> dict:
        """Counts for the run's results: attempts, accepted, rejections by reason, and every
        attempt."""
        reasons = Counter(a.reason for a in self.attempts if not a.accepted)
        return {"fitness": self.fitness, "attempts": self.n_attempts,
                "accepted": self.n_attempts - self.n_rejected, "rejected": dict(sorted(reasons.items())),
                "cpu_s": round(sum(a.cpu_ms for a in self.attempts) / 1e3, 3),
                "candidates": [a.as_dict() for a in self.attempts]}

    def candidate(self, store: KeyframeStore) -> tuple[int, int] | None:
        n = len(store)
        if n < 2:
            return None
        cur = n - 1
        if cur in self.closed:
            return None
        pos = store.positions
        stamps = store.stamps
        d = np.linalg.norm(pos - pos[cur], axis=1)
        ok = (d <= self.search_radius) & (stamps[cur] - stamps > self.time_diff)
        if not ok.any():
            return None
        cand = np.flatnonzero(ok)
        return cur, int(cand[np.argmin(d[cand])])

    def _submap(self, store: KeyframeStore, center: int, half_width: int) -> np.ndarray:
        lo, hi = max(0, center - half_width), min(len(store), center + half_width + 1)
        parts = []
        for i in range(lo, hi):
            c, s = store.map_clouds(i)
            parts.extend([c, s])
        pts = np.concatenate(parts) if parts else np.zeros((0, 3))
        return voxel_downsample(pts, self.leaf_size)

    def prepare(self, store: KeyframeStore) -> LoopJob | None:
        """The newest keyframe's loop candidate with the clouds to match (a snapshot another
        thread may work on while the store changes); None when there is no candidate."""
        pair = self.candidate(store)
        if pair is None:
            return None
        cur, pre = pair
        if (cur, pre, store.version) == self._rejected:
            return None
        pos = store.positions
        path = float(np.linalg.norm(np.diff(pos[pre:cur + 1], axis=0), axis=1).sum())
        return LoopJob(cur, pre, self._submap(store, cur, 0), self._submap(store, pre, self.search_num),
                       store.poses[cur].copy(), store.poses[pre].copy(), path, store.version)

    def run(self, job: LoopJob) -> LoopConstraint | None:
        """Align the job's clouds and judge the alignment (see the module docstring); the
        attempt is appended to ``attempts``."""
        start = time.thread_time()
        try:
            return self._run(job)
        finally:
            self.attempts[-1].cpu_ms = (time.thread_time() - start) * 1e3
            if not self.attempts[-1].accepted:
                self._rejected = (job.index_from, job.index_to, job.store_version)

    def _run(self, job: LoopJob) -> LoopConstraint | None:
        attempt = LoopAttempt(
            job.index_from, job.index_to,
            float(np.linalg.norm(job.pose_from[:3, 3] - job.pose_to[:3, 3])), job.path_length,
            job.source.shape[0], job.target.shape[0], "too_few_points",
            math.inf, 0.0, math.inf, 0, 0.0, 0.0, 0.0)
        self.attempts.append(attempt)
        if job.source.shape[0] < _MIN_SOURCE or job.target.shape[0] < _MIN_TARGET:
            return None
        target = IcpTarget(job.target)
        if self.fitness == "lio_sam":
            result = point_to_point_icp(job.source, target, 2.0 * self.search_radius,
                                        max_iterations=self.max_icp_iterations)
            correction, attempt.iterations = np.asarray(result.transformation), result.iterations
            # PCL's getFitnessScore as LIO-SAM gates on it: the mean squared distance of the
            # source points within the correspondence distance after the final transformation
            fitness = float(result.inlier_rmse) ** 2 if result.correspondences else math.inf
        else:
            correction = self._align(job, target, attempt)
            wide = overlap(job.source, target, correction, 2.0 * self.search_radius)
            fitness = wide.rmse ** 2 if wide.matched else math.inf
        attempt.lio_sam_fitness = fitness
        self._score(job, target, correction, attempt)
        attempt.reason = self._verdict(attempt)
        if not attempt.accepted:
            return None
        rel = pose_inverse(correction @ job.pose_from) @ job.pose_to
        self.closed[job.index_from] = job.index_to
        variance = attempt.lio_sam_fitness if self.fitness == "lio_sam" else attempt.inlier_rmse ** 2
        return LoopConstraint(job.index_from, job.index_to, rel, variance, correction)

    def _align(self, job: LoopJob, target: IcpTarget, attempt: LoopAttempt) -> np.ndarray:
        """Coarse-to-fine ICP from the drifted pose, then from yaw offsets about the keyframe
        until a hypothesis passes the overlap gates; the one with the largest overlap. A pose
        that passes them already (little drift, or GPS kept it) goes to the fine stage directly."""
        schedule = [f * self.inlier_distance for f in _SCHEDULE]
        origin = job.pose_from[:3, 3]
        steps = int(math.ceil(self.yaw_search / 5.0)) if self.yaw_search > 0 else 0
        yaws = [0.0] + [s * k * self.yaw_search / steps for k in range(1, steps + 1) for s in (1, -1)]
        best = (np.eye(4), overlap(job.source, target, np.eye(4), self.inlier_distance), 0.0)
        if best[1].ratio >= self.min_overlap and best[1].rmse <= self.max_rmse:
            yaws = []
        for yaw in yaws:
            turn = make_pose(so3_exp(np.array([0.0, 0.0, math.radians(yaw)])), np.zeros(3))
            start = make_pose(np.eye(3), origin) @ turn @ make_pose(np.eye(3), -origin)
            result = coarse_to_fine_icp(job.source, target, schedule, initial=start,
                                        max_iterations=_STAGE_ITERATIONS)
            attempt.iterations += result.iterations
            ov = overlap(job.source, target, result.transformation, self.inlier_distance)
            if ov.ratio > best[1].ratio:
                best = (result.transformation, ov, yaw)
            if ov.ratio >= self.min_overlap and ov.rmse <= self.max_rmse:
                break
        attempt.yaw_start_deg = best[2]
        # point-to-plane at the inlier distance: the point-to-point stages leave a bias of how
        # the two viewpoints sample the same surfaces (0.4-0.6 deg on partial overlaps)
        fine = point_to_plane_icp(job.source, target, self.inlier_distance, initial=best[0],
                                  max_iterations=_FINE_ITERATIONS)
        attempt.iterations += fine.iterations
        attempt.weakest_constraint = fine.weakest_constraint
        return np.asarray(fine.transformation)

    def _score(self, job: LoopJob, target: IcpTarget, correction: np.ndarray,
               attempt: LoopAttempt) -> None:
        tight = overlap(job.source, target, correction, self.inlier_distance)
        attempt.overlap, attempt.inlier_rmse = tight.ratio, tight.rmse
        origin = job.pose_from[:3, 3]
        attempt.correction_m = float(np.linalg.norm(correction[:3, :3] @ origin + correction[:3, 3] - origin))
        attempt.correction_deg = math.degrees(float(np.linalg.norm(so3_log(correction[:3, :3]))))

    def drift_budget(self, path_length: float) -> tuple[float, float]:
        """The largest plausible correction (m, deg) after ``path_length`` metres of odometry."""
        metres = 1.0 + self.max_drift_ratio * path_length
        return metres, max(5.0, math.degrees(2.0 * metres / max(path_length, 1e-9)))

    def _verdict(self, a: LoopAttempt) -> str:
        if self.fitness == "lio_sam":
            ok = math.isfinite(a.lio_sam_fitness) and a.lio_sam_fitness <= self.fitness_threshold
            return "accepted" if ok else "fitness"
        if a.overlap < self.min_overlap:
            return "overlap"
        if a.inlier_rmse > self.max_rmse:
            return "rmse"
        if not a.weakest_constraint >= self.min_constraint:
            return "degenerate"
        metres, degrees = self.drift_budget(a.path_m)
        if a.correction_m > metres or a.correction_deg > degrees:
            return "implausible"
        return "accepted"

    def detect(self, store: KeyframeStore) -> LoopConstraint | None:
        """One detection attempt for the newest keyframe; None when there is no accepted loop."""
        job = self.prepare(store)
        return None if job is None else self.run(job)


@dataclass
class LoopJob:
    index_from: int
    index_to: int
    source: np.ndarray      # the newer keyframe's cloud, map frame, downsampled
    target: np.ndarray      # the older keyframe's neighbourhood, map frame, downsampled
    pose_from: np.ndarray
    pose_to: np.ndarray
    path_length: float = 0.0  # m travelled between the two keyframes
    store_version: int = -1   # KeyframeStore.version the clouds and poses were taken at


def loop_closure_from_params(params) -> LoopClosure:
    return LoopClosure(search_radius=params.historyKeyframeSearchRadius,
                       time_diff=params.historyKeyframeSearchTimeDiff,
                       search_num=params.historyKeyframeSearchNum,
                       fitness_threshold=params.historyKeyframeFitnessScore,
                       leaf_size=params.mappingSurfLeafSize,
                       fitness=params.loopClosureFitness,
                       inlier_distance=params.loopClosureInlierDistance,
                       min_overlap=params.loopClosureMinOverlap,
                       max_rmse=params.loopClosureMaxRmse,
                       yaw_search=params.loopClosureYawSearch,
                       max_drift_ratio=params.loopClosureMaxDriftRatio,
                       min_constraint=params.loopClosureMinConstraint)
