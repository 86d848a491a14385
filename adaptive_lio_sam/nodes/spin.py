"""A cheaper spin loop for nodes whose work arrives as many small messages (IMU at 200-500 Hz).

With the Jazzy PyPI wheels, ``SingleThreadedExecutor.spin_once`` costs about 0.3 ms of CPU per
message received: each call gathers every entity of every node, enters their handles, builds a
new wait set (and a new timeout timer) and hands out a single callback. Measured on this
project's 2-core machine with a 1500 Hz ``sensor_msgs/Imu`` stream: 0.29 ms per message through
``spin_once``, 0.09 ms when a wait set that is built once is waited on and each ready
subscription's queue is drained with ``take_message``. The IMU reaches image projection and
IMU preintegration at that rate, so the difference is a large share of their CPU and of the
latency of every scan in lossless replay.

:class:`DrainingSpinner` keeps the rclpy executor for everything but subscriptions (timers,
services, clients, waitables such as QoS-event handlers): when one of those is ready, or at
least every ``poll_period`` seconds, it lets the executor take one turn with a zero timeout.
Subscriptions keep rclpy's semantics that matter here: messages of one subscription are
delivered in order, one callback at a time, on the spinning thread; exceptions propagate.

A node may name ``spin_priority`` subscriptions (an attribute, a sequence of its subscriptions):
their messages are delivered in publication order (the messages' source timestamps, one host
clock) with the messages of the other subscriptions, whatever queue the wake-up finds filled
first. A taken priority message waits until a message of the others published after it is
taken, or ``hold_limit`` s of wall time. IMU preintegration names its corrections: in lossless
replay the IMU the player released before a scan's acknowledgement (the lead past its sweep)
goes before the scan's correction and the IMU after the acknowledgement after it, as in the
offline pipeline, even when IMU preintegration is behind on its IMU queue. (Serving the
corrections first, as before, was right for the IMU after the acknowledgement and wrong for
lead IMU still queued: about 1 in 5 tiny-bag runs with the 10 cm correspondence reuse differed.)
"""
from __future__ import annotations

import time
from contextlib import ExitStack

from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.subscription import Subscription

__all__ = ["DrainingSpinner", "MAX_TAKES_PER_WAKE"]


def _source_stamp(taken: tuple) -> int:
    """The publication time (ns, the publisher's host clock) of a taken message; 0 when the
    middleware gives none (the message then counts as published before any other)."""
    info = taken[1] if len(taken) > 1 else None
    return int(info.get("source_timestamp", 0) or 0) if isinstance(info, dict) else 0

MAX_TAKES_PER_WAKE = 500


