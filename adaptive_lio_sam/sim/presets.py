"""What a synthetic bag is made of: one typed :class:`SimConfig` and the named presets.

A preset is a :class:`SimConfig` with some fields changed; options given by the user (CLI or
:func:`sim_config` keywords) override the preset. Everything the generator does is decided
by the config and its ``seed``, so that the same config always writes the same bag.
"""
from __future__ import annotations

import dataclasses
import difflib
import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from ..config import Params
from .imu_errors import IMU_SPECS

__all__ = [
    "SimError",
    "SimConfig",
    "PRESETS",
    "WORLDS",
    "ROUTES",
    "EXTRINSICS",
    "sim_config",
    "config_from_dict",
]

WORLDS = ("park", "urban", "field", "corridor", "street")
ROUTES = ("loop", "zigzag", "straight")
# worlds built along a straight route (sim/weak_worlds.py), and the one that needs a street grid
STRAIGHT_WORLDS = ("corridor", "street")
OUTAGE_KINDS = ("silent", "no_fix")
CLOUD_LOG_TIMES = ("end", "stamp")

# LIO-SAM's IMU mountings. "park" is the public park bag's (ROS 1 master params.yaml): the
# MicroStrain reports acc/gyro in a frame rotated by pi about y, and its orientation in a frame
# rotated by +90 deg about z.
EXTRINSICS: dict[str, dict[str, list[float]]] = {
    "park": {
        "extrinsicRot": [-1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, -1.0],
        "extrinsicRPY": [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0],
    },
    "identity": {
        "extrinsicRot": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
        "extrinsicRPY": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
    },
    # an IMU on its side (rotated +90 deg about the lidar x axis), orientation in the same
    # frame as acc/gyro: a rotation that is not its own transpose, so that a transposed
    # convention anywhere shows (the park mounting's matrices are symmetric about it)
    "rotated": {
        "extrinsicRot": [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
        "extrinsicRPY": [1.0, 0.0, 0.0, 0.0, 0.0, -1.0, 0.0, 1.0, 0.0],
    },
}

_LIO = Params()


class SimError(ValueError):
    """Bad simulator input; the message names the option and what to do."""


@dataclass(frozen=True)
class SimConfig:
    """Every choice behind one synthetic bag (units in the comments)."""

    preset: str = "park"
    world: str = "park"                 # park | urban | field | corridor | street
    route: str = "loop"                 # loop (comes back past its start) | zigzag (fast turns)
                                        # | straight (east from the origin)
    duration: float = 120.0             # s of bag, including the rest at the start
    seed: int = 0
    start_time: float = 1_700_000_000.0  # s, bag time of the first IMU sample and scan

    # Motion
    speed: float = 1.5                  # m/s, cruise speed along the route
    max_turn_rate_deg: float = 60.0     # deg/s, the speed is lowered in curves to respect it
    max_accel: float = 1.0              # m/s^2 along the route
    max_lateral_accel: float = 2.0      # m/s^2 in curves
    rest_duration: float = 2.0          # s exactly at rest at the start (IMU initialization)
    sensor_height: float = 0.8          # m, lidar origin above the ground
    wobble_deg: tuple[float, float, float] = (1.0, 0.8, 0.5)  # roll, pitch, yaw at cruise speed
    bounce: float = 0.005               # m, vertical bounce amplitude at cruise speed
    world_margin: float = 60.0          # m of world around the route's bounding box

    # LiDAR (VLP-16)
    lidar_rate: float = 10.0            # Hz, sweeps per second
    range_noise: float = 0.015          # m, sigma along the ray
    min_range: float = 0.9              # m (the velodyne driver's default)
    max_range: float = 100.0            # m
    dropout: float = 0.01               # probability of a lost return on a hit
    cloud_log_time: str = "end"         # end: logged when the sweep ends (a driver) | stamp:
                                        # logged at the header stamp, the sweep start
    point_time: bool = True             # per-point ``time`` field (False: a lidar without it)
    point_ring: bool = True             # ``ring`` field (False: rings from elevation only)

    # IMU (9-axis, LIO-SAM's densities by default)
    imu_rate: float = 200.0             # Hz
    imu_acc_noise: float = _LIO.imuAccNoise    # m/s^2/sqrt(Hz)
    imu_gyr_noise: float = _LIO.imuGyrNoise    # rad/s/sqrt(Hz)
    imu_acc_bias_n: float = _LIO.imuAccBiasN   # m/s^3/sqrt(Hz), bias random walk
    imu_gyr_bias_n: float = _LIO.imuGyrBiasN   # rad/s^2/sqrt(Hz)
    imu_acc_bias0: float = 0.02         # m/s^2, sigma of the initial accelerometer bias per axis
    imu_gyr_bias0: float = 0.001        # rad/s, sigma of the initial gyro bias per axis
    gravity: float = _LIO.imuGravity    # m/s^2
    heading_offset_deg: float = 2.0     # deg, AHRS heading minus true heading
    ahrs_noise_deg: tuple[float, float, float] = (0.1, 0.1, 0.3)  # roll, pitch, yaw sigma
    extrinsics: str = "park"            # park | identity (rotations, LIO-SAM conventions)
    imu_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # m, extrinsicTrans
    # Real-rig IMU errors (sim/imu_errors.py; all off by default: the ideal model)
    imu_model: str = "ideal"            # ideal | 3dm-gx5-25 | icm-20948 (datasheet error model)
    imu_error_scale: float = 1.0        # x the datasheet's scale/cross-axis/instability/g-sens.
    imu_time_offset: float = 0.0        # s, IMU stamps later than the motion they measure
    imu_mounting_error_deg: tuple[float, float, float] = (0.0, 0.0, 0.0)  # roll, pitch, yaw
    vibration_acc: float = 0.0          # m/s^2 RMS per axis at cruise speed (12-45 Hz tones)
    vibration_gyr_deg: float = 0.0      # deg/s RMS per axis at cruise speed

    # Aggressive motion (all off by default)
    yaw_sweep_deg: float = 0.0          # deg, amplitude of quick look-around yaw swings
    yaw_sweep_rate_deg: float = 150.0   # deg/s, their peak yaw rate
    yaw_sweep_every: float = 8.0        # s, mean time between swings
    gait_hz: float = 0.0                # Hz, step frequency of a walking / running carrier
    gait_bounce: float = 0.0            # m, vertical bounce amplitude of the gait
    stops: int = 0                      # full stops (2 s each) spread along the route

    # GPS (NavSatFix)
    gps: bool = True
    gps_rate: float = 1.0               # Hz
    gps_datum: tuple[float, float, float] = (40.5, -74.45, 30.0)  # lat deg, lon deg, alt m
    gps_sigma_h: float = 0.5            # m, per horizontal axis
    gps_sigma_v: float = 1.0            # m
    # (start, end, kind) as fractions of the duration: "silent" = no messages, "no_fix" =
    # messages with STATUS_NO_FIX
    gps_outages: tuple[tuple[float, float, str], ...] = ((0.40, 0.48, "silent"),
                                                         (0.70, 0.75, "no_fix"))
    gps_multipath: float = 0.0          # fraction of fixes inside multipath bursts
    gps_multipath_m: float = 0.0        # m, sigma of a burst's horizontal jump (not reported
    #                                     in the covariance: the receiver does not know)

    # Topics and frames (park: the LIO-SAM park bag's, so config/params.yaml runs unchanged)
    lidar_topic: str = "points_raw"
    imu_topic: str = "imu_raw"
    gps_topic: str = "gps/fix"
    lidar_frame: str = "base_link"
    imu_frame: str = "imu_link"
    gps_frame: str = "gps"

    # ------------------------------------------------------------------------------------
    def validate(self) -> SimConfig:
        """Raise :class:`SimError` naming every bad option; returns self."""
        errors = list(_errors(self))
        if errors:
            raise SimError("invalid simulator options: " + "; ".join(errors))
        return self

    def replace(self, **changes: Any) -> SimConfig:
        """A copy with some fields changed (unknown names are an error with a suggestion)."""
        return dataclasses.replace(self, **_checked(changes))

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)

    @property
    def extrinsic_params(self) -> dict[str, list[float]]:
        """LIO-SAM's extrinsicRot / extrinsicRPY / extrinsicTrans for this bag."""
        return {**EXTRINSICS[self.extrinsics], "extrinsicTrans": [float(v) for v in self.imu_offset]}

    def lio_sam_params(self) -> dict[str, Any]:
        """The LIO-SAM parameters that differ per bag (topics, frame, extrinsics, gravity)."""
        return {
            "pointCloudTopic": self.lidar_topic,
            "imuTopic": self.imu_topic,
            "gpsTopic": self.gps_topic,
            "lidarFrame": self.lidar_frame,
            "imuGravity": self.gravity,
            **self.extrinsic_params,
        }


