"""What a run leaves in its run folder besides metrics.json: map optimization's results (the
node at shutdown and the offline pipeline at its end write them with the same function), and
``slam_run BAG --offline``, the offline pipeline (:mod:`adaptive_lio_sam.pipeline`) into the
node graph's run folder.
"""
from __future__ import annotations

import json
import math
import resource
import signal
import sys
import time
from collections import Counter
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .config import Params, write_params_yaml
from .runfolder import (
    GPS_ENU,
    KEYFRAMES,
    MAP_CORNER,
    MAP_GLOBAL,
    MAP_SURF,
    MAPPING_SUMMARY,
    Observations,
    RunFolder,
)

if TYPE_CHECKING:
    from .core.map_optimization import CycleResult, MapOptimizer
    from .pipeline import OfflinePipeline
    from .tools.run import RunConfig

__all__ = ["mapping_cycle_row", "save_mapping_results", "write_offline_run"]


def mapping_cycle_row(stamp: float, res: CycleResult, wall_ms: float, cpu_s: float,
                      loop_ms: float, interval: float) -> dict[str, Any]:
    """One line of ``mapping_cycles.jsonl`` (the node and the offline pipeline write the same)."""
    row = {
        "stamp": stamp, "wall_ms": round(wall_ms, 3), "cpu_ms": round(cpu_s * 1e3, 3),
        "loop_ms": round(loop_ms, 3), "interval": interval,
        "registration": res.registration_status, "degenerate": int(res.degenerate),
        "guess": res.guess_source,
        "keyframe": -1 if res.keyframe_index is None else res.keyframe_index,
        "n_corner": res.n_corner, "n_surf": res.n_surf, "iterations": res.iterations,
        "gps_factor": int(res.gps_factor is not None), "loop_factors": res.loop_factors,
        "x": float(res.pose[0, 3]), "y": float(res.pose[1, 3]), "z": float(res.pose[2, 3]),
        "innovation_m": round(res.innovation_translation, 5),
        "innovation_rad": round(res.innovation_rotation, 6),
        "fitness_m": None if math.isnan(res.fitness) else round(res.fitness, 5),
        "correspondences": res.correspondences,
        "min_eigenvalue": None if math.isnan(res.min_eigenvalue) else round(res.min_eigenvalue, 3),
        "map_keyframes": res.local_map_keyframes, "map_corner": res.local_map_points[0],
        "map_surf": res.local_map_points[1],
    }
    if res.covariance_ros is not None:
        from .core.interval_policy import pose_covariance_traces

        row["trPCov"], row["trOCov"] = pose_covariance_traces(res.covariance_ros)
    row.update({f"t_{k}_ms": round(v, 3) for k, v in res.timings_ms.items()})
    return row


def save_mapping_results(folder: RunFolder, mapper: MapOptimizer, *, params: Params,
                         cycles: Sequence[dict[str, Any]], resolution: float,
                         summary: dict[str, Any]) -> list[Path]:
    """What map optimization saves in a run folder (the node at shutdown, the offline pipeline
    at the end): both trajectories, the maps at ``resolution``, the GPS track, the cycle log,
    ``mapping_summary.json`` (the mapper's counters plus ``summary``) and the parameters."""
    folder.path.mkdir(parents=True, exist_ok=True)
    corner, surf = mapper.global_map(resolution, resolution)
    gps = mapper.gps
    written = [folder.write_trajectory(*mapper.scan_trajectory()),
               folder.write_trajectory(*mapper.keyframe_trajectory(), name=KEYFRAMES),
               folder.write_map(corner, MAP_CORNER), folder.write_map(surf, MAP_SURF),
               folder.write_map(np.concatenate([corner, surf]), MAP_GLOBAL)]
    gps_path = folder / GPS_ENU
    with gps_path.open("w") as f:
        f.write("# t east north up var_east var_north var_up (datum: first fix)\n")
        for m in (gps.history if gps is not None else []):
            f.write(f"{m.t:.9f} {m.enu[0]:.4f} {m.enu[1]:.4f} {m.enu[2]:.4f} "
                    f"{m.variances[0]:.4f} {m.variances[1]:.4f} {m.variances[2]:.4f}\n")
    written += [gps_path, folder.write_cycles(cycles)]
    counters = {
        "mapping_cycles": mapper.n_cycles, "keyframes": len(mapper.keyframes),
        "degenerate_cycles": mapper.n_degenerate,
        "not_enough_features_cycles": mapper.n_not_enough_features,
        "gps_factors": mapper.graph.n_gps_factors, "loop_factors": mapper.graph.n_loop_factors,
        # core/loop_closure.py: attempts, accepted, rejections by reason, every candidate
        "loop_closure": mapper.loop.summary() if mapper.loop else None,
        "local_maps_prepared": mapper.n_local_maps_prepared,
        "local_maps_built_in_cycle": mapper.n_local_maps_built,
        "gps_datum_lla": gps.enu.datum if gps is not None and gps.enu else None,
        "keyframe_cloud_mb": mapper.keyframes.cloud_bytes() / 1e6,
        "gps_fixes": gps.counts() if gps is not None else None,
        "gps": gps.stats() if gps is not None else None,
        # core/divergence.py: whether, when and on what evidence the track was lost
        "divergence": mapper.divergence.summary(),
    }
    (folder / MAPPING_SUMMARY).write_text(json.dumps({**summary, **counters}, indent=2, default=str))
    write_params_yaml(params, folder.params)
    return written + [folder / MAPPING_SUMMARY, folder.params]


