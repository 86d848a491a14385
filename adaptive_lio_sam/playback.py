"""The lossless replay schedule of ``bag_player``, without ROS.

Lossless replay never runs ahead of the pipeline: before scan k+1 (and before any message
that scan k does not need) the player waits until the pipeline reports scan k as done. What
scan k needs is the IMU over its sweep and a margin past it, so the schedule is defined by
the cloud's *header stamp*, not by when the cloud was logged:

    need(k) = stamp(k) + sweep_end(k) + margin

``sweep_end`` is the largest per-point time (s after the stamp; 0 when the stamp is the
sweep's end and the times are negative), or, for clouds without per-point time, the spacing
of the bag's cloud stamps (every cloud counted). Recorders log clouds either when the sweep
ends (a driver publishing it) or at the stamp, before the IMU of their sweep (converters,
bags rewritten with header stamps). A scan is therefore published at its *effective* time,
``max(log time, stamp + sweep_end)``: in both orders the same messages go out between two
acknowledgements, so the trajectory and the replay speed do not depend on the recorder.

A cloud whose stamp is not after the previous scan's (a duplicate: two recorders, a driver
that republishes; or a stamp going backwards) is dropped by image projection as soon as it
arrives, so it is published without waiting for an answer about it; it goes out only after
the original's acknowledgement, since the drop report carries the same stamp.
"""
from __future__ import annotations

from collections import deque
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from .core.cloud_layout import CloudLayoutError, dtype_from_fields, structured_view
from .core.raw_scan import CloudFormatError, detect_fields, relative_point_times
from .core.scan_geometry import StampPeriod

__all__ = [
    "ScanTiming",
    "Publish",
    "AwaitAck",
    "StampPeriod",
    "LosslessSchedule",
    "lossless_schedule",
    "cloud_sweep_end",
    "imu_margin",
    "bag_imu_period",
]

class _Timed(Protocol):
    log_time_ns: int


@dataclass(frozen=True)
class ScanTiming:
    """A scan's header stamp, and the end of its sweep in s after the stamp (None: the cloud
    has no usable per-point time)."""

    stamp_ns: int
    sweep_end: float | None = None


@dataclass(frozen=True)
class Publish:
    """Publish this message now. ``scan``: it is a scan the pipeline will answer about;
    ``duplicate``: a scan whose stamp is not after the previous one's (dropped at once)."""

    msg: Any
    scan: bool = False
    duplicate: bool = False


@dataclass(frozen=True)
class AwaitAck:
    """Wait until the pipeline reports the scan of this header stamp as done."""

    stamp_ns: int


@dataclass
class _Held:
    effective_ns: int
    msg: Any
    stamp_ns: int
    sweep_end_ns: int
    duplicate: bool      # stamp not after an earlier scan's


