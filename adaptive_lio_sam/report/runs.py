"""Run records of an evaluation: reading run folders, failure detection, the evaluation's
context (bag, machine, which runs form the sweep and the comparison)."""
from __future__ import annotations

import math
import os
import platform
from collections.abc import Sequence
from dataclasses import dataclass, field
from importlib import metadata
from pathlib import Path
from typing import Any

import numpy as np

from ..config import ConfigError, read_param_yaml
from ..core.metrics import MetricsError, Trajectory, path_length, read_tum
from ..runfolder import RUN_STATUS, RunFolder, RunFolderError
from ..runfolder import read_json as read_run_json
from ..runner.nodes import CLEAN_EXITS, PIPELINE_NODES

__all__ = ["ReportError", "FailureBounds", "RunRecord", "run_label", "load_run", "load_runs",
           "diagnose", "bag_end_stamp", "machine_info", "read_json", "load_context",
           "choose_groups", "reference_path_length", "ground_truth", "jsonable",
           "imu_resets", "lost_cycles", "CONTEXT_FILE", "RUN_STATUS_FILE", "PIPELINE_NODES",
           "LOCATION_PARAMS", "POLICY_MAX_KEYS"]

CONTEXT_FILE = "evaluation.json"
RUN_STATUS_FILE = RUN_STATUS
_LOST_REGISTRATIONS = ("too_few_correspondences", "too_few_features")
POLICY_MAX_KEYS = ("interval_policy.threshold.long_interval", "interval_policy.adaptive.max_interval")
_POLICY_ORDER = {"static": 0, "threshold": 1, "adaptive": 2, "budget": 3}
# the parameters that only say where a run folder is
LOCATION_PARAMS = ("savePCD", "savePCDDirectory")


class ReportError(ValueError):
    """A run folder or report folder cannot be read; the message names it and what to do."""




# --------------------------------------------------------------------------------------------
# Failure detection
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class FailureBounds:
    """When a run counts as diverged ("fail"), with why each bound is where it is.

    - Error vs ground truth above ``max(ate_floor_m, ate_path_fraction * path)``: LIO-SAM-class
      odometry drifts well under 1 % of the path, so 2 % is several times a healthy run's
      error; the 1 m floor keeps short bags (a few metres of path) from failing on centimetres.
    - Error vs GPS above ``max(gps_floor_m, gps_path_fraction * path)``: a healthy run's
      error vs GPS is dominated by the fixes' own noise (metres for consumer receivers), so
      below 5 m divergence cannot be told from GPS noise.
    - More than ``max_imu_resets`` IMU-preintegration failure resets: a healthy run has none;
      one or two can follow a single bad scan match, more means the odometry keeps diverging.
    - More than ``max_lost_fraction`` of the mapping cycles, and at least ``min_lost_cycles``,
      without a usable scan match (too few features or correspondences): the map then follows
      the IMU alone for long stretches. Degenerate cycles are not counted: as in
      ``core.divergence`` they are weak geometry (a corridor, an open field), where the track
      holds across the weak direction; and one failed match of a short run's three cycles is
      no divergence. The fraction is also used for scans dropped by the pipeline.
    - No pose for more than ``max_pose_gap_s`` (between cycles or before the bag's end): the
      pipeline stopped producing poses. 10 s is five times the longest thesis interval (2 s).
    """

    ate_floor_m: float = 1.0
    ate_path_fraction: float = 0.02
    gps_floor_m: float = 5.0
    gps_path_fraction: float = 0.02
    max_imu_resets: int = 2
    max_lost_fraction: float = 0.2
    min_lost_cycles: int = 3
    max_pose_gap_s: float = 10.0

    def ate_bound(self, path_m: float | None) -> float:
        return max(self.ate_floor_m, self.ate_path_fraction * (path_m or 0.0))

    def gps_bound(self, path_m: float | None) -> float:
        return max(self.gps_floor_m, self.gps_path_fraction * (path_m or 0.0))

    def describe(self) -> list[str]:
        """The bounds as sentences for the report."""
        return [
            f"error vs ground truth (ATE RMSE) > max({self.ate_floor_m:g} m, "
            f"{100 * self.ate_path_fraction:g} % of the path)",
            f"error vs GPS (RMSE) > max({self.gps_floor_m:g} m, {100 * self.gps_path_fraction:g} % "
            "of the path)",
            f"more than {self.max_imu_resets} IMU-preintegration failure resets (a reset storm)",
            f"more than {100 * self.max_lost_fraction:g} % of the mapping cycles without a usable "
            "scan match (too few features / correspondences, degenerate), or of the scans dropped",
            f"no pose for more than {self.max_pose_gap_s:g} s (the pipeline stopped producing poses)",
            "a pipeline node or the bag player exited with an error (exit code), or the pipeline "
            "did not start",
        ]


