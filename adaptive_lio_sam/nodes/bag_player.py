"""bag_player: replays a ROS 2 (mcap, sqlite3) or ROS 1 bag into ROS topics.

Real time (the default, like ``ros2 bag play``) paces messages by their log time divided by
``--rate``. Lossless mode never runs ahead of the pipeline: it publishes scan k, then the
messages up to the IMU its sweep needs (header stamp + sweep end + ``--lossless-lead``, see
:mod:`adaptive_lio_sam.playback`, whatever the cloud's log time) as fast as possible, then
waits until the pipeline reports scan k as done (a terminal status on ``lio_sam/scan_status``
with scan k's header stamp, see :class:`~adaptive_lio_sam.nodes.base.ScanStatusReporter`), or
``--ack-timeout`` passes. Messages go out as the recorded CDR bytes, never decoded (lossless
mode reads a cloud's per-point times to know its sweep). Options and planning:
:mod:`.player_plan`.

    bag_player BAG [--rate R] [--start S] [--duration D] [--topics T ...] [--remap A:=B]
               [--wait-for-subscribers [T ...]] [--loop] [--lossless] [--summary FILE]
               [--ros-args ...]
"""
from __future__ import annotations

import json
import os
import sys
import threading
import time
import traceback
from collections.abc import Callable, Iterator, Sequence
from pathlib import Path
from typing import TextIO

import rclpy
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.duration import Duration
from rclpy.executors import SingleThreadedExecutor
from rclpy.node import Node
from rosgraph_msgs.msg import Clock

from ..bagio import BagError, BagMessage, BagReader, format_info, header_stamp_ns
from ..conversions import ns_to_stamp, stamp_to_ns
from ..playback import (
    AwaitAck,
    ScanTiming,
    StampPeriod,
    bag_imu_period,
    cloud_sweep_end,
    imu_margin,
    lossless_schedule,
)
from .base import exit_process, run_node
from .player_plan import (
    CLOCK_QOS,
    CLOCK_TOPIC,
    EXIT_BAD_INPUT,
    EXIT_INTERRUPTED,
    EXIT_NO_SUBSCRIBER,
    PROG,
    STATUS_QOS,
    PlaybackPlan,
    PlayerError,
    PlayerOptions,
    TopicPlan,
    build_parser,
    make_plan,
    message_class,
    parse_args,
    publisher_qos,
    split_ros_args,
)

__all__ = [
    "BagPlayer",
    "PlayerError",
    "PlayerOptions",
    "PlaybackPlan",
    "TopicPlan",
    "build_parser",
    "make_plan",
    "message_class",
    "parse_args",
    "publisher_qos",
    "split_ros_args",
    "main",
]


# ---------------------------------------------------------------------------- progress
class _Progress:
    """One line refreshed with \\r on a terminal, a line every 10 s otherwise."""

    def __init__(self, stream: TextIO, quiet: bool) -> None:
        self._stream = stream
        self._quiet = quiet
        self._tty = bool(getattr(stream, "isatty", lambda: False)())
        self._interval = 0.25 if self._tty else 10.0
        self._next = time.monotonic() + self._interval
        self._open_line = False
        self._lock = threading.Lock()

    def tick(self, line: Callable[[], str]) -> None:
        if self._quiet or time.monotonic() < self._next:
            return
        self._next = time.monotonic() + self._interval
        with self._lock:
            if self._tty:
                self._stream.write("\r\033[K" + line())
                self._open_line = True
            else:
                self._stream.write(line() + "\n")
            self._stream.flush()

    def say(self, text: str) -> None:
        """A line of its own (warnings, the final summary), not overwritten by the progress."""
        with self._lock:
            if self._open_line:
                self._stream.write("\r\033[K")
                self._open_line = False
            self._stream.write(text + "\n")
            self._stream.flush()


class _WaitTimeout(Exception):
    pass


