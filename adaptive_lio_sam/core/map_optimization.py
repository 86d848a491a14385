"""One mapping cycle of LIO-SAM's mapOptimization, ROS-free.

``MapOptimizer.process`` runs the steps of LIO-SAM's laserCloudInfoHandler once the gate opened:
initial guess (IMU odometry increment, else IMU rotation increment), surrounding-keyframe local
map, scan-to-map registration, keyframe selection, iSAM2 update with odometry / GPS / loop
factors, pose correction. ``detect_loop`` is LIO-SAM's loop-closure thread body, called at
``loopClosureFrequency`` by the node.
"""
from __future__ import annotations

import math
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import numpy as np

from .cloud_info import ScanMeta
from .divergence import DivergenceEvent, DivergenceMonitor
from .geometry import pose_from_xyzrpy, pose_inverse, se3_exp, se3_log, so3_log
from .gps import GpsFactorSource, GpsMeasurement, gps_source_from_params
from .interval_policy import CycleSignals
from .keyframes import (
    KeyframeStore,
    clouds_of_snapshot,
    keyframe_needed,
    merge_clouds,
    surrounding_keyframes,
)
from .local_map import LocalMap
from .loop_closure import LoopClosure, LoopConstraint, loop_closure_from_params
from .pose_graph import PoseGraph, covariance_gtsam_to_ros
from .registration import (
    RegistrationStatus,
    ScanToMapRegistration,
    registration_from_params,
    transform_update,
)
from .voxel import voxel_downsample

__all__ = ["MapOptimizer", "CycleResult", "InitialGuess", "cycle_signals", "map_optimizer_from_params"]


class InitialGuess:
    """LIO-SAM's updateInitialGuess: the previous mapped pose moved by the IMU-odometry increment
    since the previous cycle, else by the IMU attitude increment; the first scan takes the IMU
    attitude (yaw only with ``use_imu_heading``).

    One departure: when the IMU odometry is available now but was not at the previous cycle
    (IMU preintegration just started, or restarted after a reset), LIO-SAM falls back to the
    rotation increment and loses the translation of the whole interval, which at a 2 s interval
    is metres, beyond registration's 1 m matching radius. The IMU odometry is integrated from
    the corrections that ``incremental`` poses gave it, so the previous cycle's incremental pose
    is the reference the increment is measured from instead.

    Another: without IMU odometry (an IMU outage, or IMU preintegration not yet or no longer
    running) and given the scan stamps, the motion between the last two mapped scans is assumed
    to go on (a constant-velocity model, as KISS-ICP's): the translation, and the rotation too
    when no IMU attitude is there either. The motion is measured on the ``incremental`` poses,
    which loop and GPS corrections do not move, and scaled to the new interval (at most
    ``max_extrapolation`` times the measured one).
    """

    def __init__(self, use_imu_heading: bool, max_extrapolation: float = 3.0) -> None:
        self.use_imu_heading = use_imu_heading
        self.max_extrapolation = max_extrapolation
        self._last_imu_odom: np.ndarray | None = None
        self._last_imu_attitude: np.ndarray | None = None
        self._last_mapped: tuple[float, np.ndarray] | None = None  # (stamp, incremental pose)

    def first_pose(self, meta: ScanMeta) -> np.ndarray:
        if meta.imu_available:
            yaw = meta.imu_yaw_init if self.use_imu_heading else 0.0
            pose = pose_from_xyzrpy(0, 0, 0, meta.imu_roll_init, meta.imu_pitch_init, yaw)
            self._last_imu_attitude = pose_from_xyzrpy(0, 0, 0, *meta.imu_rpy)
            return pose
        if meta.gravity_attitude_available:
            # a 6-axis IMU: level the map with gravity (IMU preintegration needs a gravity-
            # aligned frame), heading 0
            return pose_from_xyzrpy(0, 0, 0, meta.gravity_roll, meta.gravity_pitch, 0.0)
        return np.eye(4)

    def _constant_velocity(self, incremental: np.ndarray | None, last_stamp: float | None,
                           stamp: float | None) -> np.ndarray | None:
        """The body-frame motion from the last mapped scan to ``stamp`` if the motion between
        the two before it went on; None without two earlier mapped scans."""
        if incremental is None or last_stamp is None or stamp is None:
            return None
        previous, self._last_mapped = self._last_mapped, (last_stamp, incremental.copy())
        if previous is None or not last_stamp > previous[0]:
            return None
        ratio = min((stamp - last_stamp) / (last_stamp - previous[0]), self.max_extrapolation)
        if not ratio > 0:
            return None
        return se3_exp(ratio * se3_log(pose_inverse(previous[1]) @ incremental))

    def predict(self, current: np.ndarray, meta: ScanMeta,
                incremental: np.ndarray | None = None, *, stamp: float | None = None,
                last_stamp: float | None = None) -> tuple[np.ndarray, str]:
        """``current``: the last mapped pose; ``incremental``: the incremental odometry published
        for it (the IMU preintegration's last correction); ``stamp``, ``last_stamp``: the scan
        stamps of this and of the last mapped scan (for the constant-velocity model)."""
        motion = self._constant_velocity(incremental, last_stamp, stamp)
        attitude = pose_from_xyzrpy(0, 0, 0, *meta.imu_rpy) if meta.imu_available else None
        if meta.odom_available:
            odom = pose_from_xyzrpy(*meta.initial_guess)
            reference, source = self._last_imu_odom, "imu_odometry"
            if reference is None and incremental is not None:
                reference, source = incremental, "imu_odometry_from_correction"
            self._last_imu_odom = odom
            self._last_imu_attitude = attitude
            if reference is not None:
                return current @ pose_inverse(reference) @ odom, source
        else:
            # an increment must not span a restart of the IMU odometry
            self._last_imu_odom = None
        if attitude is not None and self._last_imu_attitude is not None:
            turn = pose_inverse(self._last_imu_attitude) @ attitude
            self._last_imu_attitude = attitude
            if motion is not None:
                turn[:3, 3] = motion[:3, 3]
                return current @ turn, "imu_rotation+constant_velocity"
            return current @ turn, "imu_rotation"
        # an attitude increment must not span an IMU outage either (it would add the rotation
        # the mapped poses already have)
        self._last_imu_attitude = attitude
        if motion is not None:
            return current @ motion, "constant_velocity"
        return current.copy(), "previous_pose"