# --------------------------------------------------------------------------------------------
# Run folders
# --------------------------------------------------------------------------------------------
@dataclass
class RunRecord:
    """What one run folder holds."""

    label: str
    path: Path
    metrics: dict[str, Any]
    params: dict[str, Any]                  # flat (dotted) effective parameters
    status: dict[str, Any]                  # run_status.json of slam_evaluate ({} without it)
    cycles: list[dict[str, Any]] = field(repr=False, default_factory=list)

    @property
    def summary(self) -> dict[str, Any]:
        return self.metrics.get("summary", {})

    @property
    def series(self) -> dict[str, Any]:
        return self.metrics.get("series", {}) or {}

    @property
    def policy(self) -> str:
        return str(self.params.get("interval_policy.type") or self.summary.get("policy") or "?")

    @property
    def interval(self) -> float | None:
        """The fixed interval of a static run, s."""
        if self.policy != "static":
            return None
        value = self.params.get("mappingProcessInterval")
        return float(value) if value is not None else None

    @property
    def realtime(self) -> bool:
        if "lossless" in self.summary:
            return not self.summary["lossless"]
        return self.status.get("mode") == "realtime"

    @property
    def display(self) -> str:
        """``static 0.1 s``, ``adaptive``..."""
        return f"static {self.interval:g} s" if self.interval is not None else self.label

    def trajectory(self) -> Trajectory | None:
        return RunFolder(self.path).read_trajectory()


def run_label(policy: str, interval: float | None = None) -> str:
    """Folder name of a configuration: ``static_0.1s``, ``static_2s``, ``adaptive``."""
    return f"static_{interval:g}s" if policy == "static" and interval is not None else policy


def read_json(path: Path) -> dict[str, Any]:
    """:func:`adaptive_lio_sam.runfolder.read_json`, failing as a :class:`ReportError`."""
    return read_run_json(path, ReportError)


def load_run(path: str | Path, label: str | None = None) -> RunRecord:
    """Read one run folder (what is missing stays empty: a crashed run still loads)."""
    folder = RunFolder(path)
    if not folder.exists():
        raise ReportError(f"run folder {folder.path} does not exist")
    try:
        metrics = folder.read_metrics()
        status = folder.read_status()
        cycles = folder.read_cycles()
    except RunFolderError as exc:
        raise ReportError(str(exc)) from None
    params: dict[str, Any] = {}
    if folder.params.exists():
        try:
            params = read_param_yaml(folder.params)
        except ConfigError as exc:
            raise ReportError(str(exc)) from None
    return RunRecord(label or folder.path.name, folder.path, metrics, params, status, cycles)


def load_runs(out_dir: str | Path, labels: Sequence[str] | None = None) -> list[RunRecord]:
    """The runs of ``<out_dir>/runs/`` (``labels`` in that order, else every folder)."""
    runs_dir = Path(out_dir) / "runs"
    if labels is None:
        if not runs_dir.is_dir():
            raise ReportError(f"{out_dir} has no runs/ folder: run slam_evaluate with --out {out_dir}")
        labels = sorted(p.name for p in runs_dir.iterdir() if p.is_dir())
    return [load_run(runs_dir / label, label) for label in labels if (runs_dir / label).is_dir()]


def imu_resets(run: RunRecord) -> int | None:
    value = run.summary.get("imu_failure_resets")
    if value is None:
        value = (run.metrics.get("nodes") or {}).get("imu_preintegration", {}).get("failure_resets")
    if value is None:
        value = read_json(RunFolder(run.path).node_summary("imu_preintegration")).get("failure_resets")
    return int(value) if value is not None else None


def lost_cycles(run: RunRecord) -> tuple[int, dict[str, int]]:
    counts = {"degenerate": 0, **{k: 0 for k in _LOST_REGISTRATIONS}}
    lost = 0
    for c in run.cycles:
        reg = c.get("registration")
        bad = False
        if reg in _LOST_REGISTRATIONS:
            counts[reg] += 1
            bad = True
        if c.get("degenerate"):
            counts["degenerate"] += 1   # reported beside, not lost (see FailureBounds)
        lost += bad
    return lost, counts


