"""The one typed configuration of adaptive_lio_sam.

Parameter names are LIO-SAM's (``pointCloudTopic``, ``N_SCAN``, ``mappingProcessInterval``...),
so that a LIO-SAM ``params.yaml`` reads unchanged; this project's additions live in nested
sections (``interval_policy.adaptive.alpha``), which ROS 2 flattens into dotted names.

The same :class:`Params` is built by every node (from its declared ROS parameters, see
:func:`adaptive_lio_sam.ros_params.declare_params`) and by every offline tool (from YAML files,
:func:`load_params`), and is validated once, here, with messages that name the parameter.
The YAML format, overrides, dotted names and type coercion are in
:mod:`adaptive_lio_sam.config_io`; this module re-exports them.
"""
from __future__ import annotations

import difflib
import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from .config_io import (
    ConfigError,
    coerce_dataclass,
    default_config_dir,
    flatten_params,
    leaf_fields,
    parse_override,
    read_param_yaml,
    write_params_yaml,
)

__all__ = [
    "ConfigError",
    "Params",
    "IntervalPolicyParams",
    "ThresholdPolicyParams",
    "AdaptivePolicyParams",
    "BudgetPolicyParams",
    "ScanToMapParams",
    "load_params",
    "params_from_flat",
    "flatten_params",
    "parse_override",
    "read_param_yaml",
    "write_params_yaml",
    "default_config_dir",
    "SENSOR_TYPES",
]

SENSOR_TYPES = ("velodyne", "ouster", "livox")
DEGENERACY_CHECKS = ("first_iteration", "every_iteration")


def _p(default: Any, doc: str, **kw: Any) -> Any:
    if isinstance(default, list):
        return field(default_factory=lambda: list(default), metadata={"doc": doc, **kw})
    return field(default=default, metadata={"doc": doc, **kw})


# best effort: every publisher matches (drivers); reliable: nothing lost in transport
SENSOR_QOS_RELIABILITIES = ("best_effort", "reliable")


# --------------------------------------------------------------------------------------------
# Interval policy (this project's addition; thesis chapter 3)
# --------------------------------------------------------------------------------------------
@dataclass
class ThresholdPolicyParams:
    """Thesis eq. 3.6 / 4.2 in the meaning of its figures 4.4-4.5 (see README)."""

    short_interval: float = _p(0.1, "s, interval while the pose uncertainty grows (k_short)")
    long_interval: float = _p(2.0, "s, interval while the pose uncertainty shrinks (k_long)")
    p1: float = _p(0.0, "m^2/s, long interval when the rate of trPCov is at or below p1")
    p2: float = _p(0.0, "rad^2/s, long interval when the rate of trOCov is at or below p2")
    combine: str = _p("or", "'or' (eq. 3.6): long when either rate is at or below its "
                      "threshold; 'and': only when both are")


@dataclass
class AdaptivePolicyParams:
    """Thesis eq. 3.19-3.21: a sigmoid of the weighted covariance rates."""

    min_interval: float = _p(0.1, "s, I_min")
    max_interval: float = _p(2.0, "s, I_max")
    alpha: float = _p(0.4, "sigmoid steepness")
    beta: float = _p(2.0, "sigmoid offset")
    # 10: with normalized rates (1 = a typical rate) the smallest round value that puts
    # typical growth (x = +10) within 5 % of I_min and typical shrink (x = -10) within 5 % of
    # I_max (README, "Interval policies"). With rate_normalization 'none' pick them for the
    # raw rates (the thesis gives no values).
    lambda_p: float = _p(10.0, "scale of the trPCov rate (lambda_P)")
    lambda_o: float = _p(10.0, "scale of the trOCov rate (lambda_O)")
    w_p: float = _p(0.5, "weight of the position term (w_P); w_P + w_O = 1")
    w_o: float = _p(0.5, "weight of the orientation term (w_O); w_P + w_O = 1")
    rate_normalization: str = _p(
        "running_scale",
        "'none' (raw rates, thesis) or 'running_scale' (each rate divided by the running "
        "median of its absolute value)",
    )
    normalization_window: int = _p(50, "covariance updates in the running scale's window")
    normalization_floor: float = _p(
        1e-12, "1/s, rates below this fraction of the trace per second count as numerical noise")


