"""The offline pipeline: every core of the node graph driven from a bag in one process, no DDS.

    from adaptive_lio_sam.pipeline import run_offline
    pipe = run_offline(bag, params)
    stamps, poses = pipe.trajectory()      # every mapped scan, after the graph's corrections
    pipe.outcomes                          # one ScanRecord per scan: processed / skipped / dropped
    pipe.result()["stages"]                # wall and CPU time of every core call, per stage

The cores are wired as the nodes wire them (IMU -> preintegration -> IMU odometry at
``incremental_odometry_rate`` -> image projection -> features -> mapping gate with the
configured interval policy -> mapping cycle -> loop detection at ``loopClosureFrequency`` ->
correction of the preintegration; GPS fixes to the mapper; the gate's horizon to the front end,
which skips the scans the gate will skip when ``image_projection.skip_gated_scans``), and the
messages are fed in the order in which the lossless node graph sees them: the bag in log-time
order, where after scan k only the next ``lead_s`` seconds of bag (the IMU just past its sweep)
are delivered before scan k's mapping cycle, its correction and the policy's answers, exactly as
``bag_player --lossless`` holds the rest back until scan k is acknowledged. Poses that the nodes
pass in messages go through the same quaternion round trip here, so that the two give the same
trajectory (see the README, "Offline pipeline and determinism", for why they may still differ).

Nothing here imports rclpy: the bag is read through :mod:`adaptive_lio_sam.bagio` and its
messages decoded by the readers of :mod:`adaptive_lio_sam.conversions`. ``slam_run --offline``
(:mod:`adaptive_lio_sam.run_results`) writes its results as the node graph's run folder.
"""
from __future__ import annotations

import time
from collections import Counter
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np

from .bagio import BagError, BagReader
from .config import Params
from .conversions import (
    CloudLayoutError,
    imu_to_sample,
    navsatfix_to_fix,
    pointcloud2_to_array,
    stamp_to_ns,
)
from .core.cloud_info import LABEL_EDGE, LABEL_SURFACE, CloudInfo
from .core.features import get_feature_extractor
from .core.geometry import make_pose, quat_to_rot, rot_to_quat
from .core.imu_frame import get_imu_extrinsics, imu_arrays_to_lidar
from .core.imu_preintegration import ImuInputError, OdometryThinning, get_imu_preintegrator
from .core.interval_policy import IntervalPolicyError, make_interval_policy, pose_covariance_traces
from .core.map_optimization import CycleResult, cycle_signals, map_optimizer_from_params
from .core.mapping_gate import GateHorizon, MappingGate, gate_will_skip
from .core.projection import (
    OUTCOME_DESKEWED,
    OUTCOME_DROPPED,
    ScanOutcome,
    get_image_projection_pipeline,
)
from .playback import (
    AwaitAck,
    LosslessSchedule,
    Publish,
    ScanTiming,
    bag_imu_period,
    cloud_sweep_end,
    imu_margin,
)
from .run_results import mapping_cycle_row

__all__ = [
    "BagEvent",
    "ScanRecord",
    "mapping_cycle_row",
    "StageClock",
    "OfflinePipeline",
    "timing_summary",
    "bag_topics",
    "bag_events",
    "stream_bag",
    "lossless_imu_period",
    "run_offline",
    "LOSSLESS_LEAD_S",
]

# bag_player's --lossless-lead default: seconds of bag after a scan delivered before its ack
LOSSLESS_LEAD_S = 0.05
# IMU read past the last scan of a max_scans limit, so that its sweep is covered
_TAIL_S = 0.5


# --------------------------------------------------------------------------------------------
# Timing
# --------------------------------------------------------------------------------------------
def _now() -> tuple[float, float]:
    return time.perf_counter(), time.process_time()


def _since(start: tuple[float, float]) -> tuple[float, float]:
    wall, cpu = _now()
    return wall - start[0], cpu - start[1]