def _pose_gap(run: RunRecord, bag_end_s: float | None) -> tuple[float, float] | None:
    """Largest time without a pose (s) and where it starts, including the end of the bag."""
    stamps = np.asarray([c["stamp"] for c in run.cycles if c.get("stamp") is not None], float)
    if stamps.size == 0:
        traj = run.trajectory()
        if traj is None:
            return None
        stamps = traj.stamps
    stamps = np.sort(stamps)
    ends = stamps
    if bag_end_s is not None and bag_end_s > stamps[-1]:
        ends = np.append(stamps, bag_end_s)
    if ends.size < 2:
        return None
    gaps = np.diff(ends)
    i = int(np.argmax(gaps))
    return float(gaps[i]), float(ends[i] - stamps[0])


def bag_end_stamp(run: RunRecord, context: dict[str, Any]) -> float | None:
    """The bag's last stamp on the run's clock (s), for the "stopped producing poses" check:
    the recorded bag end when its start agrees with the run's first cycle (log time and header
    stamps on one clock), else the first cycle plus the replayed window."""
    bag = context.get("bag") or {}
    first = run.cycles[0]["stamp"] if run.cycles else None
    if bag.get("end_s") is not None and (first is None or bag.get("start_s") is None
                                         or abs(first - bag["start_s"]) < 60.0):
        return float(bag["end_s"])
    window = (run.metrics.get("player") or {}).get("window_s")
    if window and first is not None:
        return float(first) + float(window[1]) - float(window[0])
    return None


def diagnose(run: RunRecord, bounds: FailureBounds | None = None, *,
             path_m: float | None = None, bag_end_s: float | None = None) -> tuple[str, list[str]]:
    """``(status, reasons)``: status ``ok``, ``fail`` (diverged or crashed, reasons say how
    each was detected) or ``incomplete`` (interrupted). ``path_m`` is the path length the
    error bounds scale with (the ground truth's; default the run's own)."""
    bounds = bounds or FailureBounds()
    reasons: list[str] = []
    s = run.summary
    if not run.metrics:
        code = run.status.get("exit_code")
        err = (run.status.get("error") or "").strip().splitlines()
        detail = f": {err[-1]}" if err else ""
        return "fail", [f"the pipeline wrote no metrics (slam_run exit code {code}){detail}; "
                        f"see {run.path / 'logs'}"]
    for node, code in (run.metrics.get("exit_codes") or {}).items():
        if code is None or code in CLEAN_EXITS:
            continue
        if node == "bag_player":
            reasons.append(f"the bag player exited with code {code} (see player_summary.json)")
        elif code in (-9, -15) and node != "map_optimization":
            continue  # killed after not stopping in time: its results were already out
        else:
            reasons.append(f"{node} crashed (exit code {code}; see logs/{node}.log)")
    traj = run.trajectory()
    if traj is None:
        reasons.append("no poses: the pipeline produced no trajectory")
    if path_m is None:
        path_m = s.get("path_length_m") or (path_length(traj) if traj is not None else None)
    ate_m = s.get("ate_rmse_m")
    if ate_m is not None and ate_m > bounds.ate_bound(path_m):
        reasons.append(f"ATE RMSE {ate_m:.2f} m > {bounds.ate_bound(path_m):.2f} m "
                       f"(max({bounds.ate_floor_m:g} m, {100 * bounds.ate_path_fraction:g} % of "
                       f"{path_m or 0:.0f} m))")
    gps_m = (s.get("gps_error_m") or {}).get("rmse")
    # GPS judges the track only without ground truth: fixes with multipath (jumps of metres
    # the reported covariance does not show) put the RMSE of a good track over the bound
    if ate_m is None and gps_m is not None and gps_m > bounds.gps_bound(path_m):
        reasons.append(f"GPS error RMSE {gps_m:.2f} m > {bounds.gps_bound(path_m):.2f} m "
                       f"(max({bounds.gps_floor_m:g} m, {100 * bounds.gps_path_fraction:g} % of "
                       f"{path_m or 0:.0f} m))")
    resets = imu_resets(run)
    if resets is not None and resets > bounds.max_imu_resets:
        reasons.append(f"reset storm: {resets} IMU-preintegration failure resets "
                       f"(> {bounds.max_imu_resets})")
    n_cycles = len(run.cycles)
    lost, counts = lost_cycles(run)
    if n_cycles and lost > bounds.max_lost_fraction * n_cycles and lost >= bounds.min_lost_cycles:
        detail = ", ".join(f"{v} {k.replace('_', ' ')}" for k, v in counts.items() if v)
        reasons.append(f"lost track: {lost} of {n_cycles} cycles ({100 * lost / n_cycles:.0f} %) "
                       f"without a usable scan match ({detail})")
    received, dropped = s.get("scans_received") or 0, s.get("scans_dropped") or 0
    if received and dropped > bounds.max_lost_fraction * received:
        why = "; ".join(f"{k}: {v}" for k, v in (s.get("drop_reasons") or {}).items())
        reasons.append(f"{dropped} of {received} scans dropped ({100 * dropped / received:.0f} %"
                       + (f"; {why}" if why else "") + ")")
    gap = _pose_gap(run, bag_end_s if bag_end_s is not None else bag_end_stamp(run, {}))
    if gap is not None and gap[0] > bounds.max_pose_gap_s:
        reasons.append(f"stopped producing poses: none for {gap[0]:.1f} s from "
                       f"{gap[1]:.1f} s after the first")
    if reasons:
        return "fail", reasons
    if s.get("interrupted"):
        return "incomplete", ["interrupted (Ctrl-C) before the bag's end"]
    return "ok", []