@dataclass
class BudgetPolicyParams:
    """Caps mapping compute at a share of one core around any other policy."""

    wrapped: str = _p("adaptive", "policy whose interval is capped: static, threshold or adaptive")
    cpu_share: float = _p(0.3, "target share of one core spent in mapping cycles (0..1]")
    window: int = _p(20, "mapping cycles in the cost average")


@dataclass
class InnovationPolicyParams:
    """Error-controlled interval from each cycle's IMU-prediction innovation (README)."""

    min_interval: float = _p(0.1, "s, shortest interval")
    max_interval: float = _p(1.0, "s, longest interval")
    translation_tolerance: float = _p(
        0.1, "m, IMU-prediction error accepted before the next scan match (10 % of the 1 m "
        "correspondence radius)")
    rotation_tolerance: float = _p(
        0.005, "rad, rotation error accepted (moves a point at 20 m by 0.1 m)")
    translation_floor: float = _p(0.01, "m, registration noise removed from the innovation")
    rotation_floor: float = _p(0.0005, "rad, registration noise removed from the innovation")
    order: float = _p(2.0, "the prediction error grows like dt^order")
    growth: float = _p(1.5, "largest factor by which the interval grows per cycle")
    release: float = _p(0.8, "per-cycle decay of the held error rate (fast attack, slow release)")


@dataclass
class IntervalPolicyParams:
    type: str = _p("static", "static | threshold | adaptive | budget | innovation")

    threshold: ThresholdPolicyParams = field(default_factory=ThresholdPolicyParams)
    adaptive: AdaptivePolicyParams = field(default_factory=AdaptivePolicyParams)
    budget: BudgetPolicyParams = field(default_factory=BudgetPolicyParams)
    innovation: InnovationPolicyParams = field(default_factory=InnovationPolicyParams)


@dataclass
class ScanToMapParams:
    """Options of the scan-to-map registration (core/registration.py); defaults are LIO-SAM's."""

    degeneracy_check: str = _p(
        "first_iteration",
        "'first_iteration' (LIO-SAM: degenerate directions decided once, from the prediction) or "
        "'every_iteration' (re-decided each iteration: a poor prediction no longer freezes a "
        "direction the scan does constrain)")
    reject_linear_planes: bool = _p(
        False, "also reject surface neighbourhoods that LIO-SAM's edge test calls a line "
        "(one ring arc of a sparse map: the plane's tilt across it is noise)")
    reuse_correspondences_within: float = _p(
        0.02, "m: keep an iteration's lines and planes while scan points moved less than this "
        "since their nearest-neighbour search (0: search every iteration, as LIO-SAM)")


@dataclass
class ImuPreintegrationParams:
    """This project's options of IMU preintegration (LIO-SAM has none)."""

    incremental_odometry_rate: float = _p(
        50.0, "Hz, at most this rate of odometry/imu_incremental (image projection's input; "
        "0 = every IMU message, as LIO-SAM). odometry/imu stays at the IMU rate")
    correction_rotation_sigma: float = _p(
        0.05, "rad, sigma of a lidar-odometry correction's rotation (LIO-SAM's correctionNoise)")
    correction_translation_sigma: float = _p(
        0.1, "m, sigma of a lidar-odometry correction's position (LIO-SAM's correctionNoise); "
        "smaller trusts the lidar over the IMU's integration between mapping cycles")
    adapt_noise: bool = _p(
        True, "estimate a factor on imuAccNoise / imuGyrNoise / imuAccBiasN / imuGyrBiasN online "
        "(covariance matching of the corrections' innovations; inflate only; false: the "
        "configured noises, as LIO-SAM)")
    adapt_noise_window: int = _p(50, "corrections in the window of adapt_noise's innovations")
    adapt_noise_max_factor: float = _p(
        100.0, "cap of adapt_noise's factor on the IMU noise variances (100 = 10x the sigmas)")
    adapt_noise_gain: float = _p(
        0.1, "fraction of the way (in log) adapt_noise's factor moves to its target per correction")
    zero_velocity: bool = _p(
        True, "pin the velocity at zero while the lidar poses stand still (non-degenerate matches "
        "within zero_velocity_radius / _rotation over zero_velocity_min_span); false: LIO-SAM")
    zero_velocity_radius: float = _p(0.02, "m, how far apart poses at rest may be (registration noise)")
    zero_velocity_rotation: float = _p(0.01, "rad, how far apart the attitudes at rest may be")
    zero_velocity_min_span: float = _p(0.3, "s, how long the poses must stand still to be rest")
    zero_velocity_sigma: float = _p(0.01, "m/s, sigma of the zero-velocity prior at rest")
    prior_acc_bias_sigma: float = _p(
        0.1, "m/s^2, sigma of the accelerometer bias prior at initialization (LIO-SAM's "
        "priorBiasNoise 1e-3 claims a known bias; 0.1 is a MEMS unit's turn-on bias, ~10 mg)")
    prior_gyr_bias_sigma: float = _p(
        1e-3, "rad/s, sigma of the gyroscope bias prior at initialization (LIO-SAM's priorBiasNoise)")