@dataclass
class CycleResult:
    stamp: float
    pose: np.ndarray                  # map <- lidar after the cycle (and any correction)
    incremental_pose: np.ndarray      # LIO-SAM's odometry_incremental (no loop/GPS jumps)
    guess_source: str
    registration_status: str          # RegistrationStatus value, or "first_scan"
    degenerate: bool
    keyframe_index: int | None = None
    covariance_ros: np.ndarray | None = None  # 6x6 (x, y, z, roll, pitch, yaw) after a keyframe
    gps_factor: GpsMeasurement | None = None
    divergence: list[DivergenceEvent] = field(default_factory=list)  # new lost-track events
    loop_factors: int = 0
    loops: list = field(default_factory=list)  # the LoopConstraints added with this keyframe
    poses_corrected: bool = False
    local_map_rebuilt: bool = False
    local_map_keyframes: int = 0      # keyframes of the local map registered against
    local_map_points: tuple[int, int] = (0, 0)   # its (corner, surface) points
    n_corner: int = 0
    n_surf: int = 0
    iterations: int = 0
    timings_ms: dict = field(default_factory=dict)
    # the correction registration applied to the initial guess: the prediction's error
    innovation_translation: float = 0.0   # m
    innovation_rotation: float = 0.0      # rad
    # how well the scan fits the local map: to tell a wrong convergence from a good one
    fitness: float = math.nan             # m, RMS point-to-line / plane distance
    correspondences: int = 0
    min_eigenvalue: float = math.nan      # of the registration's J^T J (degeneracy measure)


def cycle_signals(result: CycleResult, previous_cycle_stamp: float | None) -> CycleSignals:
    """What a cycle tells the innovation interval policy (``previous_cycle_stamp``: the stamp
    of the cycle before, None for the first)."""
    dt = math.nan if previous_cycle_stamp is None else result.stamp - previous_cycle_stamp
    return CycleSignals(
        result.stamp, dt, result.innovation_translation, result.innovation_rotation,
        predicted=result.guess_source.startswith("imu_odometry"),
        matched=result.registration_status in ("converged", "max_iterations"),
        degenerate=result.degenerate)