# --------------------------------------------------------------------------------------------
# Machine and context
# --------------------------------------------------------------------------------------------
def machine_info() -> dict[str, Any]:
    """CPU model, cores, memory, OS and the versions of the libraries that set the speed."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    memory_gb = None
    try:
        import psutil

        memory_gb = psutil.virtual_memory().total / 1e9
    except Exception:
        pass
    versions = {"python": platform.python_version()}
    for dist in ("numpy", "gtsam", "scipy", "open3d", "pykdtree", "rosbags", "ros-jazzy-rclpy"):
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    return {"cpu": cpu, "cores": os.cpu_count(), "memory_gb": memory_gb,
            "os": platform.platform(), "versions": versions}


def load_context(out_dir: Path) -> dict[str, Any]:
    return read_json(out_dir / CONTEXT_FILE)


def choose_groups(runs: Sequence[RunRecord], context: dict[str, Any]
                   ) -> tuple[list[RunRecord], list[RunRecord], RunRecord | None]:
    by_label = {r.label: r for r in runs}
    if context.get("sweep") is not None or context.get("policies") is not None:
        sweep = [by_label[k] for k in context.get("sweep") or [] if k in by_label]
        comparison = [by_label[k] for k in context.get("policies") or [] if k in by_label]
    else:
        sweep = [r for r in runs if r.interval is not None]
        comparison = [r for r in runs if r.interval is None] + \
            [r for r in sweep if r.interval in (min((s.interval for s in sweep), default=None),
                                                 2.0)]
        comparison.sort(key=lambda r: (_POLICY_ORDER.get(r.policy, 9), r.interval or 0))
    sweep.sort(key=lambda r: r.interval or 0)
    baseline = by_label.get(context.get("baseline") or "")
    if baseline is None:
        statics = [r for r in comparison or runs if r.interval is not None]
        baseline = min(statics, key=lambda r: r.interval) if statics else None
    return sweep, comparison, baseline


def reference_path_length(runs: Sequence[RunRecord], baseline: RunRecord | None) -> tuple[float | None, str]:
    for r in runs:
        if r.summary.get("path_length_m"):
            return float(r.summary["path_length_m"]), "ground truth"
    for r in ([baseline] if baseline else []) + list(runs):
        traj = r.trajectory()
        if traj is not None:
            return path_length(traj), f"estimated, {r.label}"
    return None, ""


def ground_truth(runs: Sequence[RunRecord], context: dict[str, Any]) -> Trajectory | None:
    candidates = [context.get("ground_truth")] + [r.summary.get("ground_truth") for r in runs]
    for c in candidates:
        if c and Path(c).is_file():
            try:
                return read_tum(c)
            except (MetricsError, OSError):
                continue
    return None


def jsonable(value: Any) -> Any:
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, Path):
        return str(value)
    return value