class LosslessSchedule:
    """The lossless player's rule, fed one message at a time (in log-time order):
    :meth:`add` returns the :class:`Publish` / :class:`AwaitAck` steps that message lets out,
    :meth:`end` the rest at the end of the bag. ``scan_timing(msg)`` is None for messages that
    are not scans; ``margin`` (s) is how much IMU past a sweep's end its scan needs. The
    player and the offline pipeline both follow it, so that they see the same order."""

    def __init__(self, scan_timing: Callable[[Any], ScanTiming | None], *, margin: float,
                 period: StampPeriod | None = None) -> None:
        self.scan_timing = scan_timing
        self.period = period or StampPeriod()
        self.margin_ns = round(margin * 1e9)
        self._held: deque[_Held] = deque()
        self._pending_stamp: int | None = None   # the unacknowledged scan's stamp (ns)
        self._pending_need = 0                   # and the log time up to which it needs bag
        self._newest: int | None = None          # the newest scan stamp seen so far

    def _ack(self) -> Iterator[AwaitAck]:
        if self._pending_stamp is not None:
            yield AwaitAck(self._pending_stamp)
            self._pending_stamp = None

    def _release_due(self, t: int) -> Iterator[Publish | AwaitAck]:
        """Publish the held scans whose sweep ended before ``t``, the log time of the next
        message (a cloud logged at the sweep's end comes after the IMU logged at that same
        time, as a driver's does)."""
        held = self._held
        while held and held[0].effective_ns < t:
            h = held[0]
            if h.duplicate:
                # its drop report carries the stamp of the scan waited for: it goes out after
                # that scan's ack, which is not brought forward for it
                if self._pending_stamp == h.stamp_ns:
                    if t <= self._pending_need:
                        return
                    yield from self._ack()
            else:
                yield from self._ack()
            held.popleft()
            yield Publish(h.msg, scan=not h.duplicate, duplicate=h.duplicate)
            if not h.duplicate:
                self._pending_stamp = h.stamp_ns
                self._pending_need = h.stamp_ns + h.sweep_end_ns + self.margin_ns

    def _steps(self, msg: _Timed) -> Iterator[Publish | AwaitAck]:
        t = msg.log_time_ns
        timing = self.scan_timing(msg)
        yield from self._release_due(t)
        if timing is not None:
            end = self.period.seconds if timing.sweep_end is None else max(float(timing.sweep_end), 0.0)
            self.period.add(timing.stamp_ns)
            end_ns = round(end * 1e9)
            duplicate = self._newest is not None and timing.stamp_ns <= self._newest
            if not duplicate:
                self._newest = timing.stamp_ns
            self._held.append(_Held(max(t, timing.stamp_ns + end_ns), msg, timing.stamp_ns,
                                    end_ns, duplicate))
            return
        if self._pending_stamp is not None and t > self._pending_need:
            yield from self._ack()
            yield from self._release_due(t)
        yield Publish(msg)

    def add(self, msg: _Timed) -> list[Publish | AwaitAck]:
        return list(self._steps(msg))

    def end(self) -> list[Publish | AwaitAck]:
        """The end of the bag: every need has passed."""
        return [*self._release_due(np.iinfo(np.int64).max), *self._ack()]


def lossless_schedule(messages: Iterable[_Timed], scan_timing: Callable[[Any], ScanTiming | None],
                      *, margin: float, period: StampPeriod | None = None
                      ) -> Iterator[Publish | AwaitAck]:
    """What the lossless player does with ``messages`` (in log-time order): a sequence of
    :class:`Publish` and :class:`AwaitAck` steps (:class:`LosslessSchedule` over them)."""
    schedule = LosslessSchedule(scan_timing, margin=margin, period=period)
    for msg in messages:
        yield from schedule._steps(msg)
    yield from schedule.end()


def cloud_sweep_end(cloud: Any) -> float | None:
    """End of a PointCloud2's sweep in s after its header stamp, from its per-point time field
    (any of the layouts image projection reads); None when it has no usable one. ``cloud`` is
    a decoded message (rosbags or rclpy: fields, point_step, width, height, data, header)."""
    try:
        dtype = dtype_from_fields(cloud.fields, int(cloud.point_step),
                                  big_endian=bool(cloud.is_bigendian))
        n = int(cloud.width) * int(cloud.height)
        if n == 0:
            return None
        field = detect_fields(dtype).time
        if field is None:
            return None
        points = structured_view(cloud.data, dtype, n)
        stamp = cloud.header.stamp.sec + cloud.header.stamp.nanosec * 1e-9
        times, _ = relative_point_times(points[field], stamp)
        finite = times[np.isfinite(times)]
        return float(finite.max()) if finite.size else None
    except (CloudFormatError, CloudLayoutError, ValueError, TypeError, AttributeError):
        return None


def bag_imu_period(info: Any, topics: Iterable[str]) -> float | None:
    """The longest mean period of the IMU topics among ``topics`` of a bag (``info``: a
    :class:`~adaptive_lio_sam.bagio.BagInfo`), over the bag's whole log-time span; None
    without one of two or more messages."""
    names = set(topics)
    periods = [(info.end_ns - info.start_ns) * 1e-9 / (t.count - 1)
               for name, t in info.topics.items()
               if name in names and t.msgtype == "sensor_msgs/msg/Imu" and t.count > 1]
    return max(periods) if periods else None


def imu_margin(lead: float, imu_period: float | None) -> float:
    """IMU past a sweep's end that its scan waits for: ``lead``, and at least one and a half
    IMU periods, so that a sample after the sweep's end is always among it (a 20 Hz IMU's
    next sample can come 0.05 s after the end)."""
    if imu_period is None or not np.isfinite(imu_period) or imu_period <= 0:
        return lead
    return max(lead, 1.5 * imu_period)