@dataclass
class ImageProjectionParams:
    """This project's options of image projection (LIO-SAM has none)."""

    deskew: bool = _p(True, "move every point to the scan's stamp with the IMU (and IMU "
                      "odometry); false only to measure what deskew buys")
    skip_gated_scans: bool = _p(
        True, "leave out scans that the mapping gate has announced it will skip "
        "(lio_sam/mapping/gate_horizon): no deskew, features or transport for them; false = "
        "every scan goes through the front end, as LIO-SAM")


# --------------------------------------------------------------------------------------------
# LIO-SAM's parameters (defaults: its ROS 1 params.yaml for the public park bag)
# --------------------------------------------------------------------------------------------
@dataclass
class Params:
    # Topics
    pointCloudTopic: str = _p("points_raw", "raw point cloud (sensor_msgs/PointCloud2)")
    imuTopic: str = _p("imu_raw", "IMU (sensor_msgs/Imu)")
    odomTopic: str = _p("odometry/imu", "IMU-rate odometry published by imu_preintegration")
    gpsTopic: str = _p("gps/fix", "GPS (sensor_msgs/NavSatFix, converted to local ENU here)")
    sensorQosReliability: str = _p(
        "best_effort", "QoS of the cloud, IMU and GPS subscriptions: best_effort matches every "
        "publisher (LIO-SAM's SensorDataQoS) but may lose messages under load; reliable loses "
        "none but matches only reliable publishers (slam_run --lossless sets it: its player is)")

    # Frames
    lidarFrame: str = _p("base_link", "frame of the lidar")
    baselinkFrame: str = _p("base_link", "frame of the robot body")
    odometryFrame: str = _p("odom", "odometry frame")
    mapFrame: str = _p("map", "map frame")

    # GPS
    useImuHeadingInitialization: bool = _p(True, "start with the IMU's heading (needed with GPS)")
    useGpsElevation: bool = _p(False, "use the GPS altitude in the GPS factor")
    gpsCovThreshold: float = _p(2.0, "m^2, GPS fixes with a larger variance are not used")
    poseCovThreshold: float = _p(25.0, "m^2, add GPS factors only above this pose variance "
                                 "(gpsGate lio_sam only)")
    gpsGate: str = _p("innovation", "innovation (chi-square on the fix against the predicted "
                      "position) | lio_sam (0.2 s window + poseCovThreshold)")
    gpsGateChi2: float = _p(0.0, "chi-square bound of the innovation gate (0 = 99 %: 9.21 for "
                            "east/north, 11.34 with useGpsElevation)")
    gpsMaxTimeOffset: float = _p(0.5, "s, fix-to-keyframe stamp distance of the innovation gate")
    gpsDriftRate: float = _p(0.02, "odometry drift per metre since the last used fix, added to "
                             "the innovation covariance (1 sigma)")
    gpsLostAfter: float = _p(15.0, "s of fixes refused in a row before the track, not GPS, may be "
                             "taken as wrong (see gpsReanchorAgreement)")
    gpsReanchorAgreement: float = _p(0.7, "share of the fixes refused in the last gpsLostAfter s "
                                     "that must agree with their median offset (chi-square gate, "
                                     "fix noise) to re-anchor; fewer: multipath, never re-anchored")

    # Export
    savePCD: bool = _p(True, "write maps and trajectories when the node shuts down")
    savePCDDirectory: str = _p("", "folder for save_map and the shutdown files ('' = ./lio_sam_map)")
    saveMapResolution: float = _p(0.0, "m, voxel size of saved maps (0 = keep every point)")

    # Sensor
    sensor: str = _p("velodyne", "velodyne | ouster | livox")
    N_SCAN: int = _p(16, "number of lidar rings")
    Horizon_SCAN: int = _p(1800, "columns of the range image")
    downsampleRate: int = _p(1, "keep every n-th ring")
    lidarMinRange: float = _p(1.0, "m, nearer points are dropped")
    lidarMaxRange: float = _p(1000.0, "m, farther points are dropped")

    # IMU
    imuAccNoise: float = _p(3.9939570888238808e-03, "accelerometer white noise, m/s^2/sqrt(Hz)")
    imuGyrNoise: float = _p(1.5636343949698187e-03, "gyroscope white noise, rad/s/sqrt(Hz)")
    imuAccBiasN: float = _p(6.4356659353532566e-05, "accelerometer bias random walk")
    imuGyrBiasN: float = _p(3.5640318696367613e-05, "gyroscope bias random walk")
    imuGravity: float = _p(9.80511, "m/s^2")
    imuRPYWeight: float = _p(0.01, "weight of the IMU roll/pitch in the scan-to-map result")

    # Extrinsics (LIO-SAM conventions, see README "IMU extrinsics")
    extrinsicTrans: list[float] = _p([0.0, 0.0, 0.0], "lidar <- IMU translation")
    extrinsicRot: list[float] = _p(
        [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0],
        "row-major 3x3: acc_lidar = extrinsicRot * acc_imu (also the gyro)",
    )
    extrinsicRPY: list[float] = _p(
        [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
        "row-major 3x3: q_lidar = q_imu * inverse(quaternion(extrinsicRPY)) for the orientation",
    )

    # Features
    edgeThreshold: float = _p(1.0, "curvature above which a point may be an edge")
    surfThreshold: float = _p(0.1, "curvature below which a point may be a surface")
    edgeFeatureMinValidNum: int = _p(10, "fewer edge points: scan-to-map skipped")
    surfFeatureMinValidNum: int = _p(100, "fewer surface points: scan-to-map skipped")

    # Voxel filters
    odometrySurfLeafSize: float = _p(0.4, "m, surface features of a scan")
    mappingCornerLeafSize: float = _p(0.2, "m, edge features of the local map")
    mappingSurfLeafSize: float = _p(0.4, "m, surface features of the local map")

    # Motion constraint (for 2D robots)
    z_tollerance: float = _p(1000.0, "m, |z| bound of the pose (LIO-SAM's spelling)")
    rotation_tollerance: float = _p(1000.0, "rad, |roll|, |pitch| bound (LIO-SAM's spelling)")

    # CPU
    numberOfCores: int = _p(1, "accepted for compatibility; the Python core is single-threaded")
    mappingProcessInterval: float = _p(0.15, "s, minimum time between two mapping cycles (static policy)")

    # Surrounding map
    surroundingkeyframeAddingDistThreshold: float = _p(1.0, "m, keyframe when moved this far")
    surroundingkeyframeAddingAngleThreshold: float = _p(0.2, "rad, keyframe when turned this far")
    surroundingKeyframeDensity: float = _p(2.0, "m, spacing of keyframes in the local map")
    surroundingKeyframeSearchRadius: float = _p(50.0, "m, radius of the local map")
    surroundingKeyframeRecentSeconds: float = _p(10.0, "s, every keyframe this much older than the "
                                                 "newest joins the local map unthinned (LIO-SAM: "
                                                 "10 s, fixed); 0 = only the thinned ones")
    surroundingKeyframeMaxCount: int = _p(60, "most keyframes in the local map: the recent ones, then "
                                          "the nearest (0 = no cap, as LIO-SAM)")

    # Loop closure
    loopClosureEnableFlag: bool = _p(True, "detect loops and add loop factors")
    loopClosureFrequency: float = _p(1.0, "Hz, loop detection rate")
    surroundingKeyframeSize: int = _p(50, "recent keyframes always in the local map")
    historyKeyframeSearchRadius: float = _p(15.0, "m, loop candidates within this distance")
    historyKeyframeSearchTimeDiff: float = _p(30.0, "s, loop candidates older than this")
    historyKeyframeSearchNum: int = _p(25, "keyframes fused into the loop candidate's submap")
    historyKeyframeFitnessScore: float = _p(0.3, "m^2, ICP fitness needed to accept a loop")
    loopClosureFitness: str = _p("overlap", "how a loop is aligned and judged: overlap (coarse-to-"
                                 "fine ICP, yaw search, overlap + inlier RMS + drift check) or "
                                 "lio_sam (one 30 m ICP, historyKeyframeFitnessScore)")
    loopClosureInlierDistance: float = _p(0.5, "m, a loop point is matched within this (overlap)")
    loopClosureMinOverlap: float = _p(0.7, "fraction of the keyframe's points matched (overlap)")
    loopClosureMaxRmse: float = _p(0.3, "m, largest RMS distance of the matches (overlap)")
    loopClosureYawSearch: float = _p(10.0, "deg, ICP also starts this far off in yaw, 5 deg "
                                     "steps (overlap; 0: from the drifted pose only)")
    loopClosureMaxDriftRatio: float = _p(0.05, "largest plausible correction: 1 m + this x the "
                                         "path between the keyframes (overlap)")
    loopClosureMinConstraint: float = _p(0.02, "fraction of the matches whose normals constrain the "
                                         "weakest translation direction (overlap; a corridor: ~0)")
    loopClosureMinSpacing: float = _p(0.0, "m of travel after a loop factor before the next loop "
                                      "attempt (0 = every attempt, as LIO-SAM)")

    # Visualization
    globalMapVisualizationSearchRadius: float = _p(1000.0, "m, radius of the published global map")
    globalMapVisualizationPoseDensity: float = _p(10.0, "m, keyframe spacing of the global map")
    globalMapVisualizationLeafSize: float = _p(1.0, "m, voxel size of the global map")

    # This project
    interval_policy: IntervalPolicyParams = field(default_factory=IntervalPolicyParams)
    scan_to_map: ScanToMapParams = field(default_factory=ScanToMapParams)
    image_projection: ImageProjectionParams = field(default_factory=ImageProjectionParams)
    imu_preintegration: ImuPreintegrationParams = field(default_factory=ImuPreintegrationParams)

    # ----------------------------------------------------------------------------------------
    def validate(self) -> Params:
        """Coerce types and reject inconsistent values; returns self."""
        coerce_dataclass(self, "")
        errors = list(_validation_errors(self))
        if errors:
            raise ConfigError("invalid parameters:\n  - " + "\n  - ".join(errors))
        return self

    # Convenience views used by the core (numpy kept out of the dataclass fields)
    @property
    def extrinsic_rot(self):
        import numpy as np

        return np.asarray(self.extrinsicRot, dtype=float).reshape(3, 3)

    @property
    def extrinsic_rpy(self):
        import numpy as np

        return np.asarray(self.extrinsicRPY, dtype=float).reshape(3, 3)

    @property
    def extrinsic_trans(self):
        import numpy as np

        return np.asarray(self.extrinsicTrans, dtype=float).reshape(3)


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------
def _validation_errors(p: Params) -> Iterable[str]:
    def positive(name: str, value: float) -> Iterable[str]:
        if not (value > 0 and math.isfinite(value)):
            yield f"{name} = {value!r}: must be a positive number"

    if p.sensor not in SENSOR_TYPES:
        yield f"sensor = {p.sensor!r}: must be one of {', '.join(SENSOR_TYPES)}"
    for name in ("N_SCAN", "Horizon_SCAN", "downsampleRate"):
        if getattr(p, name) < 1:
            yield f"{name} = {getattr(p, name)!r}: must be >= 1"
    if p.downsampleRate >= 1 and p.N_SCAN % p.downsampleRate != 0:
        yield f"downsampleRate = {p.downsampleRate}: must divide N_SCAN = {p.N_SCAN}"
    if not (0.0 <= p.lidarMinRange < p.lidarMaxRange):
        yield (f"lidarMinRange = {p.lidarMinRange}, lidarMaxRange = {p.lidarMaxRange}: "
               "need 0 <= lidarMinRange < lidarMaxRange")
    for name in ("imuAccNoise", "imuGyrNoise", "imuAccBiasN", "imuGyrBiasN", "imuGravity"):
        yield from positive(name, getattr(p, name))
    from .core.loop_closure import FITNESS_MODES

    if p.loopClosureFitness not in FITNESS_MODES:
        yield f"loopClosureFitness = {p.loopClosureFitness!r}: must be one of {', '.join(FITNESS_MODES)}"
    if not 0.0 < p.loopClosureMinOverlap <= 1.0:
        yield f"loopClosureMinOverlap = {p.loopClosureMinOverlap!r}: must be in (0, 1]"
    for name in ("loopClosureYawSearch", "loopClosureMaxDriftRatio", "loopClosureMinConstraint",
                 "loopClosureMinSpacing"):
        if not (getattr(p, name) >= 0 and math.isfinite(getattr(p, name))):
            yield f"{name} = {getattr(p, name)!r}: must be a number >= 0"
    if p.sensorQosReliability not in SENSOR_QOS_RELIABILITIES:
        yield (f"sensorQosReliability = {p.sensorQosReliability!r}: must be one of "
               f"{', '.join(SENSOR_QOS_RELIABILITIES)}")
    if p.gpsGate not in ("innovation", "lio_sam"):
        yield f"gpsGate = {p.gpsGate!r}: must be innovation or lio_sam"
    for name in ("gpsMaxTimeOffset", "gpsLostAfter"):
        yield from positive(name, getattr(p, name))
    for name in ("gpsGateChi2", "gpsDriftRate"):
        if not (getattr(p, name) >= 0 and math.isfinite(getattr(p, name))):
            yield f"{name} = {getattr(p, name)!r}: must be a number >= 0"
    if not 0.0 < p.gpsReanchorAgreement <= 1.0:
        yield f"gpsReanchorAgreement = {p.gpsReanchorAgreement!r}: must be in (0, 1]"
    for name, n in (("extrinsicTrans", 3), ("extrinsicRot", 9), ("extrinsicRPY", 9)):
        value = getattr(p, name)
        if len(value) != n:
            yield f"{name} has {len(value)} values: needs {n} (row-major)"
    for name in ("extrinsicRot", "extrinsicRPY"):
        value = getattr(p, name)
        if len(value) == 9:
            m = [value[0:3], value[3:6], value[6:9]]
            mtm = [[sum(m[k][i] * m[k][j] for k in range(3)) for j in range(3)] for i in range(3)]
            off = max(abs(mtm[i][j] - (1.0 if i == j else 0.0)) for i in range(3) for j in range(3))
            if off > 1e-3:
                yield f"{name} is not a rotation matrix (R^T R differs from I by {off:.3g})"
    for name in ("odometrySurfLeafSize", "mappingCornerLeafSize", "mappingSurfLeafSize",
                 "surroundingKeyframeDensity", "surroundingKeyframeSearchRadius",
                 "mappingProcessInterval", "loopClosureFrequency",
                 "historyKeyframeSearchRadius", "historyKeyframeFitnessScore",
                 "loopClosureInlierDistance", "loopClosureMaxRmse",
                 "globalMapVisualizationLeafSize", "globalMapVisualizationPoseDensity"):
        yield from positive(name, getattr(p, name))
    if not p.surroundingKeyframeRecentSeconds >= 0:
        yield (f"surroundingKeyframeRecentSeconds = {p.surroundingKeyframeRecentSeconds}: must be "
               ">= 0 (0 keeps only the keyframes thinned by surroundingKeyframeDensity)")
    if p.saveMapResolution < 0:
        yield f"saveMapResolution = {p.saveMapResolution}: must be >= 0 (0 keeps every point)"
    for name in ("edgeFeatureMinValidNum", "surfFeatureMinValidNum", "surroundingKeyframeSize",
                 "historyKeyframeSearchNum", "surroundingKeyframeMaxCount"):
        if getattr(p, name) < 0:
            yield f"{name} = {getattr(p, name)}: must be >= 0"
    yield from _policy_errors(p.interval_policy)
    rate = p.imu_preintegration.incremental_odometry_rate
    if not (rate >= 0 and math.isfinite(rate)):
        yield (f"imu_preintegration.incremental_odometry_rate = {rate}: must be >= 0 Hz "
               "(0 publishes every IMU message)")
    for name in ("correction_rotation_sigma", "correction_translation_sigma", "zero_velocity_radius",
                 "zero_velocity_rotation", "zero_velocity_min_span", "zero_velocity_sigma",
                 "prior_acc_bias_sigma", "prior_gyr_bias_sigma"):
        v = getattr(p.imu_preintegration, name)
        if not (v > 0 and math.isfinite(v)):
            yield f"imu_preintegration.{name} = {v}: must be > 0"
    ip = p.imu_preintegration
    if ip.adapt_noise_window < 2:
        yield f"imu_preintegration.adapt_noise_window = {ip.adapt_noise_window}: must be >= 2 corrections"
    if not (ip.adapt_noise_max_factor >= 1 and math.isfinite(ip.adapt_noise_max_factor)):
        yield (f"imu_preintegration.adapt_noise_max_factor = {ip.adapt_noise_max_factor}: must be "
               ">= 1 (a cap on the variance factor; the configured noises are its floor)")
    if not (0 < ip.adapt_noise_gain <= 1):
        yield f"imu_preintegration.adapt_noise_gain = {ip.adapt_noise_gain}: must be in (0, 1]"
    if not (p.scan_to_map.reuse_correspondences_within >= 0):
        yield (f"scan_to_map.reuse_correspondences_within = "
               f"{p.scan_to_map.reuse_correspondences_within}: must be >= 0 m")
    if p.scan_to_map.degeneracy_check not in DEGENERACY_CHECKS:
        yield (f"scan_to_map.degeneracy_check = {p.scan_to_map.degeneracy_check!r}: use one of "
               f"{', '.join(DEGENERACY_CHECKS)}")


def _policy_errors(ip: IntervalPolicyParams) -> Iterable[str]:
    """The policy constructors of core/interval_policy.py are the one source of the policies'
    rules: every section is built (not only the selected type's, so that a bad value in a file
    is reported before someone switches to that policy) and its error is named in full."""
    from .core.interval_policy import (
        POLICY_TYPES,
        IntervalPolicyError,
        check_policy_section,
    )

    if ip.type not in POLICY_TYPES:
        yield (f"interval_policy.type = {ip.type!r}: unknown policy, use one of "
               f"{', '.join(POLICY_TYPES)}")
    for section in ("threshold", "adaptive", "budget", "innovation"):
        try:
            check_policy_section(ip, section)
        except IntervalPolicyError as exc:
            yield f"interval_policy.{section}.{exc}"


# --------------------------------------------------------------------------------------------
# Params from dotted names and parameter files (the formats: config_io.py)
# --------------------------------------------------------------------------------------------
def param_docs(p: Any = None, prefix: str = "") -> dict[str, str]:
    """Dotted parameter name -> one-line description (for descriptors and the README)."""
    p = Params() if p is None else p
    return {name: f.metadata.get("doc", "") for name, f, _ in leaf_fields(p, prefix)}


def params_from_flat(values: Mapping[str, Any], *, strict: bool = True) -> Params:
    """Build and validate :class:`Params` from dotted names; unknown names are an error
    (with a suggestion) when ``strict``."""
    p = Params()
    known = flatten_params(p)
    unknown = [k for k in values if k not in known]
    if unknown and strict:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, known, n=1)
            hints.append(f"{k!r}" + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise ConfigError("unknown parameter(s): " + ", ".join(hints))
    for key, value in values.items():
        if key not in known:
            continue
        target = p
        *sections, leaf = key.split(".")
        for s in sections:
            target = getattr(target, s)
        setattr(target, leaf, value)
    return p.validate()


def load_params(
    paths: Sequence[str | Path] = (),
    overrides: Sequence[str] | Mapping[str, Any] = (),
    *,
    node_name: str | None = None,
    strict: bool = True,
) -> Params:
    """Defaults, then each YAML file in order, then ``-p`` style overrides; validated."""
    values: dict[str, Any] = {}
    for path in paths:
        values.update(read_param_yaml(path, node_name))
    if isinstance(overrides, Mapping):
        values.update(overrides)
    else:
        for text in overrides:
            k, v = parse_override(text)
            values[k] = v
    return params_from_flat(values, strict=strict)
