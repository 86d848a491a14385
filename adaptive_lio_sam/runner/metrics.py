"""metrics.json of a run folder: the thesis' evaluation factors (section 4.1) as a summary and as
time series, computed from what the nodes saved and what slam_run monitored."""
from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from ..config import Params
from ..core.metrics import MetricsError, Trajectory, gps_error, trajectory_errors
from ..report.format import fmt
from ..runfolder import METRICS, SUMMARY_KEYS, Observations, RunFolder, RunFolderError

__all__ = ["build_metrics", "print_summary", "write_run_results", "SUMMARY_KEYS"]


def _percentile(values: list[float], q: float) -> float | None:
    return float(np.percentile(values, q)) if values else None


def _ground_truth_metrics(traj: Trajectory | None, gt_path: Path | None) -> dict[str, Any]:
    out: dict[str, Any] = {"ground_truth": str(gt_path) if gt_path else None, "ate_rmse_m": None,
                           "rpe": None}
    if traj is None or gt_path is None:
        return out
    try:
        from ..core.metrics import read_tum

        res = trajectory_errors(read_tum(gt_path), traj)
    except MetricsError as exc:
        out["ground_truth_error"] = str(exc)
        return out
    out.update(res.summary())
    out["ate_series"] = [[float(t), float(e)] for t, e in zip(res.ate.stamps, res.ate.errors, strict=True)]
    return out


def _gps_metrics(traj: Trajectory | None, folder: RunFolder) -> dict[str, Any]:
    stamps, enu = folder.read_gps_enu()
    out: dict[str, Any] = {"gps_fixes": int(stamps.size), "gps_error_m": None}
    if traj is None or stamps.size < 3:
        return out
    try:
        res = gps_error(traj, stamps, enu, align_method="se3")
    except MetricsError as exc:
        out["gps_error_reason"] = str(exc)
        return out
    out["gps_error_m"] = {"rmse": res.stats.rmse, "final": float(res.errors[-1]),
                          "mean": res.stats.mean, "max": res.stats.max, "alignment": "se3"}
    out["gps_error_series"] = [[float(t), float(e)] for t, e in zip(res.stamps, res.errors, strict=True)]
    return out


def _scan_accounting(obs: Observations, player: dict) -> dict[str, Any]:
    published = player.get("scans_published") if player else None
    outcomes = {"processed": 0, "skipped": 0, "dropped": 0}
    reasons: dict[str, int] = {}
    for node, outcome, reason in obs.terminal.values():
        key = outcome if outcome in outcomes else "dropped"
        outcomes[key] += 1
        if key == "dropped":
            label = f"{node}: {reason}" if reason else node
            reasons[label] = reasons.get(label, 0) + 1
    for label, count in obs.duplicates.items():   # copies of scans: received, then dropped
        outcomes["dropped"] += count
        reasons[label] = reasons.get(label, 0) + count
    accounted = sum(outcomes.values())
    received = published if published is not None else accounted
    lost = max(0, received - accounted)
    if lost:
        reasons["no status (lost before the pipeline reported it)"] = lost
    return {"scans_received": received, "scans_processed": outcomes["processed"],
            "scans_skipped": outcomes["skipped"], "scans_dropped": outcomes["dropped"] + lost,
            "drop_reasons": reasons}


def _resources(obs: Observations) -> dict[str, Any]:
    per_node = {}
    for name, samples in obs.resources.items():
        if not samples:
            continue
        cpu = [s[1] for s in samples]
        rss = [s[2] for s in samples]
        per_node[name] = {"cpu_max_percent": max(cpu), "cpu_mean_percent": float(np.mean(cpu)),
                          "rss_max_mb": max(rss), "cpu_seconds": obs.cpu_seconds.get(name)}
    return per_node