class _Stop(Exception):
    """SIGINT / SIGTERM during an offline run (the signal's name in ``args[0]``)."""


def write_offline_run(cfg: RunConfig, params: Params) -> int:
    """``slam_run BAG --offline``: the offline pipeline over the bag (``cfg.start`` /
    ``cfg.duration`` as the player's window) into the run folder ``cfg.out_dir`` (created and
    empty), with the same files the node graph leaves (the player's summary is the bag reading's;
    ``per_node`` has the one process, ``offline_pipeline``). Ctrl-C / SIGTERM stop it and keep
    what was mapped. Returns the exit code (0, 1 on a bag that cannot be read, 130 stopped)."""
    # here, not at the top: map optimization's node imports this module for its results, and
    # the bag reader (rosbags) costs ~0.1 s of CPU at every node start
    from .bagio import BagError
    from .pipeline import OfflinePipeline, bag_events, lossless_imu_period
    from .tools.run import RunEnd, write_run

    folder = RunFolder(cfg.out_dir)
    folder.logs.mkdir(parents=True, exist_ok=True)
    cfg.lossless = True            # every scan, in the lossless player's order
    params.savePCD = True
    params.savePCDDirectory = str(folder.path.resolve())
    write_params_yaml(params, folder.params)
    end = RunEnd()

    def stop(signum, frame) -> None:
        raise _Stop(signal.Signals(signum).name)

    previous = {sig: signal.signal(sig, stop) for sig in (signal.SIGINT, signal.SIGTERM)}
    pipe = OfflinePipeline(params, imu_period=lossless_imu_period(cfg.bag, params))
    obs = Observations()
    samples: list[tuple[float, float, float]] = []
    wall0, cpu0 = time.monotonic(), time.process_time()
    first_ns = last_ns = None

    def sample() -> None:
        wall, cpu = time.monotonic() - wall0, time.process_time() - cpu0
        rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0
        samples.append((round(wall, 2), round(100.0 * cpu / max(wall, 1e-9), 1), round(rss, 1)))

    try:
        next_sample = 1.0
        for event in bag_events(cfg.bag, params, start=cfg.start, duration=cfg.duration):
            pipe.feed(event)
            first_ns = event.log_time_ns if first_ns is None else first_ns
            last_ns = event.log_time_ns
            if time.monotonic() - wall0 >= next_sample:
                sample()
                next_sample += 1.0
            if event.kind == "cloud" and not cfg.quiet and pipe.counts["scans_in"] % 100 == 0:
                print(f"slam_run --offline: {pipe.counts['scans_in']} scans, "
                      f"{time.monotonic() - wall0:.0f} s", file=sys.stderr, flush=True)
    except _Stop as exc:
        end.status, end.signal = "interrupted", exc.args[0]
        print(f"\nslam_run: {end.signal}: stopping and saving what was mapped", file=sys.stderr)
    except BagError as exc:
        end.status, end.message = "player_failed", str(exc)
        print(f"slam_run: error: {exc}", file=sys.stderr)
    finally:
        for sig in previous:          # saving is not cut short by a second signal
            signal.signal(sig, signal.SIG_IGN)
    try:
        pipe.finish()
        sample()
        wall = time.monotonic() - wall0
        bag_s = (last_ns - first_ns) * 1e-9 if first_ns is not None else 0.0
        save_mapping_results(folder, pipe.mapper, params=params, cycles=pipe.cycles,
                             resolution=params.saveMapResolution,
                             summary={"scans": _scan_counts(pipe), "cycles_unanswered_by_policy": 0})
        _write_json(folder.player_summary, {
            "bag": str(cfg.bag), "mode": "offline", "reader": "adaptive_lio_sam.pipeline (bagio)",
            "window_s": [cfg.start, cfg.duration], "scans_published": pipe.counts["scans_in"],
            "bag_duration_s": bag_s, "wall_duration_s": wall, "interrupted": end.signal is not None,
            "error": end.message or None, "exit_code": 1 if end.status == "player_failed" else 0})
        projection = dict(pipe.projection.counters, skipped_by_gate=pipe.counts["skipped_by_front_end"])
        imu = {"imu_messages": pipe.clock.summary().get("imu_add_imu", {}).get("count", 0),
               **pipe.preintegration.stats}
        for node, values in (("image_projection", projection), ("imu_preintegration", imu),
                             ("feature_extraction", {
                                 "extracted": len(pipe.clock.wall.get("features", [])),
                                 "dropped": sum(o.node == "feature_extraction" for o in pipe.outcomes),
                                 "unpaired": 0})):
            _write_json(folder.node_summary(node), values)
        _write_json(folder / "offline_pipeline_stages.json", pipe.result())
        obs.terminal = {o.stamp_ns: (o.node, o.outcome, o.reason) for o in pipe.outcomes}
        obs.resources = {"offline_pipeline": samples}
        obs.cpu_seconds = {"offline_pipeline": time.process_time() - cpu0}
        obs.policy = pipe.policy_rows
        write_run(folder, cfg, params, obs, wall, end, {"offline_pipeline": 0})
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    if end.signal:
        return 130
    return 0 if end.status == "finished" else 1


def _scan_counts(pipe: OfflinePipeline) -> dict[str, int]:
    c = Counter(o.outcome for o in pipe.outcomes)
    return {"received": pipe.counts["scans_in"], "processed": c["processed"],
            "skipped": c["skipped"], "dropped": c["dropped"]}


def _write_json(path: Path, values: dict[str, Any]) -> None:
    path.write_text(json.dumps(values, indent=2, default=str))