_PRESET_CHANGES: dict[str, dict[str, Any]] = {
    # A few seconds for unit tests: the 2 s rest, then a fast (~60 deg/s) turn right away.
    "tiny": dict(preset="tiny", world="park", route="zigzag", duration=6.0, world_margin=40.0,
                 gps_outages=((0.30, 0.50, "silent"), (0.60, 0.85, "no_fix"))),
    # The default demo bag: a ~2 minute trail loop through a wooded park, back past its start.
    "park": dict(preset="park"),
    # City blocks at car speed, other topics and identity extrinsics to exercise the config.
    "urban": dict(preset="urban", world="urban", route="loop", duration=90.0, speed=6.0,
                  max_accel=1.5, max_lateral_accel=3.0, sensor_height=1.9,
                  wobble_deg=(0.4, 0.4, 0.2), bounce=0.003, world_margin=40.0,
                  extrinsics="identity", lidar_topic="velodyne_points", imu_topic="imu/data",
                  gps_topic="fix", lidar_frame="velodyne"),
}


def _datasheet(model: str) -> dict[str, Any]:
    """The ideal-model fields a datasheet fixes: noise densities and the turn-on bias (drawn
    uniformly within +-tolerance by the part; a Gaussian of the same sigma here)."""
    spec = IMU_SPECS[model]
    return dict(imu_model=model, imu_acc_noise=spec.acc_noise, imu_gyr_noise=spec.gyr_noise,
                imu_acc_bias0=spec.acc_bias0 / math.sqrt(3.0),
                imu_gyr_bias0=spec.gyr_bias0 / math.sqrt(3.0))


