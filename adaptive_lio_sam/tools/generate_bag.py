"""``generate_bag``: write a synthetic VLP-16 + IMU + GPS bag with exact ground truth.

    generate_bag data/park                       # the default demo bag (~2 min park loop)
    generate_bag data/tiny --preset tiny         # a few seconds, for tests
    generate_bag data/city --preset urban --duration 60 --speed 8 --seed 3

Every option overrides the preset; see ``--help``. Errors are one line on stderr and exit 2.
"""
from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

from .. import cli
from ..sim.presets import EXTRINSICS, PRESETS, ROUTES, WORLDS, SimError, sim_config

__all__ = ["main", "build_parser"]

PROG = "generate_bag"


class _Parser(cli.ArgumentParser):
    def error(self, message: str) -> None:  # one line instead of usage + message
        raise _UsageError(message)


class _UsageError(Exception):
    pass


def _triple(text: str) -> tuple[float, float, float]:
    parts = [p for p in text.replace(",", " ").split() if p]
    try:
        values = tuple(float(p) for p in parts)
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not three numbers") from None
    if len(values) != 3:
        raise argparse.ArgumentTypeError(f"{text!r}: needs three numbers, e.g. 0.1,0,0.05")
    return values  # type: ignore[return-value]


def build_parser() -> argparse.ArgumentParser:
    p = cli.parser(PROG, "Write a synthetic LiDAR (VLP-16) + IMU + GPS rosbag2 (mcap) with exact "
                   "ground truth beside it (ground_truth.txt, gps_truth.txt, sim_metadata.json).",
                   cls=_Parser)
    p.add_argument("output", help="bag folder to create (must not exist unless --force)")
    p.add_argument("--preset", default="park", help=f"one of {', '.join(PRESETS)} (default park)")
    p.add_argument("--duration", type=float, help="seconds of bag, including the 2 s rest")
    p.add_argument("--world", help=f"one of {', '.join(WORLDS)}")
    p.add_argument("--route", help=f"one of {', '.join(ROUTES)} (loop returns past its start; "
                   "zigzag makes fast turns; straight runs east, for the corridor and street worlds)")
    p.add_argument("--seed", type=int, help="random seed: same seed, same bag")
    p.add_argument("--speed", type=float, help="cruise speed, m/s (walking 1.5, car 6-15)")
    p.add_argument("--max-turn-rate", type=float, dest="max_turn_rate_deg", help="deg/s")
    p.add_argument("--imu-rate", type=float, help="Hz (default 200)")
    p.add_argument("--lidar-topic", help="PointCloud2 topic")
    p.add_argument("--imu-topic", help="Imu topic")
    p.add_argument("--gps-topic", help="NavSatFix topic")
    p.add_argument("--lidar-frame", help="frame id of the clouds (LIO-SAM lidarFrame)")
    p.add_argument("--extrinsics", help=f"IMU mounting: one of {', '.join(EXTRINSICS)} "
                   "(park = the LIO-SAM park bag's extrinsicRot / extrinsicRPY)")
    p.add_argument("--imu-offset", type=_triple, help="IMU position in the lidar frame, m "
                   "(LIO-SAM extrinsicTrans), e.g. 0.1,0,-0.05")
    p.add_argument("--heading-offset", type=float, dest="heading_offset_deg",
                   help="AHRS heading error, deg (default 2; 0 for a perfect compass)")
    p.add_argument("--imu-model", help="IMU error model: ideal, 3dm-gx5-25 or icm-20948 (scale "
                   "factor, misalignment, bias instability, g-sensitivity, range; README "
                   "'Real-rig sensor errors')")
    p.add_argument("--imu-error-scale", type=float, help="x the datasheet's scale factor, "
                   "cross-axis, bias instability and g-sensitivity (default 1)")
    p.add_argument("--imu-time-offset", type=float, help="s, IMU stamps late by this much")
    p.add_argument("--imu-mounting-error", type=_triple, dest="imu_mounting_error_deg",
                   help="deg roll,pitch,yaw of the real IMU mounting against the extrinsics")
    p.add_argument("--vibration-acc", type=float, help="m/s^2 RMS per axis at cruise speed")
    p.add_argument("--vibration-gyr", type=float, dest="vibration_gyr_deg",
                   help="deg/s RMS per axis at cruise speed")
    p.add_argument("--yaw-sweep", type=float, dest="yaw_sweep_deg",
                   help="deg, amplitude of quick look-around yaw swings (0 = none)")
    p.add_argument("--yaw-sweep-rate", type=float, dest="yaw_sweep_rate_deg",
                   help="deg/s, peak yaw rate of the swings (default 150)")
    p.add_argument("--gait-hz", type=float, help="step frequency of a walking/running gait, Hz")
    p.add_argument("--gait-bounce", type=float, help="m, vertical bounce of the gait")
    p.add_argument("--stops", type=int, help="number of full stops along the route")
    p.add_argument("--gps-multipath", type=float, help="share of GPS fixes in multipath bursts")
    p.add_argument("--gps-multipath-m", type=float, help="m, sigma of a multipath jump")
    p.add_argument("--no-gps", action="store_true", help="no NavSatFix topic")
    p.add_argument("--gps-datum", type=_triple, help="lat,lon,alt of the world origin (deg, deg, m)")
    p.add_argument("--start-time", type=float, help="bag time of the first message, s since epoch")
    p.add_argument("--cloud-log-time", choices=("end", "stamp"),
                   help="log each cloud when its sweep ends (end, a driver; default) or at its "
                        "header stamp, the sweep start (stamp: converters, rewritten bags)")
    p.add_argument("--no-point-time", action="store_true",
                   help="clouds without the per-point time field (a lidar that has none)")
    p.add_argument("--no-ring", action="store_true", help="clouds without the ring field")
    p.add_argument("--force", action="store_true", help="replace an existing bag folder")
    p.add_argument("--quiet", action="store_true", help="no progress output")
    return p