class DrainingSpinner:
    """Spins one node: subscriptions drained directly, everything else through ``executor``
    (which must already hold ``node``)."""

    def __init__(self, node: Node, executor, *, poll_period: float = 0.05) -> None:
        self._node = node
        self._executor = executor
        self._poll_period = poll_period
        self._last_poll = 0.0
        self._handles = ExitStack()
        self._seen: tuple | None = None
        self._others: tuple = ((), (), ())          # entered timers, services, clients
        self._wait_set = None
        self._subscriptions: list[tuple[int, Subscription, bool]] = []
        self._priority: list[tuple[int, Subscription, bool]] = []
        # taken priority messages not yet delivered: (source stamp ns, taken at, entry, taken)
        self._held: list[tuple[int, float, tuple[int, Subscription, bool], tuple]] = []
        self.hold_limit = 0.2

    def _entity_layout(self) -> tuple:
        n = self._node
        # guard conditions stay with the executor: a wait consumes their trigger
        return tuple(n.subscriptions), tuple(n.timers), tuple(n.services), tuple(n.clients)

    def _rebuild(self, layout: tuple) -> None:
        self._handles.close()
        self._handles = ExitStack()
        subs, timers, services, clients = layout
        self._subscriptions = []
        # A handle is held (entered) while it is in the wait set, as rclpy's executor does, so
        # that an entity destroyed meanwhile is only freed after we stop waiting on it.
        entered = {kind: [] for kind in ("sub", "timer", "service", "client")}
        for kind, entities in (("sub", subs), ("timer", timers), ("service", services),
                               ("client", clients)):
            for entity in entities:
                try:
                    self._handles.enter_context(entity.handle)
                except Exception:
                    continue
                entered[kind].append(entity)
        self._handles.enter_context(self._node.context.handle)
        ws = _rclpy.WaitSet(len(entered["sub"]), 0, len(entered["timer"]),
                            len(entered["client"]), len(entered["service"]), 0,
                            self._node.context.handle)
        for sub in entered["sub"]:
            with_info = sub._callback_type is not Subscription.CallbackType.MessageOnly
            self._subscriptions.append((sub.handle.pointer, sub, with_info))
        priority = {id(sub) for sub in getattr(self._node, "spin_priority", ())}
        self._priority = [e for e in self._subscriptions if id(e[1]) in priority]
        self._wait_set = ws
        self._others = (entered["timer"], entered["service"], entered["client"])
        self._seen = layout

    def spin_once(self, timeout_sec: float) -> None:
        layout = self._entity_layout()
        if layout != self._seen:
            self._rebuild(layout)
        ws = self._wait_set
        # the same wait set is reused: rcl_wait leaves non-ready entries cleared, so put every
        # entity back before each wait (cheap: pointers only)
        ws.clear_entities()
        timers, services, clients = self._others
        for _, sub, _ in self._subscriptions:
            ws.add_subscription(sub.handle)
        for timer in timers:
            ws.add_timer(timer.handle)
        for srv in services:
            ws.add_service(srv.handle)
        for cli in clients:
            ws.add_client(cli.handle)
        if self._held:   # wake up in time to release a held message
            timeout_sec = min(timeout_sec,
                              max(0.0, self.hold_limit - (time.monotonic() - self._held[0][1])))
        ws.wait(max(0, int(timeout_sec * 1e9)))

        ready_subs = set(ws.get_ready_entities("subscription"))
        priority = self._priority
        if priority:
            self._hold_priority()
        for entry in self._subscriptions:
            if entry[0] not in ready_subs or entry in priority:
                continue
            # bounded, so that a queue refilled as fast as it drains cannot starve the timers
            for _ in range(MAX_TAKES_PER_WAKE):
                taken = self._take(entry)
                if taken is None:
                    break
                if priority:   # one failed take per priority subscription when nothing came
                    self._hold_priority()
                    self._release_held(_source_stamp(taken))
                self._deliver(entry, taken)
        if self._held:
            now = time.monotonic()
            while self._held and now - self._held[0][1] >= self.hold_limit:
                self._release_held(self._held[0][0] + 1)

        others_ready = (ws.get_ready_entities("timer") or ws.get_ready_entities("service")
                        or ws.get_ready_entities("client"))
        now = time.monotonic()
        if others_ready or now - self._last_poll >= self._poll_period:
            # waitables (QoS events) and guard conditions are not in our wait set: the periodic
            # turn serves them
            self._last_poll = now
            self._executor.spin_once(timeout_sec=0)

    @staticmethod
    def _take(entry: tuple[int, Subscription, bool]) -> tuple | None:
        """One message of the subscription and its info, None when none was waiting."""
        sub = entry[1]
        return sub.handle.take_message(sub.msg_type, sub.raw)

    @staticmethod
    def _deliver(entry: tuple[int, Subscription, bool], taken: tuple) -> None:
        _, sub, with_info = entry
        if with_info:
            sub.callback(*taken)
        else:
            sub.callback(taken[0])

    def _hold_priority(self) -> None:
        """Take every waiting priority message into the held list (publication order)."""
        added = False
        for entry in self._priority:
            for _ in range(MAX_TAKES_PER_WAKE):
                taken = self._take(entry)
                if taken is None:
                    break
                self._held.append((_source_stamp(taken), time.monotonic(), entry, taken))
                added = True
        if added:
            self._held.sort(key=lambda h: h[0])

    def _release_held(self, before_ns: int) -> None:
        """Deliver the held messages published before ``before_ns``."""
        while self._held and self._held[0][0] < before_ns:
            _, _, entry, taken = self._held.pop(0)
            self._deliver(entry, taken)

    def close(self) -> None:
        self._held = []
        self._handles.close()
        self._seen = None
        self._subscriptions = []
        self._priority = []
        self._others = ((), (), ())
        self._wait_set = None