# Real rigs (README "Real-rig sensor errors" gives every number and its source).
_PRESET_CHANGES.update({
    # The LIO-SAM park rig: a 3DM-GX5-25-class IMU mounted 1 deg off the published extrinsics,
    # stamped 5 ms late, chassis vibration, quick 150 deg/s look-around swings, GPS under trees.
    "park-rig": dict(preset="park-rig", world="park", route="loop", duration=90.0, speed=1.6,
                     **_datasheet("3dm-gx5-25"), imu_time_offset=0.005,
                     imu_mounting_error_deg=(0.5, -0.7, 0.5), vibration_acc=0.3,
                     vibration_gyr_deg=0.3, yaw_sweep_deg=45.0, yaw_sweep_rate_deg=130.0,
                     yaw_sweep_every=8.0, gps_multipath=0.1, gps_multipath_m=3.0),
    # A slow skid-steer vehicle through city blocks: the same IMU and mounting errors, spin
    # turns at 150 deg/s, two full stops, rougher vibration, urban-canyon multipath.
    "vehicle-urban": {**_PRESET_CHANGES["urban"], **{
        "preset": "vehicle-urban", "route": "zigzag", "duration": 60.0, "speed": 1.6,
        "max_accel": 1.0,
        **_datasheet("3dm-gx5-25"), "imu_time_offset": 0.005,
        "imu_mounting_error_deg": (0.5, -0.7, 0.5), "vibration_acc": 0.5,
        "max_turn_rate_deg": 50.0, "vibration_gyr_deg": 0.5, "yaw_sweep_deg": 45.0,
        "yaw_sweep_rate_deg": 110.0,
        "yaw_sweep_every": 8.0, "stops": 2, "gps_multipath": 0.25, "gps_multipath_m": 5.0}},
    # A consumer ICM-20948 carried by a runner: 2.8 Hz gait with 3 cm bounce, fast zigzag turns,
    # look-around swings, stops and starts, an unsynchronized 10 ms late stamp, 2 deg mounting.
    "handheld-aggressive": dict(
        preset="handheld-aggressive", world="park", route="zigzag", duration=60.0, speed=2.5,
        max_turn_rate_deg=90.0, max_accel=2.0, max_lateral_accel=4.0, sensor_height=1.3,
        wobble_deg=(3.0, 3.0, 2.0), **_datasheet("icm-20948"), imu_time_offset=0.010,
        imu_mounting_error_deg=(1.0, 1.5, -0.8), vibration_acc=0.2, vibration_gyr_deg=0.5,
        yaw_sweep_deg=40.0, yaw_sweep_rate_deg=70.0, yaw_sweep_every=6.0, gait_hz=2.8,
        gait_bounce=0.03, stops=2, gps_multipath=0.15, gps_multipath_m=4.0),
})
# Scenes where scan matching is weak (sim/weak_worlds.py; README "Synthetic bags"), with the
# real-rig sensors above: the park rig's unit, mounting, stamps, vibration, swings and GPS.
_PRESET_CHANGES.update({
    # an open meadow: x, y and yaw rest on a fence, poles and trees 30-60 m away
    "field-rig": {**_PRESET_CHANGES["park-rig"], "preset": "field-rig", "world": "field",
                  "world_margin": 45.0},
    # a straight garden path between two long hedges: translation along it nearly unobservable
    "corridor-rig": {**_PRESET_CHANGES["park-rig"], "preset": "corridor-rig", "world": "corridor",
                     "route": "straight", "duration": 60.0, "world_margin": 60.0},
    # the vehicle-urban robot down one long straight street of facades, cars and poles
    "street-vehicle": {**_PRESET_CHANGES["vehicle-urban"], "preset": "street-vehicle",
                       "world": "street", "route": "straight", "world_margin": 50.0},
})
PRESETS: dict[str, SimConfig] = {
    name: SimConfig(**changes) for name, changes in _PRESET_CHANGES.items()
}

