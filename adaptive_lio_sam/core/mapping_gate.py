"""The mapping gate: the one place that decides whether a scan starts a mapping cycle.

LIO-SAM runs a cycle when ``t_scan - t_last_cycle >= mappingProcessInterval``. The interval
comes from outside (the interval policy node; until its first message, the policy's start
value); the gate never computes a policy.
"""
from __future__ import annotations

__all__ = ["MappingGate"]


class MappingGate:
    """``tolerance`` absorbs stamp jitter: a 10 Hz lidar whose stamps are 99.9 ms apart must still
    be mapped every scan at a 0.1 s interval (LIO-SAM's exact comparison would skip every other
    one)."""

    def __init__(self, initial_interval: float, *, tolerance: float = 0.01) -> None:
        if not initial_interval > 0:
            raise ValueError(f"the mapping interval must be > 0 s, got {initial_interval}")
        self.interval = float(initial_interval)
        self.tolerance = float(tolerance)
        self._last_ns: int | None = None
        self.n_open = 0
        self.n_closed = 0

    def set_interval(self, interval: float) -> bool:
        """Apply an interval from the policy; rejects non-positive or non-finite values."""
        if not (interval > 0 and interval < float("inf")):
            return False
        self.interval = float(interval)
        return True

    def should_run(self, stamp_ns: int) -> bool:
        """True when the scan at ``stamp_ns`` starts a cycle (and records it as the last one)."""
        if self._last_ns is not None:
            elapsed = (stamp_ns - self._last_ns) * 1e-9
            if elapsed < 0:
                # time went backwards (a bag restarted in a loop): start over
                self._last_ns = None
            elif elapsed + self.tolerance < self.interval:
                self.n_closed += 1
                return False
        self._last_ns = stamp_ns
        self.n_open += 1
        return True