def timing_summary(wall_s: Sequence[float], cpu_s: Sequence[float] | None = None) -> dict[str, Any]:
    """``count`` and wall-time ``median_ms``, ``p95_ms``, ``mean_ms``, ``max_ms`` (plus
    ``cpu_median_ms`` / ``cpu_mean_ms`` from ``cpu_s``) of per-call seconds; only ``count`` 0
    when there are none."""
    wall = np.asarray(wall_s, dtype=float) * 1e3
    if wall.size == 0:
        return {"count": 0}
    out = {"count": int(wall.size), "median_ms": float(np.median(wall)),
           "p95_ms": float(np.percentile(wall, 95)), "mean_ms": float(wall.mean()),
           "max_ms": float(wall.max()), "total_s": float(wall.sum() / 1e3)}
    if cpu_s is not None and len(cpu_s):
        cpu = np.asarray(cpu_s, dtype=float) * 1e3
        out["cpu_median_ms"] = float(np.median(cpu))
        out["cpu_mean_ms"] = float(cpu.mean())
    return out


class StageClock:
    """Wall seconds (``perf_counter``) and CPU seconds (``process_time``: every thread of this
    process, as open3d and pykdtree run helper threads) of each call, per stage name."""

    def __init__(self) -> None:
        self.wall: dict[str, list[float]] = {}
        self.cpu: dict[str, list[float]] = {}

    def add(self, stage: str, wall: float, cpu: float) -> None:
        self.wall.setdefault(stage, []).append(wall)
        self.cpu.setdefault(stage, []).append(cpu)

    def summary(self) -> dict[str, dict[str, Any]]:
        return {stage: timing_summary(self.wall[stage], self.cpu[stage]) for stage in self.wall}


# --------------------------------------------------------------------------------------------
# Reading the bag
# --------------------------------------------------------------------------------------------
class BagEvent(NamedTuple):
    kind: str          # "cloud", "imu" or "gps"
    msg: Any           # the decoded message (rosbags object with the ROS 2 field names)
    log_time_ns: int


def bag_topics(reader: BagReader, params: Params, kinds: Sequence[str]) -> dict[str, str]:
    """bag topic -> kind ("cloud", "imu", "gps"); the cloud and IMU topics must exist (BagError
    lists the bag's topics), GPS is used when the bag has it."""
    out = {}
    wanted = {"cloud": params.pointCloudTopic, "imu": params.imuTopic, "gps": params.gpsTopic}
    for kind in kinds:
        try:
            out[reader.resolve_topic(wanted[kind])] = kind
        except BagError as exc:
            if kind != "gps":
                name = "pointCloudTopic" if kind == "cloud" else "imuTopic"
                raise BagError(f"{exc}; set {name} with -p {name}:=TOPIC") from None
    return out


def bag_events(bag: Path, params: Params, *, kinds: Sequence[str] = ("cloud", "imu", "gps"),
               max_scans: int | None = None, start: float = 0.0,
               duration: float | None = None) -> Iterator[BagEvent]:
    """Messages of the configured topics in log-time order, in the window of
    ``bag_player --start S --duration D`` (s of log time after the bag's first message). With
    ``max_scans``, stops half a second of log time after that many clouds (IMU and GPS only
    in that tail)."""
    with BagReader(bag) as reader:
        kind_of = bag_topics(reader, params, kinds)
        start_ns = reader.info.start_ns + round(start * 1e9)
        stop_ns = None if duration is None else start_ns + round(duration * 1e9)
        n_clouds = 0
        tail_ns: int | None = None
        for raw in reader.messages(list(kind_of), start_ns=start_ns, stop_ns=stop_ns):
            kind = kind_of[raw.topic]
            if tail_ns is not None:
                if raw.log_time_ns > tail_ns:
                    break
                if kind == "cloud":
                    continue
            yield BagEvent(kind, reader.decode(raw), raw.log_time_ns)
            if kind == "cloud":
                n_clouds += 1
                if max_scans is not None and n_clouds >= max_scans:
                    tail_ns = raw.log_time_ns + round(_TAIL_S * 1e9)


def lossless_imu_period(bag: Path, params: Params) -> float | None:
    """The IMU period that ``bag_player --lossless`` sizes its margin by (see
    :func:`~adaptive_lio_sam.playback.imu_margin`), for :class:`OfflinePipeline`."""
    with BagReader(bag) as reader:
        return bag_imu_period(reader.info, bag_topics(reader, params, ("imu",)))


def stream_bag(bag: Path, params: Params, *, kinds: Sequence[str] = ("cloud", "imu", "gps"),
               max_scans: int | None = None) -> Iterator[tuple[str, Any]]:
    """(kind, decoded message) of :func:`bag_events`."""
    for event in bag_events(bag, params, kinds=kinds, max_scans=max_scans):
        yield event.kind, event.msg