_FIELDS = {f.name: f for f in dataclasses.fields(SimConfig)}


def _checked(changes: Mapping[str, Any]) -> dict[str, Any]:
    unknown = [k for k in changes if k not in _FIELDS]
    if unknown:
        hints = []
        for k in unknown:
            close = difflib.get_close_matches(k, list(_FIELDS), n=1)
            hints.append(repr(k) + (f" (did you mean {close[0]!r}?)" if close else ""))
        raise SimError("unknown simulator option(s): " + ", ".join(hints))
    out = {}
    for k, v in changes.items():
        if isinstance(v, np.generic):
            v = v.item()  # numpy scalars behave like the Python numbers they hold
        default = getattr(SimConfig(), k)
        if isinstance(default, tuple) and isinstance(v, list):
            v = tuple(tuple(x) if isinstance(x, list) else x for x in v)
        out[k] = v
    return out


def sim_config(preset: str = "park", **overrides: Any) -> SimConfig:
    """The preset's config with ``overrides`` applied, validated."""
    if preset not in PRESETS:
        raise SimError(f"unknown preset {preset!r}: use one of {', '.join(PRESETS)}")
    return PRESETS[preset].replace(**overrides).validate()


def config_from_dict(values: Mapping[str, Any]) -> SimConfig:
    """Inverse of :meth:`SimConfig.to_dict` (as read back from ``sim_metadata.json``)."""
    return SimConfig().replace(**dict(values)).validate()