def build_metrics(folder: RunFolder, *, params: Params, obs: Observations,
                  ground_truth: Path | None, wall_seconds: float, lossless: bool,
                  interrupted: bool, run: dict[str, Any]) -> dict[str, Any]:
    """metrics.json of a run folder (sections :data:`~adaptive_lio_sam.runfolder.METRICS_SECTIONS`)
    from what the nodes saved in it and what the runner observed; ``run`` is how it ended
    (:data:`~adaptive_lio_sam.runfolder.RUN_KEYS`)."""
    try:
        player = folder.read_player_summary()
        cycles = folder.read_cycles()
        mapping_summary = folder.read_mapping_summary()
    except RunFolderError as exc:
        print(f"slam_run: {exc}", flush=True)
        player, cycles, mapping_summary = {}, [], {}
    walls = [c["wall_ms"] for c in cycles]
    cpus = [c["cpu_ms"] for c in cycles]
    traj = folder.read_trajectory()
    res = _resources(obs)
    mapping = res.get("map_optimization", {})
    bag_seconds = player.get("bag_duration_s")
    play_wall = player.get("wall_duration_s")
    summary: dict[str, Any] = {
        "policy": params.interval_policy.type,
        **_scan_accounting(obs, player),
        "mapping_cycles": len(cycles),
        "mapping_time_total_s": float(np.sum(walls) / 1e3) if walls else 0.0,
        "mapping_cpu_total_s": float(np.sum(cpus) / 1e3) if cpus else 0.0,
        "mapping_cycle_ms_median": _percentile(walls, 50),
        "mapping_cycle_ms_p95": _percentile(walls, 95),
        "mapping_cycle_cpu_ms_median": _percentile(cpus, 50),
        # the process the interval policy controls (the thesis' MaxCPU / Mem figures)
        "cpu_max_percent": mapping.get("cpu_max_percent"),
        "rss_max_mb": mapping.get("rss_max_mb"),
        "cpu_max_percent_all_nodes": _max_total(obs),
        "rss_total_max_mb": _max_total(obs, index=2),
        "keyframes": sum(1 for c in cycles if c.get("keyframe", -1) >= 0),
        "degenerate_cycles": sum(c.get("degenerate", 0) for c in cycles),
        "loop_factors": sum(c.get("loop_factors", 0) for c in cycles),
        "gps_factors": sum(c.get("gps_factor", 0) for c in cycles),
        "lossless": lossless,
        "interrupted": interrupted,
        "wall_time_s": wall_seconds,
        "bag_duration_s": bag_seconds,
        "real_time_factor": (bag_seconds / play_wall) if bag_seconds and play_wall else None,
    }
    summary.update(_gps_metrics(traj, folder))
    gt = _ground_truth_metrics(traj, ground_truth)
    series_ate = gt.pop("ate_series", None)
    summary.update(gt)
    series_gps = summary.pop("gps_error_series", None)
    node_summaries = folder.read_node_summaries()
    summary["imu_failure_resets"] = node_summaries.get("imu_preintegration", {}).get("failure_resets")
    # core/divergence.py: did the track get lost, when, on what evidence (None: not recorded)
    try:
        summary["divergence"] = folder.read_mapping_summary().get("divergence")
    except RunFolderError:   # map optimization wrote no summary (it died)
        summary["divergence"] = None
    return {
        "summary": summary,
        "run": run,
        "per_node": res,
        "exit_codes": run.get("exit_codes", {}),
        "player": player,
        "mapping": mapping_summary,
        "nodes": node_summaries,
        "series": {
            "resources": dict(obs.resources),
            "cycles": [{k: c.get(k) for k in ("stamp", "wall_ms", "cpu_ms", "interval", "trPCov",
                                               "trOCov", "keyframe", "degenerate")} for c in cycles],
            "policy": obs.policy,
            "gps_error": series_gps,
            "ate": series_ate,
        },
    }


def write_run_results(folder: RunFolder, *, params: Params, obs: Observations,
                      ground_truth: Path | None, wall_seconds: float, lossless: bool,
                      interrupted: bool, run: dict[str, Any], quiet: bool = False) -> dict[str, Any]:
    """Finish a run folder from the results of a run (node graph or offline): fill in what a
    fault left missing, write scan_outcomes.csv and metrics.json, print the summary."""
    filled = folder.fill_missing(obs)
    folder.write_scan_outcomes(obs.terminal)
    run = {**run, "filled_in": filled, "missing": [n for n in folder.missing() if n != METRICS]}
    metrics = build_metrics(folder, params=params, obs=obs, ground_truth=ground_truth,
                            wall_seconds=wall_seconds, lossless=lossless, interrupted=interrupted,
                            run=run)
    folder.write_metrics(metrics)
    if not quiet:
        print_summary(metrics, folder.path)
    return metrics