# --------------------------------------------------------------------------------------------
# The pipeline
# --------------------------------------------------------------------------------------------
@dataclass
class ScanRecord:
    """What happened to one scan, as the node graph reports it on ``lio_sam/scan_status``:
    ``outcome`` processed / skipped / dropped, ``node`` the stage that finished with it."""

    stamp_ns: int
    outcome: str
    node: str
    reason: str = ""


def _through_message(pose: np.ndarray) -> np.ndarray:
    """The pose as a node receives it from an Odometry message (rotation via a quaternion)."""
    return make_pose(quat_to_rot(rot_to_quat(pose[:3, :3])), np.array(pose[:3, 3], dtype=float))


def _scan_timing(event: BagEvent) -> ScanTiming | None:
    """What the lossless player reads from a scan: its header stamp and sweep end."""
    if event.kind != "cloud":
        return None
    return ScanTiming(stamp_to_ns(event.msg.header.stamp), cloud_sweep_end(event.msg))


def _message_time(stamp_ns: int) -> float:
    """A header stamp as a node reads it (``conversions.stamp_to_sec``)."""
    return stamp_ns // 1_000_000_000 + (stamp_ns % 1_000_000_000) * 1e-9


class OfflinePipeline:
    """The cores wired as the nodes wire them; feed it with :meth:`feed` (bag events in log-time
    order), then call :meth:`finish`. Every core call is timed into :attr:`clock`; stage names:
    ``projection_deskew`` (per scan, the call that produced it plus its queuing), ``features``,
    ``front_end`` (their sum per scan), ``mapping_cycle`` (``MapOptimizer.process``, as the
    node's ``wall_ms``), ``loop_detection``, ``imu_add_imu`` (per IMU message),
    ``imu_correction`` (per mapping cycle), ``projection_imu`` (IMU buffering in image
    projection) and ``per_scan_total`` (everything one scan cost, with the IMU messages since the
    previous scan). :attr:`outcomes` holds one :class:`ScanRecord` per scan, :attr:`cycles` one
    row per mapping cycle (the node's ``mapping_cycles.jsonl`` columns)."""

    def __init__(self, params: Params, *, use_gps: bool = True,
                 lead_s: float = LOSSLESS_LEAD_S, imu_period: float | None = None) -> None:
        self.params = params
        self.use_gps = use_gps
        self.projection = get_image_projection_pipeline(params)
        self.extractor = get_feature_extractor(params)
        self.mapper = map_optimizer_from_params(params)
        self.preintegration = get_imu_preintegrator(params)
        self.extrinsics = get_imu_extrinsics(params)
        self.policy = make_interval_policy(params)
        self.gate = MappingGate(self.policy.initial_interval)
        self.horizon = GateHorizon(self.gate)
        self._announced = (0, 0)                    # the horizon image projection knows
        self._skip_gated = params.image_projection.skip_gated_scans
        self._policy_uses_cost = params.interval_policy.type == "budget"
        self._policy_uses_signals = params.interval_policy.type == "innovation"
        self._last_cycle_stamp: float | None = None
        self._thinning = OdometryThinning(params.imu_preintegration.incremental_odometry_rate)
        self.loop_period = 1.0 / params.loopClosureFrequency
        self.clock = StageClock()
        self.counts: Counter[str] = Counter()
        self.drop_reasons: Counter[str] = Counter()
        self.first_error: str | None = None
        self.outcomes: list[ScanRecord] = []
        self.cycles: list[dict[str, Any]] = []
        self.policy_rejected = 0
        # the interval policy's diagnostics, one row per decision (as slam_run records them)
        self.policy_rows: list[dict[str, Any]] = []
        self._record_decision(self.policy.initial_decision(), 0)
        self._queued: dict[int, tuple[float, float]] = {}
        self._imu_since_scan = [0.0, 0.0]
        self._last_loop: float | None = None
        # feature clouds waiting for the back end, with their front-end cost
        self._back: list[tuple[CloudInfo, tuple[float, float]]] = []
        self._schedule = LosslessSchedule(_scan_timing, margin=imu_margin(lead_s, imu_period))

    # ---------------------------------------------------------------- inputs
    def feed(self, event: BagEvent) -> None:
        """One bag message, in log-time order; it reaches the cores in the lossless player's
        order (:class:`~adaptive_lio_sam.playback.LosslessSchedule`): a scan is held until its
        sweep has ended, and scan k's back end runs before the next scan, or before the first
        message logged after its stamp + sweep end + ``lead_s``."""
        self._steps(self._schedule.add(event))

    def _steps(self, steps: list[Publish | AwaitAck]) -> None:
        for step in steps:
            if isinstance(step, AwaitAck):
                self._acknowledge()
                continue
            event = step.msg
            if event.kind == "imu":
                self.add_imu(event.msg)
            elif event.kind == "gps":
                self.add_gps(event.msg)
            else:
                self.add_cloud(event.msg)

    def add_imu(self, msg: Any) -> None:
        """One sensor_msgs/Imu: image projection's IMU buffer first (the IMU reaches it one
        process before the IMU odometry made from it), then preintegration, whose odometry
        (thinned to ``incremental_odometry_rate``) feeds the deskew and the initial guess."""
        sample = imu_to_sample(msg)
        start = _now()
        accepted = self.projection.add_imu(sample)
        outcomes = self.projection.poll() if accepted else []
        self._front(outcomes, _since(start), "projection_imu")
        acc, gyr, _ = imu_arrays_to_lidar(self.extrinsics, sample.acc[None], sample.gyr[None])
        start = _now()
        try:
            odom = self.preintegration.add_imu(sample.t, acc[0], gyr[0])
        except ImuInputError as exc:
            self._error("imu_rejected", str(exc))
            return
        self._imu_time("imu_add_imu", _since(start))
        if odom is None:
            return
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if not self._thinning.keep(stamp_ns):
            return
        start = _now()
        outcomes = []
        if self.projection.add_odometry(_message_time(stamp_ns),
                                        _through_message(odom.pose)):
            outcomes = self.projection.poll()
        self._front(outcomes, _since(start), "projection_imu")

    def add_cloud(self, msg: Any) -> None:
        """One sensor_msgs/PointCloud2 (skipped at once when the gate has announced it will
        skip it, as image projection does)."""
        self.counts["scans_in"] += 1
        stamp_ns = stamp_to_ns(msg.header.stamp)
        if self._skip_gated and gate_will_skip(stamp_ns, *self._announced):
            self.counts["skipped"] += 1
            self.counts["skipped_by_front_end"] += 1
            self.outcomes.append(ScanRecord(stamp_ns, "skipped", "image_projection",
                                            "mapping interval (announced by the mapping gate)"))
            return
        try:
            points = pointcloud2_to_array(msg)
        except CloudLayoutError as exc:
            self._front([self.projection.drop(stamp_ns, f"unreadable cloud: {exc}")], (0.0, 0.0))
            return
        start = _now()
        outcomes = self.projection.add_scan(points, stamp_ns, msg.header.frame_id)
        spent = _since(start)
        if outcomes:
            self._front(outcomes, spent)
        else:
            self._queued[stamp_ns] = spent  # waits for its IMU: the work is charged to it later

    def add_gps(self, msg: Any) -> None:
        """One sensor_msgs/NavSatFix (ignored without ``use_gps``)."""
        if self.use_gps:
            self.counts["gps_fixes"] += 1
            self.mapper.add_gps_fix(navsatfix_to_fix(msg))

    def finish(self) -> None:
        """End of the bag: the last scan's back end, then the scans still waiting for IMU go
        through without it; the background work of the mapper is waited for."""
        self._steps(self._schedule.end())
        start = _now()
        self._front(self.projection.flush(), _since(start))
        self._run_back_end()
        self.mapper.close()

    # ---------------------------------------------------------------- front end
    def _imu_time(self, stage: str, spent: tuple[float, float]) -> None:
        self.clock.add(stage, *spent)
        self._imu_since_scan[0] += spent[0]
        self._imu_since_scan[1] += spent[1]

    def _error(self, key: str, message: str) -> None:
        self.counts[key] += 1
        if self.first_error is None:
            self.first_error = f"{key}: {message}"

    def _drop(self, stamp_ns: int, node: str, reason: str) -> None:
        self.counts["dropped"] += 1
        self.drop_reasons[f"{node.replace('_', ' ')}: {reason}"] += 1
        self.outcomes.append(ScanRecord(stamp_ns, "dropped", node, reason))

    def _front(self, outcomes: list[ScanOutcome], spent: tuple[float, float],
               idle_stage: str | None = None) -> None:
        """Feature extraction of the scans image projection has decided; they wait for the
        back end. Without outcomes the time is charged to ``idle_stage`` (IMU buffering)."""
        if not outcomes:
            if idle_stage is not None:
                self._imu_time(idle_stage, spent)
            return
        share = (spent[0] / len(outcomes), spent[1] / len(outcomes))
        for o in outcomes:
            queued = self._queued.pop(o.stamp_ns, (0.0, 0.0))
            projection = (queued[0] + share[0], queued[1] + share[1])
            if o.status == OUTCOME_DROPPED:
                self._drop(o.stamp_ns, "image_projection", o.reason)
                continue
            self.clock.add("projection_deskew", *projection)
            if o.status != OUTCOME_DESKEWED:
                self.counts["not_deskewed"] += 1
            start = _now()
            try:
                feature_cloud = self.extractor.extract(o.cloud_info).feature_cloud
            except ValueError as exc:
                self._drop(o.stamp_ns, "feature_extraction", f"unusable cloud info: {exc}")
                continue
            features = _since(start)
            self.clock.add("features", *features)
            self.clock.add("front_end", projection[0] + features[0], projection[1] + features[1])
            self._back.append((feature_cloud, (projection[0] + features[0],
                                               projection[1] + features[1])))

    # ---------------------------------------------------------------- back end
    def _acknowledge(self) -> None:
        """What happens in the node graph before the lossless player releases the next
        messages: the last scan delivered went through the front end (waiting for IMU no
        longer: image projection's wall-clock wait would end it) and the back end."""
        if self.projection.n_pending:
            start = _now()
            self._front(self.projection.flush(), _since(start))
        self._run_back_end()

    def _run_back_end(self) -> None:
        back, self._back = self._back, []
        for ci, front in back:
            mapped = self._map(ci)
            total = [front[i] + mapped[i] + self._imu_since_scan[i] for i in (0, 1)]
            self.clock.add("per_scan_total", *total)
            self._imu_since_scan = [0.0, 0.0]

    def _map(self, ci: CloudInfo) -> tuple[float, float]:
        """Gate, mapping cycle, loop detection, preintegration correction and the policy's
        answers for one scan (as map_optimization, imu_preintegration and interval_policy do
        it); returns their (wall, CPU) seconds."""
        if not self.gate.should_run(ci.stamp_ns):
            self.counts["skipped"] += 1
            self.outcomes.append(ScanRecord(ci.stamp_ns, "skipped", "map_optimization",
                                            "mapping interval"))
            return 0.0, 0.0
        corner, surf = ci.xyz(LABEL_EDGE), ci.xyz(LABEL_SURFACE)
        start = _now()
        thread0 = time.thread_time()
        try:
            res = self.mapper.process(ci.stamp, corner, surf, ci.meta)
        except Exception as exc:
            self._drop(ci.stamp_ns, "map_optimization", f"mapping cycle error: {exc!r}")
            self._error("mapping_errors", repr(exc))
            return _since(start)
        cycle = _since(start)
        cost_s = time.thread_time() - thread0       # the node's cycle cost (its worker thread)
        self.clock.add("mapping_cycle", *cycle)
        self.counts["mapped"] += 1
        self.counts["degenerate"] += int(res.degenerate)
        spent = list(cycle)
        loop = (0.0, 0.0)
        if self.params.loopClosureEnableFlag and (
                self._last_loop is None or ci.stamp - self._last_loop >= self.loop_period):
            self._last_loop = ci.stamp
            start = _now()
            self.mapper.detect_loop()
            loop = _since(start)
            self.clock.add("loop_detection", *loop)
            spent = [spent[i] + loop[i] for i in (0, 1)]
        self.cycles.append(mapping_cycle_row(ci.stamp, res, cycle[0] * 1e3, cost_s, loop[0] * 1e3,
                                              self.gate.interval))
        self.outcomes.append(ScanRecord(ci.stamp_ns, "processed", "map_optimization",
                                        res.registration_status))
        start = _now()
        try:
            self.preintegration.add_lidar_odometry(
                _message_time(ci.stamp_ns), _through_message(res.incremental_pose),
                degenerate=res.degenerate)
        except ImuInputError as exc:
            self._error("corrections_rejected", str(exc))
        correction = _since(start)
        self.clock.add("imu_correction", *correction)
        self._policy_answers(ci.stamp_ns, res, cost_s)
        return spent[0] + correction[0], spent[1] + correction[1]

    def _policy_answers(self, stamp_ns: int, res: CycleResult, cost_s: float) -> None:
        """The interval policy's answers to the cycle's cost, signals and covariance, applied to the gate
        and announced to the front end as the nodes do (the gate's horizon waits for them)."""
        decisions = []
        if self._policy_uses_cost:
            decisions.append(lambda: self.policy.add_cycle_cost(cost_s))
        if self._policy_uses_signals:
            signals = cycle_signals(res, self._last_cycle_stamp)
            decisions.append(lambda: self.policy.add_cycle(signals))
        self._last_cycle_stamp = res.stamp
        if res.covariance_ros is not None:
            tr_p, tr_o = pose_covariance_traces(res.covariance_ros)
            decisions.append(lambda: self.policy.update(stamp_ns * 1e-9, tr_p, tr_o))
        self._announced = self.horizon.after_cycle(len(decisions))
        for decide in decisions:
            try:
                decision = decide()
            except IntervalPolicyError:
                self.policy_rejected += 1
                decision = None
            if decision is None:
                continue   # unanswered: the node reports it after its wait, the horizon stays 0
            self._record_decision(decision, stamp_ns)
            self.gate.set_interval(decision.interval)
            self._announced = self.horizon.after_interval()

    def _record_decision(self, decision: Any, stamp_ns: int) -> None:
        row: dict[str, Any] = {"stamp": stamp_ns * 1e-9, "policy": decision.branch}
        for key, value in decision.key_values():
            try:
                row[key] = float(value)
            except ValueError:
                row[key] = value
        self.policy_rows.append(row)

    # ---------------------------------------------------------------- results
    def trajectory(self) -> tuple[np.ndarray, np.ndarray]:
        """Every mapped scan's pose (after the graph's corrections) at its stamp."""
        return self.mapper.scan_trajectory()

    def result(self) -> dict[str, Any]:
        imu = self.preintegration.stats
        return {
            "stages": self.clock.summary(),
            "counts": {"scans": self.counts["scans_in"], "mapped": self.counts["mapped"],
                       "skipped": self.counts["skipped"], "dropped": self.counts["dropped"],
                       "skipped_by_front_end": self.counts["skipped_by_front_end"],
                       "not_deskewed": self.counts["not_deskewed"],
                       "degenerate_cycles": self.counts["degenerate"],
                       "mapping_errors": self.counts["mapping_errors"],
                       "imu_rejected": self.counts["imu_rejected"],
                       "corrections_rejected": self.counts["corrections_rejected"],
                       "policy_rejected": self.policy_rejected},
            "drop_reasons": dict(self.drop_reasons),
            "first_error": self.first_error,
            "keyframes": len(self.mapper.keyframes),
            "loop_factors": self.mapper.graph.n_loop_factors,
            "gps_factors": self.mapper.graph.n_gps_factors,
            "imu_failure_resets": imu.get("failure_resets"),
            "policy": self.params.interval_policy.type,
            "mapping_interval_s": self.params.mappingProcessInterval,
            "gps_fixes": self.counts["gps_fixes"],
            "sensors": "LiDAR + IMU" + (" + GPS" if self.counts["gps_fixes"] else "")
                       + (" + loop closure" if self.params.loopClosureEnableFlag else ""),
        }


def run_offline(bag: Path, params: Params, *, max_scans: int | None = None,
                use_gps: bool = True, start: float = 0.0, duration: float | None = None,
                progress: Callable[[int], None] | None = None) -> OfflinePipeline:
    """Run :class:`OfflinePipeline` over the bag (the ``start`` / ``duration`` window of
    ``bag_player``, the first ``max_scans`` scans of it). Raises BagError for an unreadable bag
    or a missing cloud / IMU topic."""
    pipe = OfflinePipeline(params, use_gps=use_gps, imu_period=lossless_imu_period(bag, params))
    for event in bag_events(bag, params, max_scans=max_scans, start=start, duration=duration):
        pipe.feed(event)
        if event.kind == "cloud" and progress is not None:
            progress(pipe.counts["scans_in"])
    pipe.finish()
    return pipe