# ------------------------------------------------------------------------------------ checks
def _errors(c: SimConfig):
    def finite_positive(name: str, lo: float = 0.0, hi: float = math.inf) -> None:
        value = getattr(c, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or not (lo < value <= hi):
            bad.append(f"{name} = {value!r}: must be a number in ({lo:g}, {hi:g}]")

    bad: list[str] = []
    if c.world not in WORLDS:
        bad.append(f"world = {c.world!r}: use one of {', '.join(WORLDS)}")
    if c.route not in ROUTES:
        bad.append(f"route = {c.route!r}: use one of {', '.join(ROUTES)}")
    elif c.world in STRAIGHT_WORLDS and c.route != "straight":
        bad.append(f"world = {c.world!r} is built along a straight route: use route = 'straight'")
    elif c.world == "urban" and c.route == "straight":
        bad.append("world = 'urban' needs its street grid: use route = 'loop' or 'zigzag' (or "
                   "world = 'street' for one straight street)")
    if c.extrinsics not in EXTRINSICS:
        bad.append(f"extrinsics = {c.extrinsics!r}: use one of {', '.join(EXTRINSICS)}")
    if isinstance(c.seed, bool) or not isinstance(c.seed, int) or c.seed < 0:
        bad.append(f"seed = {c.seed!r}: must be an integer >= 0")
    finite_positive("speed", 0.0, 30.0)
    finite_positive("max_turn_rate_deg", 1.0, 360.0)
    finite_positive("max_accel", 0.0, 20.0)
    finite_positive("max_lateral_accel", 0.0, 20.0)
    finite_positive("sensor_height", 0.0, 10.0)
    finite_positive("world_margin", 5.0, 1000.0)
    finite_positive("lidar_rate", 1.0, 40.0)
    finite_positive("imu_rate", 10.0, 2000.0)
    if c.cloud_log_time not in CLOUD_LOG_TIMES:
        bad.append(f"cloud_log_time = {c.cloud_log_time!r}: use one of {', '.join(CLOUD_LOG_TIMES)}")
    for name in ("point_time", "point_ring"):
        if not isinstance(getattr(c, name), bool):
            bad.append(f"{name} = {getattr(c, name)!r}: must be true or false")
    finite_positive("gravity", 1.0, 20.0)
    finite_positive("max_range", 1.0, 1000.0)
    finite_positive("gps_rate", 0.0, 50.0)
    finite_positive("gps_sigma_h", 0.0, 100.0)
    finite_positive("gps_sigma_v", 0.0, 100.0)
    for name in ("range_noise", "min_range", "dropout", "imu_acc_noise", "imu_gyr_noise",
                 "imu_acc_bias_n", "imu_gyr_bias_n", "imu_acc_bias0", "imu_gyr_bias0", "bounce",
                 "rest_duration"):
        value = getattr(c, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value) \
                or value < 0:
            bad.append(f"{name} = {value!r}: must be a number >= 0")
    if isinstance(c.dropout, (int, float)) and c.dropout >= 1:
        bad.append(f"dropout = {c.dropout}: must be < 1")
    if isinstance(c.min_range, (int, float)) and isinstance(c.max_range, (int, float)) \
            and c.min_range >= c.max_range:
        bad.append(f"min_range = {c.min_range} must be below max_range = {c.max_range}")
    if isinstance(c.duration, bool) or not isinstance(c.duration, (int, float)) \
            or not math.isfinite(c.duration) or c.duration <= 0:
        bad.append(f"duration = {c.duration!r}: must be a positive number of seconds")
    elif isinstance(c.rest_duration, (int, float)) and isinstance(c.lidar_rate, (int, float)) \
            and c.lidar_rate > 0 and c.duration < c.rest_duration + 3.0 / c.lidar_rate + 1.0:
        bad.append(f"duration = {c.duration} s: too short, needs at least rest_duration + 1 s "
                   f"of motion + 3 sweeps ({c.rest_duration + 1.0 + 3.0 / c.lidar_rate:g} s)")
    elif c.duration > 3600:
        bad.append(f"duration = {c.duration} s: at most 3600 s (bags grow ~6 MB per second)")
    if isinstance(c.start_time, bool) or not isinstance(c.start_time, (int, float)) \
            or not (0.0 <= c.start_time < 2.1e9):
        # builtin_interfaces/Time.sec is an int32
        bad.append(f"start_time = {c.start_time!r}: must be seconds since the epoch in [0, 2.1e9)")
    if isinstance(c.heading_offset_deg, bool) or not isinstance(c.heading_offset_deg, (int, float)) \
            or not (-180.0 <= c.heading_offset_deg <= 180.0):
        bad.append(f"heading_offset_deg = {c.heading_offset_deg!r}: must be in [-180, 180] deg")
    models = ("ideal", *IMU_SPECS)
    if c.imu_model not in models:
        bad.append(f"imu_model = {c.imu_model!r}: use one of {', '.join(models)}")
    for name, lo, hi in (("imu_time_offset", -0.1, 0.1), ("imu_error_scale", 0.0, 100.0),
                         ("vibration_acc", 0.0, 50.0),
                         ("vibration_gyr_deg", 0.0, 100.0), ("yaw_sweep_deg", 0.0, 90.0),
                         ("yaw_sweep_rate_deg", 1.0, 500.0), ("yaw_sweep_every", 1.0, 1000.0),
                         ("gait_hz", 0.0, 5.0), ("gait_bounce", 0.0, 0.2),
                         ("gps_multipath", 0.0, 0.9), ("gps_multipath_m", 0.0, 100.0)):
        value = getattr(c, name)
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value) or not (lo <= value <= hi):
            bad.append(f"{name} = {value!r}: must be a number in [{lo:g}, {hi:g}]")
    if isinstance(c.stops, bool) or not isinstance(c.stops, int) or not (0 <= c.stops <= 20):
        bad.append(f"stops = {c.stops!r}: must be an integer in [0, 20]")
    for name in ("wobble_deg", "ahrs_noise_deg", "imu_offset", "gps_datum", "imu_mounting_error_deg"):
        value = getattr(c, name)
        try:
            ok = len(value) == 3 and all(math.isfinite(float(v)) for v in value)
        except (TypeError, ValueError):
            ok = False
        if not ok:
            bad.append(f"{name} = {value!r}: needs 3 numbers")
    try:
        lat, lon, alt = (float(v) for v in c.gps_datum)
        if not (-85.0 <= lat <= 85.0 and -180.0 <= lon <= 180.0 and -500.0 <= alt <= 9000.0):
            bad.append(f"gps_datum = {c.gps_datum!r}: latitude in [-85, 85], longitude in "
                       "[-180, 180], altitude in [-500, 9000] m")
    except (TypeError, ValueError):
        pass
    try:
        for start, end, kind in c.gps_outages:
            if kind not in OUTAGE_KINDS or not (0.0 <= float(start) < float(end) <= 1.0):
                raise ValueError
    except (TypeError, ValueError):
        bad.append(f"gps_outages = {c.gps_outages!r}: needs (start, end, kind) with "
                   f"0 <= start < end <= 1 (fractions of the duration), kind in {OUTAGE_KINDS}")
    for name in ("lidar_topic", "imu_topic", "gps_topic"):
        value = getattr(c, name)
        if not isinstance(value, str) or not value.strip("/") or " " in value:
            bad.append(f"{name} = {value!r}: must be a ROS topic name")
    topics = [c.lidar_topic, c.imu_topic] + ([c.gps_topic] if c.gps else [])
    if len(set(topics)) != len(topics):
        bad.append(f"topics {topics} must differ")
    for name in ("lidar_frame", "imu_frame", "gps_frame"):
        value = getattr(c, name)
        if not isinstance(value, str) or not value or " " in value:
            bad.append(f"{name} = {value!r}: must be a frame id")
    return iter(bad)