def _max_total(obs: Observations, index: int = 1) -> float | None:
    """Max over time of the sum across node processes (samples aligned by their index)."""
    lists = [v for k, v in obs.resources.items() if k != "bag_player" and v]
    if not lists:
        return None
    n = min(len(v) for v in lists)
    if n == 0:
        return None
    return float(max(sum(v[i][index] for v in lists) for i in range(n)))


def _ground_truth_text(s: dict) -> str:
    text = f"ATE RMSE {fmt(s.get('ate_rmse_m'), '.3f', ' m')}"
    if s.get("ate_rmse_m") is None:
        return text
    text += (f" ({fmt(s.get('ate_percent_of_path'), '.2f', ' %')} of "
             f"{fmt(s.get('path_length_m'), '.0f', ' m')}), end-to-end "
             f"{fmt(s.get('end_to_end_error_m'), '.3f', ' m')}")
    rpe = s.get("rpe")
    if rpe:
        text += (f"; RPE over {rpe['lengths_m'][0]:g}-{rpe['lengths_m'][-1]:g} m "
                 f"{fmt(rpe['translation_percent'], '.2f', ' %')}, "
                 f"{fmt(rpe['rotation_deg_per_m'], '.4f', ' deg/m')}")
    return text


def print_summary(metrics: dict, run_dir: Path) -> None:
    s = metrics["summary"]
    gps = s.get("gps_error_m") or {}
    lines = [
        f"run folder: {run_dir}",
        f"policy {s['policy']}: scans {s['scans_received']} received, {s['scans_processed']} "
        f"processed, {s['scans_skipped']} skipped by the gate, {s['scans_dropped']} dropped",
        f"mapping cycles {s['mapping_cycles']}: median {fmt(s['mapping_cycle_ms_median'], '.1f')} ms, "
        f"p95 {fmt(s['mapping_cycle_ms_p95'], '.1f')} ms, total {fmt(s['mapping_time_total_s'], '.1f')} s",
        f"map_optimization: max CPU {fmt(s['cpu_max_percent'], '.0f')} %, max RSS "
        f"{fmt(s['rss_max_mb'], '.0f')} MB; keyframes {s['keyframes']}, loop factors "
        f"{s['loop_factors']}, GPS factors {s['gps_factors']}, degenerate cycles {s['degenerate_cycles']}",
        f"error vs ground truth: {_ground_truth_text(s)}",
        f"error vs GPS ({s.get('gps_fixes', 0)} fixes, SE3-aligned): RMSE "
        f"{fmt(gps.get('rmse'), '.2f', ' m')}, "
        f"final {fmt(gps.get('final'), '.2f', ' m')}",
    ]
    div = s.get("divergence") or {}
    if div.get("track_lost"):
        lines.append(f"TRACK LOST at {div['lost_at']:.3f} ({div['lost_after_s']:.1f} s into the run): "
                     f"{div['evidence']}")
    weak = [e for e in div.get("events") or [] if e.get("rule") == "weak_geometry"]
    if weak:
        lines.append(f"weak geometry: {len(weak)} stretch(es), the first {weak[0]['evidence']}")
    if s.get("real_time_factor"):
        lines.append(f"replay: {fmt(s['real_time_factor'], '.2f')}x real time "
                     f"({'lossless' if s['lossless'] else 'real-time mode'})")
    if s["scans_dropped"]:
        lines.append("drop reasons: " + "; ".join(f"{k}: {v}" for k, v in s["drop_reasons"].items()))
    run = metrics.get("run") or {}
    if run.get("status", "finished") != "finished" or run.get("signal"):
        lines.append(f"run {run.get('status')}" + (f" ({run['signal']})" if run.get("signal") else "")
                     + (f": {run['message']}" if run.get("message") else ""))
    if run.get("filled_in"):
        lines.append("written by slam_run, not by the nodes: " + ", ".join(run["filled_in"])
                     + " (a trajectory of the mapping poses it observed, before any later loop or"
                     " GPS correction; maps without points)")
    print("\n".join(lines), flush=True)