_OPTION_FIELDS = ("duration", "world", "route", "seed", "speed", "max_turn_rate_deg", "imu_rate",
                  "lidar_topic", "imu_topic", "gps_topic", "lidar_frame", "extrinsics",
                  "imu_offset", "gps_datum", "start_time", "heading_offset_deg", "cloud_log_time",
                  # real-rig sensor errors and motion
                  "imu_model", "imu_error_scale", "imu_time_offset", "imu_mounting_error_deg",
                  "vibration_acc",
                  "vibration_gyr_deg", "yaw_sweep_deg", "yaw_sweep_rate_deg", "gait_hz",
                  "gait_bounce", "stops", "gps_multipath", "gps_multipath_m")


def main(argv: Sequence[str] | None = None) -> int:
    """Console entry point; returns the exit code (0 ok, 2 bad input, 1 failure)."""
    try:
        args = build_parser().parse_args(argv)
    except _UsageError as exc:
        print(f"{PROG}: error: {exc} (see --help)", file=sys.stderr)
        return 2
    overrides = {k: getattr(args, k) for k in _OPTION_FIELDS if getattr(args, k) is not None}
    if args.no_gps:
        overrides["gps"] = False
    if args.no_point_time:
        overrides["point_time"] = False
    if args.no_ring:
        overrides["point_ring"] = False
    # the package import (open3d, rosbags) takes a second: only after the arguments parsed
    from ..sim.generate import generate

    try:
        cfg = sim_config(args.preset, **overrides)
        t0 = time.perf_counter()
        last = [0.0]

        def progress(done: int, total: int) -> None:
            now = time.perf_counter()
            if not args.quiet and (now - last[0] > 2.0 or done == total):
                last[0] = now
                tty = sys.stderr.isatty()
                print(f"{chr(13) if tty else ''}{PROG}: scan {done}/{total} "
                      f"({100 * done // total} %), {now - t0:.0f} s",
                      end="\n" if done == total or not tty else "", file=sys.stderr, flush=True)

        info = generate(cfg, args.output, force=args.force, progress=progress)
    except SimError as exc:
        print(f"{PROG}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"{PROG}: interrupted, nothing written", file=sys.stderr)
        return 130
    except OSError as exc:
        print(f"{PROG}: error: cannot write {args.output}: {exc.strerror or exc}", file=sys.stderr)
        return 1
    m = info.metadata
    if not args.quiet:
        print(f"{PROG}: wrote {info.path} ({m['preset']}, seed {m['seed']}): {m['counts']['scans']} "
              f"scans, {m['counts']['imu']} IMU, {m['counts']['gps']} GPS, {m['path_length_m']} m in "
              f"{m['duration_s']} s, {m['generation_seconds']} s to generate", file=sys.stderr)
        print(f"{PROG}: run it with the parameters in {info.path / 'sim_params.yaml'}",
              file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
