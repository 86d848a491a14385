"""Zero-velocity updates from the lidar: which IMU-preintegration states were at rest.

LIO-SAM starts IMU preintegration with a velocity prior of 1e4 m/s (nothing known) and a bias
prior of 1e-3. Two equal lidar poses one interval apart then do not say "at rest": a velocity
``v0`` at the first pose and ``v0 + a T`` at the second, with the unexplained specific force
``a`` (a consumer accelerometer's misalignment times gravity, a mounting error, a turn-on bias)
split between them, fit the same two poses at no cost. The estimate leaves start-up with a
velocity of ``a T / 2`` and the next prediction runs ``a T^2`` away: on a x5 ICM-20948 bag at a
1 s interval 1.04 m in the second after start-up, while the robot still stood, and the track was
lost from there (README, "Zero-velocity updates").

What tells rest from motion is the lidar: a sequence of non-degenerate scan matches whose poses
stay within a few millimetres of each other over a span of time (the registration's noise at
rest is about 2 mm). IMU-only rest detection cannot tell rest from constant velocity on a smooth
road, and a degenerate match can stand still along the direction it cannot see while the robot
moves, so degenerate corrections break a rest span. Every state inside a rest span gets a
zero-velocity prior; with it, the same two poses leave the unexplained specific force to the
accelerometer bias.
"""
from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np

from .geometry import so3_log

__all__ = ["RestDetector"]


@dataclass
class _Correction:
    t: float
    position: np.ndarray
    rotation: np.ndarray
    key: int
    degenerate: bool
    pinned: bool = False


class RestDetector:
    """Decides, at each lidar correction, which graph keys to pin at zero velocity.

    The *rest span* of a correction is the run of corrections before it, back in time, that are
    non-degenerate and lie within ``radius`` m and ``max_rotation`` rad of it; the robot is at
    rest when that run covers at least ``min_span`` seconds. Only the keys of the span that have
    half of ``min_span`` of rest after them are pinned (at the next corrections the newest ones
    follow): a robot that has just started to move can still be within the radius of where it
    stood, and its newest state is not at rest, the ones before it are. The newest is pinned at
    once when the step to it alone spans ``min_span`` (a long mapping interval).
    """

    def __init__(self, radius: float, max_rotation: float, min_span: float) -> None:
        for name, value in (("radius", radius), ("max_rotation", max_rotation),
                            ("min_span", min_span)):
            if not (value > 0 and math.isfinite(value)):
                raise ValueError(f"{name} = {value!r}: must be a positive number")
        self.radius = float(radius)
        self.max_rotation = float(max_rotation)
        self.min_span = float(min_span)
        self._history: deque[_Correction] = deque()

    def reset(self) -> None:
        """Forget every correction (a new graph: its keys start again)."""
        self._history.clear()

    def rekey_last(self, key: int) -> None:
        """The graph was rebuilt from its marginals: the newest state is now ``key``, the older
        keys are gone (their poses still count as evidence of rest, but cannot be pinned)."""
        if not self._history:
            return
        for c in list(self._history)[:-1]:
            c.pinned = True
        self._history[-1].key = key

    def observe(self, t: float, pose: np.ndarray, key: int, degenerate: bool) -> list[int]:
        """Record the correction of ``key`` at time ``t`` (lidar pose, 4x4) and return the keys
        to pin at zero velocity now (empty when not at rest)."""
        current = _Correction(float(t), pose[:3, 3].copy(), pose[:3, :3].copy(), key, degenerate)
        self._history.append(current)
        # a key is pinned at the latest min_span after its time: older ones are decided
        while len(self._history) > 1 and self._history[1].t < t - 2.0 * self.min_span:
            self._history.popleft()
        if degenerate:
            return []
        span: list[_Correction] = []
        for past in reversed(self._history):
            if past.degenerate or not self._near(past, current):
                break
            span.append(past)
        if not span or t - span[-1].t < self.min_span:
            return []
        # the newest is settled too when its own step back spans min_span: one long interval
        # whose two ends agree (after an interval of 1 s at rest, waiting for the next
        # correction left the velocity of the newest state free, and it took the error)
        long_step = len(span) > 1 and t - span[1].t >= self.min_span
        settled = [c for c in span if not c.pinned
                   and (c.t <= t - 0.5 * self.min_span or (c is current and long_step))]
        for c in settled:
            c.pinned = True
        return sorted(c.key for c in settled)

    def _near(self, past: _Correction, current: _Correction) -> bool:
        if float(np.linalg.norm(current.position - past.position)) > self.radius:
            return False
        return float(np.linalg.norm(so3_log(past.rotation.T @ current.rotation))) <= self.max_rotation