# ---------------------------------------------------------------------------- the node
class BagPlayer(Node):
    """Publishes a bag's messages; :meth:`play` blocks until the window was played (or stopped)
    and returns the summary. Something must spin the node (for lossless acks): ``main()`` runs
    playback in a thread next to ``run_node``; tests spin it in their own executor."""

    def __init__(self, options: PlayerOptions, bag: BagReader | None = None, *,
                 plan: PlaybackPlan | None = None, node_name: str = PROG,
                 context: rclpy.context.Context | None = None,
                 on_done: Callable[[], None] | None = None, stream: TextIO | None = None) -> None:
        super().__init__(node_name, context=context)
        self.options = options
        self._bag = bag if bag is not None else BagReader(options.bag)
        self.plan = plan if plan is not None else make_plan(self._bag, options)
        self._progress = _Progress(stream if stream is not None else sys.stderr, options.quiet)
        self._on_done = on_done
        self._pubs = {name: self.create_publisher(p.msg_class, p.output, p.qos)
                            for name, p in self.plan.topics.items()}
        self._clock_pub = self.create_publisher(Clock, CLOCK_TOPIC, CLOCK_QOS) \
            if options.clock else None
        self._status_sub = None
        if options.lossless:
            self._status_sub = self.create_subscription(
                DiagnosticArray, options.status_topic, self._on_status, STATUS_QOS)
        self._acked: set[int] = set()
        self._ack_cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._finish_lock = threading.Lock()

        self.published = {name: 0 for name in self.plan.topics}
        self.clock_published = 0
        self.scans_published = 0
        self.scans_acknowledged = 0
        self.scans_timed_out = 0
        self.scans_duplicate = 0        # stamp not after the previous scan's: not waited for
        self.sweep_period_s: float | None = None
        self._ack_waits: list[float] = []
        self.loops_completed = 0
        self.interrupted = False
        self.error: str | None = None
        self.exit_code = 0
        self.summary: dict | None = None
        self._bag_time_ns = 0        # bag time played, summed over loops
        self._loop_bag_ns = 0        # bag time played in the current loop
        self._last_clock_ns = -1
        self._wall_start = time.monotonic()
        self._wait_s = 0.0
        for name, why in self.plan.skipped.items():
            self._progress.say(f"[{PROG}] warning: skipping {name}: {why}")

    # ------------------------------------------------------------------ acks
    def _on_status(self, msg: DiagnosticArray) -> None:
        terminal = any(kv.key == "terminal" and kv.value == "1"
                       for status in msg.status for kv in status.values)
        if terminal:
            with self._ack_cond:
                self._acked.add(stamp_to_ns(msg.header.stamp))
                self._ack_cond.notify_all()

    def _await_ack(self, stamp_ns: int) -> None:
        t0 = time.monotonic()
        deadline = t0 + self.options.ack_timeout
        with self._ack_cond:
            while stamp_ns not in self._acked and not self._stop.is_set():
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                # short waits so that a stop request is seen quickly
                self._ack_cond.wait(min(remaining, 0.1))
            acked = stamp_ns in self._acked
            self._acked.discard(stamp_ns)
        if self._stop.is_set() and not acked:
            return
        self._ack_waits.append(time.monotonic() - t0)
        if acked:
            self.scans_acknowledged += 1
        else:
            self.scans_timed_out += 1
            self._progress.say(
                f"[{PROG}] warning: scan {self.scans_published} (stamp {stamp_ns * 1e-9:.6f}) "
                f"not acknowledged on {self.options.status_topic} within "
                f"{self.options.ack_timeout:g} s; continuing ({self.scans_timed_out} timed out)")

    # ------------------------------------------------------------------ playback
    def start(self) -> None:
        """Play in a background thread; ``on_done`` is called when it ends."""
        self._thread = threading.Thread(target=self._run, name="bag_player", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        try:
            self.play()
        finally:
            # main() ends spinning here: it must happen whatever went wrong
            if self._on_done is not None:
                self._on_done()

    def stop(self) -> None:
        """Ask playback to stop soon (it writes the summary)."""
        self._stop.set()
        with self._ack_cond:
            self._ack_cond.notify_all()

    def play(self) -> dict:
        """Wait for subscribers if asked, play the window (repeatedly with ``loop``), write the
        summary and return it."""
        self._wall_start = time.monotonic()
        try:
            if self.plan.wait_for:
                self._wait_for_subscribers()
            # the wall time of playback proper, for real-time factors
            self._wait_s = time.monotonic() - self._wall_start
            self._wall_start = time.monotonic()
            while not self._stopping():
                self._play_window()
                if self._stopping():
                    break
                self.loops_completed += 1
                if not self.options.loop:
                    break
        except BagError as err:
            self.error, self.exit_code = str(err), EXIT_BAD_INPUT
        except _WaitTimeout as err:
            self.error, self.exit_code = str(err), EXIT_NO_SUBSCRIBER
        except Exception as err:
            if not self.context.ok():
                self.interrupted = True    # publishing fails once rclpy is shut down
            else:
                traceback.print_exc()
                self.error, self.exit_code = f"{type(err).__name__}: {err}", 1
        if self.error:
            self._progress.say(f"[{PROG}] error: {self.error}")
        elif not self.interrupted:
            self._wait_for_delivery()
        return self._finish()

    def _wait_for_delivery(self, timeout_s: float = 5.0) -> None:
        # the last messages (the IMU after the last scan) are lost if the process exits before
        # the subscribers acknowledged them: seen as one IMU message fewer in a CI run
        deadline = time.monotonic() + timeout_s
        for pub in self._pubs.values():
            left = max(0.0, deadline - time.monotonic())
            try:
                pub.wait_for_all_acked(Duration(nanoseconds=int(left * 1e9)))
            except Exception:   # rclpy shut down meanwhile (Ctrl-C): nothing left to wait for
                return

    def _stopping(self) -> bool:
        if self._stop.is_set() or not self.context.ok():
            self.interrupted = True
            return True
        return False

    def _wait_for_subscribers(self) -> None:
        pubs = {p.output: self._pubs[name] for name, p in self.plan.topics.items()}
        if self._clock_pub is not None:
            pubs[CLOCK_TOPIC] = self._clock_pub
        deadline = time.monotonic() + self.options.wait_timeout
        while True:
            # matched endpoints, not the graph: a matched reliable reader gets the first message
            missing = [t if n == 1 else f"{t} ({n} subscribers)" for t, n in self.plan.wait_for.items()
                       if pubs[t].get_subscription_count() < n]
            if self._status_sub is not None and self._status_sub.get_publisher_count() == 0:
                missing.append(f"a publisher on {self.options.status_topic} (the pipeline's acks)")
            if not missing:
                return
            if time.monotonic() > deadline:
                raise _WaitTimeout(
                    f"after {self.options.wait_timeout:g} s still no subscriber for: "
                    f"{', '.join(missing)} (is the pipeline running? --wait-timeout waits longer)")
            if self._stop.wait(0.02) or not self.context.ok():
                self.interrupted = True
                return

    def _play_window(self) -> None:
        plan, opts = self.plan, self.options
        with self._ack_cond:
            self._acked.clear()
        self._last_clock_ns = -1
        self._loop_bag_ns = 0
        messages = self._bag.messages(plan.topics, start_ns=plan.start_ns, stop_ns=plan.stop_ns)
        if opts.lossless:
            self._play_lossless(messages)
        else:
            wall0 = time.monotonic()
            for msg in messages:
                if self._stopping():
                    break
                delay = wall0 + (msg.log_time_ns - plan.start_ns) * 1e-9 / opts.rate \
                    - time.monotonic()
                if delay > 0 and self._stop.wait(delay):
                    self.interrupted = True
                    break
                self._publish(msg)
                if msg.topic == plan.scan_topic:
                    self.scans_published += 1
                self._progress.tick(self._status_line)
        self._bag_time_ns += self._loop_bag_ns
        self._loop_bag_ns = 0

    def _scan_timing(self, msg: BagMessage) -> ScanTiming | None:
        if msg.topic != self.plan.scan_topic:
            return None
        sweep_end = None
        if msg.msgtype == "sensor_msgs/msg/PointCloud2":
            sweep_end = cloud_sweep_end(self._bag.decode(msg))
        return ScanTiming(header_stamp_ns(msg.data), sweep_end)

    def _play_lossless(self, messages: Iterator[BagMessage]) -> None:
        """Scan k+1 only after scan k's ack, and no message past the IMU that scan k needs
        (:func:`~adaptive_lio_sam.playback.lossless_schedule`): the IMU odometry that the
        next scans' deskew and initial guess use must come from IMU preintegration after it
        has scan k's correction, or results depend on which process was faster."""
        period = StampPeriod()
        for step in lossless_schedule(messages, self._scan_timing, margin=self._margin, period=period):
            if self._stopping():
                break
            if isinstance(step, AwaitAck):
                self._await_ack(step.stamp_ns)
                continue
            self._publish(step.msg)
            if step.scan or step.duplicate:
                self.scans_published += 1
            if step.duplicate:
                self.scans_duplicate += 1
            self._progress.tick(self._status_line)
        self.sweep_period_s = period.seconds

    @property
    def _margin(self) -> float:
        """IMU past a sweep's end that its scan waits for: ``--lossless-lead``, at least 1.5
        periods of the bag's IMU."""
        return imu_margin(self.options.lossless_lead, bag_imu_period(self.plan.info, self.plan.topics))

    def _publish(self, msg: BagMessage) -> None:
        if self._clock_pub is not None and msg.log_time_ns > self._last_clock_ns:
            # before the message, so that sim-time nodes never see data from their future
            self._clock_pub.publish(Clock(clock=ns_to_stamp(msg.log_time_ns)))
            self._last_clock_ns = msg.log_time_ns
            self.clock_published += 1
        self._pubs[msg.topic].publish(msg.data)
        self.published[msg.topic] += 1
        self._loop_bag_ns = max(self._loop_bag_ns, msg.log_time_ns - self.plan.start_ns)

    # ------------------------------------------------------------------ reporting
    def _window_s(self) -> float:
        return (min(self.plan.stop_ns, self.plan.info.end_ns) - self.plan.start_ns) * 1e-9

    def _status_line(self) -> str:
        played = (self._bag_time_ns + self._loop_bag_ns) * 1e-9
        counts = "  ".join(f"{name} {n}" for name, n in self.published.items())
        line = f"[{PROG}] {played:8.1f} / {self._window_s():.1f} s  {counts}"
        if self.options.lossless:
            line += f"  acked {self.scans_acknowledged}  timed out {self.scans_timed_out}"
        return line

    def _finish(self) -> dict:
        with self._finish_lock:
            if self.summary is not None:
                return self.summary
            wall = time.monotonic() - self._wall_start
            # a window cut short by an error has not been added up yet
            bag_s = (self._bag_time_ns + self._loop_bag_ns) * 1e-9
            waits = self._ack_waits
            self.summary = {
                "bag": str(self.plan.info.path),
                "storage": self.plan.info.storage,
                "mode": "lossless" if self.options.lossless else "realtime",
                "rate": None if self.options.lossless else self.options.rate,
                "window_s": [round((self.plan.start_ns - self.plan.info.start_ns) * 1e-9, 9),
                             round(self._window_s(), 9)],
                "published": dict(self.published),
                "remap": {n: p.output for n, p in self.plan.topics.items() if p.output != n},
                "skipped_topics": dict(self.plan.skipped),
                "clock_published": self.clock_published,
                "scan_topic": self.plan.scan_topic,
                "scans_published": self.scans_published,
                "scans_acknowledged": self.scans_acknowledged,
                "scans_timed_out": self.scans_timed_out,
                "scans_duplicate": self.scans_duplicate,
                "sweep_period_s": self.sweep_period_s,
                "ack_wait_s": {"mean": sum(waits) / len(waits) if waits else None,
                               "max": max(waits) if waits else None},
                "loops_completed": self.loops_completed,
                "bag_duration_s": bag_s,
                "wall_duration_s": wall,
                "wait_s": self._wait_s,
                "interrupted": self.interrupted,
                "error": self.error,
                "exit_code": self._final_code(),
            }
            if self.options.summary is not None:
                _write_json(self.options.summary, self.summary)
            total = sum(self.published.values())
            line = (f"[{PROG}] {'stopped' if self.interrupted else 'done'}: {bag_s:.1f} s of bag "
                    f"in {wall:.1f} s wall, {total} messages on {len(self.published)} topics")
            if self.options.lossless:
                line += (f"; {self.scans_acknowledged} of {self.scans_published} scans "
                         f"acknowledged, {self.scans_timed_out} timed out")
                if self.scans_duplicate:
                    line += (f", {self.scans_duplicate} with a stamp not after the previous "
                             "scan's (duplicates: dropped by the pipeline, not waited for)")
            self._progress.say(line)
            return self.summary

    def _final_code(self) -> int:
        if self.exit_code:
            return self.exit_code
        return EXIT_INTERRUPTED if self.interrupted else 0

    def on_shutdown(self) -> None:
        """Called by run_node after spinning stopped: stop playback, keep the summary."""
        self.stop()
        if self._thread is not None and self._thread.is_alive():
            self._thread.join(timeout=5.0)
        self._finish()
        if self._thread is None or not self._thread.is_alive():
            self._bag.close()


def _write_json(path: Path, data: dict) -> None:
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(data, indent=2) + "\n")
    os.replace(tmp, path)   # a reader never sees half a file