class MapOptimizer:
    def __init__(self, *, registration: ScanToMapRegistration, graph: PoseGraph,
                 gps: GpsFactorSource | None, loop: LoopClosure | None,
                 keyframe_dist: float, keyframe_angle: float, search_radius: float,
                 keyframe_density: float, recent_keyframe_seconds: float,
                 corner_leaf: float, surf_leaf: float, use_imu_heading: bool,
                 imu_rpy_weight: float, rotation_tolerance: float, z_tolerance: float,
                 max_local_keyframes: int = 0, loop_min_spacing: float = 0.0) -> None:
        """``max_local_keyframes``: cap on the local map's keyframes (0: none, as LIO-SAM; see
        :func:`surrounding_keyframes`); ``loop_min_spacing``: m of travel after a loop factor
        before the next loop attempt (0: every attempt, as LIO-SAM)."""
        self.registration = registration
        self.graph = graph
        self.gps = gps
        self.loop = loop
        self.keyframes = KeyframeStore()
        self.keyframe_dist = keyframe_dist
        self.keyframe_angle = keyframe_angle
        self.search_radius = search_radius
        self.keyframe_density = keyframe_density
        self.recent_keyframe_seconds = recent_keyframe_seconds
        self.max_local_keyframes = max_local_keyframes
        self.loop_min_spacing = loop_min_spacing
        self._last_loop_keyframe: int | None = None   # the newer keyframe of the last loop factor
        self.corner_leaf = corner_leaf
        self.surf_leaf = surf_leaf
        self.imu_rpy_weight = imu_rpy_weight
        self.rotation_tolerance = rotation_tolerance
        self.z_tolerance = z_tolerance
        self._guess = InitialGuess(use_imu_heading)
        self._pose: np.ndarray | None = None          # LIO-SAM's transformTobeMapped
        self._incremental: np.ndarray | None = None   # LIO-SAM's increOdomAffine
        self._local_map: LocalMap | None = None
        self._local_map_size = 0                      # its keyframes
        self._local_map_key: tuple | None = None
        self._prepared: tuple | None = None           # (selection key, snapshot, Future)
        self._builder: ThreadPoolExecutor | None = None
        self._loop_future = None                      # Future[LoopConstraint | None]
        self._loop_worker: ThreadPoolExecutor | None = None
        self._pending_loops: list[LoopConstraint] = []
        # every mapped scan: (stamp, keyframe it hangs from, pose relative to that keyframe)
        self._scan_log: list[tuple[float, int, np.ndarray]] = []
        self.n_cycles = 0
        self.n_local_maps_prepared = 0   # rebuilds done in the background after a keyframe
        self.n_local_maps_built = 0      # rebuilds done in the cycle itself
        self.n_degenerate = 0
        self.n_not_enough_features = 0
        self.divergence = DivergenceMonitor()

    # ------------------------------------------------------------------ inputs
    def add_gps_fix(self, fix) -> GpsMeasurement | None:
        return None if self.gps is None else self.gps.add_fix(fix)

    # ------------------------------------------------------------------ the cycle
    def process(self, stamp: float, corner: np.ndarray, surf: np.ndarray, meta: ScanMeta) -> CycleResult:
        timings: dict[str, float] = {}
        t0 = time.perf_counter()
        self.n_cycles += 1
        # LIO-SAM's downsampleCurrentScan: the scan at the map's resolution
        corner = voxel_downsample(corner, self.corner_leaf)
        surf = voxel_downsample(surf, self.surf_leaf)
        if self._pose is None:
            guess, source = self._guess.first_pose(meta), "imu_attitude" if meta.imu_available else "identity"
        else:
            guess, source = self._guess.predict(self._pose, meta, self._incremental, stamp=stamp,
                                                last_stamp=self._scan_log[-1][0] if self._scan_log else None)
        front = guess if self._pose is None else self._pose
        timings["guess"] = (time.perf_counter() - t0) * 1e3

        degenerate = False
        iterations = 0
        rebuilt = False
        fit = (math.nan, 0, math.nan)
        if len(self.keyframes) == 0:
            status, pose = "first_scan", guess
        else:
            t1 = time.perf_counter()
            rebuilt = self._update_local_map(timings)
            timings["local_map"] = (time.perf_counter() - t1) * 1e3
            t1 = time.perf_counter()
            res = self.registration.register(corner, surf, self._local_map, guess)
            timings["registration"] = (time.perf_counter() - t1) * 1e3
            status, degenerate, iterations = res.status.value, res.degenerate, res.iterations
            fit = (res.fitness, res.num_correspondences,
                   float(res.eigenvalues[0]) if len(res.eigenvalues) else math.nan)
            pose = res.pose
            if res.optimized:
                pose = transform_update(
                    pose, imu_roll_pitch=self._roll_pitch(meta), imu_rpy_weight=self.imu_rpy_weight,
                    rotation_tolerance=self.rotation_tolerance, z_tolerance=self.z_tolerance)
            elif res.status is RegistrationStatus.TOO_FEW_FEATURES:
                self.n_not_enough_features += 1
            if degenerate:
                self.n_degenerate += 1
        back = pose

        # LIO-SAM's incremental odometry: this cycle's motion, unaffected by graph corrections
        if self._incremental is None:
            self._incremental = pose.copy()
        else:
            inc = self._incremental @ pose_inverse(front) @ back
            self._incremental = transform_update(
                inc, imu_roll_pitch=self._roll_pitch(meta), imu_rpy_weight=0.1,
                rotation_tolerance=float("inf"), z_tolerance=float("inf"))

        t1 = time.perf_counter()
        correction = pose_inverse(guess) @ pose
        result = CycleResult(stamp=stamp, pose=pose, incremental_pose=self._incremental.copy(),
                             guess_source=source, registration_status=status,
                             degenerate=degenerate, n_corner=len(corner), n_surf=len(surf),
                             iterations=iterations, local_map_rebuilt=rebuilt, timings_ms=timings,
                             local_map_keyframes=self._local_map_size,
                             local_map_points=self._local_map_counts(),
                             innovation_translation=float(np.linalg.norm(correction[:3, 3])),
                             innovation_rotation=float(np.linalg.norm(so3_log(correction[:3, :3]))),
                             fitness=fit[0], correspondences=fit[1], min_eigenvalue=fit[2])
        ev = self.divergence.add_cycle(stamp, status, degenerate)
        if ev is not None:
            result.divergence.append(ev)
        self._pose = pose
        last_kf = self.keyframes.poses[-1] if len(self.keyframes) else None
        if keyframe_needed(last_kf, pose, dist_threshold=self.keyframe_dist,
                           angle_threshold=self.keyframe_angle):
            self._add_keyframe(stamp, pose, corner, surf, result)
        timings["graph"] = (time.perf_counter() - t1) * 1e3
        kf = len(self.keyframes) - 1
        self._scan_log.append((stamp, kf, pose_inverse(self.keyframes.poses[kf]) @ self._pose))
        result.pose = self._pose.copy()
        timings["total"] = (time.perf_counter() - t0) * 1e3
        return result

    @staticmethod
    def _roll_pitch(meta: ScanMeta) -> tuple[float, float] | None:
        return (meta.imu_roll_init, meta.imu_pitch_init) if meta.imu_available else None

    def _local_map_selection(self) -> tuple[tuple, np.ndarray]:
        # LIO-SAM counts "the last 10 s" from the current scan; from the newest keyframe here,
        # so that the selection changes only when a keyframe is added and the next local map
        # can be prepared right then (a keyframe stays at most one keyframe interval longer)
        stamps = self.keyframes.stamps
        idx = surrounding_keyframes(self.keyframes.positions, stamps, float(stamps[-1]),
                                    search_radius=self.search_radius, density=self.keyframe_density,
                                    recent_seconds=self.recent_keyframe_seconds,
                                    max_count=self.max_local_keyframes)
        return (self.keyframes.version, tuple(idx.tolist())), idx

    @staticmethod
    def _build_local_map(parts: list, corner_leaf: float, surf_leaf: float
                         ) -> tuple[LocalMap, float]:
        """The local map of ``parts`` and the CPU ms of the thread that built it."""
        cpu0 = time.thread_time()
        local_map = LocalMap(*merge_clouds(parts, corner_leaf, surf_leaf))
        return local_map, (time.thread_time() - cpu0) * 1e3

    @classmethod
    def _build_from_snapshot(cls, snapshot: list, corner_leaf: float, surf_leaf: float
                             ) -> tuple[LocalMap, float, list]:
        """:meth:`_build_local_map` of a keyframe snapshot (its transforms included), with the
        map-frame clouds made for the store's cache."""
        cpu0 = time.thread_time()
        parts = clouds_of_snapshot(snapshot)
        local_map, _ = cls._build_local_map(parts, corner_leaf, surf_leaf)
        return local_map, (time.thread_time() - cpu0) * 1e3, parts

    def _local_map_counts(self) -> tuple[int, int]:
        if self._local_map is None:
            return 0, 0
        return (int(self._local_map.corner_points.shape[0]),
                int(self._local_map.surface_points.shape[0]))

    def _update_local_map(self, timings: dict[str, float]) -> bool:
        """The local map: kept while the selected keyframes and their poses are unchanged;
        otherwise the one prepared in the background after the last keyframe when it has
        exactly this selection, else built now. A new map's build CPU (merge and KD-trees, in
        whichever thread built it) goes to ``timings['map_build']``."""
        key, idx = self._local_map_selection()
        if key == self._local_map_key and self._local_map is not None:
            return False
        prepared, self._prepared = self._prepared, None
        if prepared is not None and prepared[0] == key:
            snapshot, future = prepared[1], prepared[2]
            self._local_map, timings["map_build"], parts = future.result()
            self.keyframes.fill_cache(snapshot, parts, key[0])
            self.n_local_maps_prepared += 1
        else:
            self._local_map, timings["map_build"] = self._build_local_map(
                self.keyframes.gather(idx), self.corner_leaf, self.surf_leaf)
            self.n_local_maps_built += 1
        self._local_map_key = key
        self._local_map_size = int(idx.size)
        return True

    def _prepare_local_map(self) -> None:
        """Start building the next cycle's local map in a worker thread right after a keyframe:
        the keyframes' map-frame transforms not cached (all of them after a correction),
        merging and the KD-trees release the GIL, so the build overlaps the time until the next
        scan. The next cycle uses it only if its own selection is the same,
        so results do not depend on the thread's timing."""
        key, idx = self._local_map_selection()
        if key == self._local_map_key:
            return
        if self._builder is None:
            self._builder = ThreadPoolExecutor(max_workers=1, thread_name_prefix="local_map")
        snapshot = self.keyframes.snapshot(idx)
        self._prepared = (key, snapshot, self._builder.submit(
            self._build_from_snapshot, snapshot, self.corner_leaf, self.surf_leaf))

    def _add_keyframe(self, stamp: float, pose: np.ndarray, corner: np.ndarray, surf: np.ndarray,
                      result: CycleResult) -> None:
        self._collect_loop()
        prev = self.keyframes.poses[-1] if len(self.keyframes) else None
        index = self.graph.add_keyframe(pose, prev)
        correction = False
        if self.gps is not None and len(self.keyframes) > 0:
            cov_prev = self.graph.marginal_covariance(index - 1)
            # the innovation gate: the position covariance in the world frame, the velocity
            rot_prev = self.keyframes.poses[-1][:3, :3]
            dt_kf = stamp - float(self.keyframes.stamps[-1])
            velocity = (pose[:3, 3] - self.keyframes.positions[-1]) / dt_kf if dt_kf > 1e-6 else None
            n_decisions = len(self.gps.decisions)
            m = self.gps.factor_for(stamp, first_keyframe_position=self.keyframes.positions[0],
                                    current_position=pose[:3, 3],
                                    pose_position_variances=np.diag(cov_prev)[3:5],
                                    position_covariance=rot_prev @ cov_prev[3:6, 3:6] @ rot_prev.T,
                                    velocity=velocity)
            for d in self.gps.decisions[n_decisions:]:
                ev = self.divergence.add_gps(stamp, d.innovation, d.reason)
                if ev is not None:
                    result.divergence.append(ev)
            if m is not None:
                self.graph.add_gps(index, m.enu, m.variances)
                result.gps_factor = m
                correction = True
        for lc in self._pending_loops:
            self.graph.add_loop(lc.index_from, lc.index_to, lc.relative_pose,
                                np.full(6, max(lc.fitness, 1e-6)))
            result.loop_factors += 1
            result.loops.append(lc)
            self._last_loop_keyframe = lc.index_from
            correction = True
        self._pending_loops.clear()
        t0 = time.perf_counter()
        poses = self.graph.optimize(extra_updates=5 if correction else 0)
        result.timings_ms["isam"] = (time.perf_counter() - t0) * 1e3
        self.keyframes.add(stamp, poses[-1], corner, surf)
        if correction:
            # correctPoses: every keyframe moved; cached map clouds and local maps are stale
            self.keyframes.set_poses(poses)
            result.poses_corrected = True
        self._pose = poses[-1].copy()
        result.keyframe_index = index
        result.covariance_ros = covariance_gtsam_to_ros(self.graph.marginal_covariance(index), self._pose)
        t0 = time.perf_counter()
        self._prepare_local_map()
        result.timings_ms["prepare"] = (time.perf_counter() - t0) * 1e3

    # ------------------------------------------------------------------ loop closure
    def detect_loop(self) -> None:
        """Start a loop-closure attempt for the newest keyframe (LIO-SAM's loop thread) in a
        worker thread: ICP runs while mapping goes on. Its loop, if accepted, is added with the
        next keyframe, which waits for the attempt to finish, so that results do not depend
        on the thread's timing."""
        if self.loop is None or self._loop_future is not None or self._loop_spaced_out():
            return
        job = self.loop.prepare(self.keyframes)
        if job is None:
            return
        if self._loop_worker is None:
            self._loop_worker = ThreadPoolExecutor(max_workers=1, thread_name_prefix="loop_closure")
        self._loop_future = self._loop_worker.submit(self.loop.run, job)

    def _loop_spaced_out(self) -> bool:
        """Whether the path since the last loop factor is shorter than ``loop_min_spacing``:
        along a revisited stretch every keyframe closes a loop with the pass before, each an
        iSAM2 update over the whole path between them (~30-45 ms at 850 keyframes), and
        consecutive ones say nearly the same."""
        if self.loop_min_spacing <= 0 or self._last_loop_keyframe is None:
            return False
        pos = self.keyframes.positions[self._last_loop_keyframe:]
        return float(np.linalg.norm(np.diff(pos, axis=0), axis=1).sum()) < self.loop_min_spacing

    def _collect_loop(self) -> None:
        if self._loop_future is not None:
            lc = self._loop_future.result()
            self._loop_future = None
            if lc is not None:
                self._pending_loops.append(lc)

    def close(self) -> None:
        """Wait for background work (a loop attempt, a local map) and stop the threads."""
        for pool in (self._loop_worker, self._builder):
            if pool is not None:
                pool.shutdown(wait=True)

    # ------------------------------------------------------------------ outputs
    @property
    def pose(self) -> np.ndarray | None:
        return None if self._pose is None else self._pose.copy()

    def keyframe_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        return self.keyframes.stamps, self.keyframes.poses.copy()

    def scan_trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Every mapped scan, each re-anchored on its keyframe's current (corrected) pose."""
        if not self._scan_log:
            return np.zeros(0), np.zeros((0, 4, 4))
        kf_poses = self.keyframes.poses
        stamps = np.array([s for s, _, _ in self._scan_log])
        poses = np.stack([kf_poses[k] @ rel for _, k, rel in self._scan_log])
        return stamps, poses

    def global_map(self, corner_leaf: float = 0.0, surf_leaf: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        idx = np.arange(len(self.keyframes))
        return self.keyframes.assemble(idx, corner_leaf, surf_leaf)

    def local_map_points(self) -> tuple[np.ndarray, np.ndarray]:
        if self._local_map is None:
            return np.zeros((0, 3)), np.zeros((0, 3))
        return self._local_map.corner_points, self._local_map.surface_points


def map_optimizer_from_params(params) -> MapOptimizer:
    return MapOptimizer(
        registration=registration_from_params(params),
        graph=PoseGraph(),
        gps=gps_source_from_params(params),
        loop=loop_closure_from_params(params) if params.loopClosureEnableFlag else None,
        keyframe_dist=params.surroundingkeyframeAddingDistThreshold,
        keyframe_angle=params.surroundingkeyframeAddingAngleThreshold,
        search_radius=params.surroundingKeyframeSearchRadius,
        keyframe_density=params.surroundingKeyframeDensity,
        recent_keyframe_seconds=params.surroundingKeyframeRecentSeconds,
        corner_leaf=params.mappingCornerLeafSize,
        surf_leaf=params.mappingSurfLeafSize,
        use_imu_heading=params.useImuHeadingInitialization,
        imu_rpy_weight=params.imuRPYWeight,
        rotation_tolerance=params.rotation_tollerance,
        z_tolerance=params.z_tollerance,
        max_local_keyframes=params.surroundingKeyframeMaxCount,
        loop_min_spacing=params.loopClosureMinSpacing,
    )