def main(args: Sequence[str] | None = None) -> int:
    """Console entry point: ``bag_player BAG [options] [--ros-args ...]``; returns the exit code
    (0 done, 1 no subscriber in time, 2 bad input, 130 stopped by Ctrl-C / SIGTERM)."""
    argv = list(sys.argv[1:] if args is None else args)
    own_args, ros_args = split_ros_args(argv)
    try:
        options = parse_args(own_args)
    except PlayerError as err:
        print(f"[{PROG}] error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except SystemExit as exc:    # argparse: --help, or a malformed option (already printed)
        return int(exc.code or 0)
    try:
        bag = BagReader(options.bag)
    except BagError as err:
        print(f"[{PROG}] error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    if options.info:
        print(format_info(bag.info))
        bag.close()
        return 0
    try:
        plan = make_plan(bag, options)
    except (BagError, PlayerError) as err:
        print(f"[{PROG}] error: {err}", file=sys.stderr)
        bag.close()
        return EXIT_BAD_INPUT

    players: list[BagPlayer] = []

    def make_node() -> BagPlayer:
        # the end of playback ends spinning, and run_node then calls on_shutdown
        player = BagPlayer(options, bag, plan=plan, on_done=lambda: rclpy.try_shutdown())
        players.append(player)
        player.start()
        return player

    code = run_node(make_node, [PROG, *ros_args], prog=PROG,
                    executor_factory=SingleThreadedExecutor)
    if not players:
        return code or 1
    return players[0]._final_code() or code


if __name__ == "__main__":
    exit_process(main())
