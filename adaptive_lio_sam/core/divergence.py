"""Has the track been lost? Evidence from the mapping cycles and the GPS innovations.

A LIO pipeline that lost its track still publishes poses and exits 0; this says when it happened
and why. Two kinds of evidence, each a rule over a short window:

- ``registration``: in the last ``window`` mapping cycles, at least ``bad_share`` of them ended
  without an estimate (too few features or correspondences: the prediction was kept);
- ``gps``: ``gps_count`` fixes in a row, spanning at least ``gps_span_s`` seconds, disagree with
  the track: the innovation gate of ``core.gps`` refused them (their innovation is implausible for
  the pose's own uncertainty), or they are more than ``gps_bound`` metres off horizontally; or
  the GPS gate had to re-anchor the track. (With the metre bound alone a track 4-6 m off for
  13 s, every fix refused at chi2 10-22, went unreported: a stress-unit run at 1.76 m ATE.)
  The span keeps a multipath burst (a few seconds of fixes off by 10-20 m while the track is
  fine) from reading as a lost track; a lost track keeps disagreeing. Fixes the gate refused as
  ``multipath`` (the refused fixes are scattered: they do not agree on one offset from the track,
  so GPS, not the track, is in doubt) keep a run going but never fire it: the track is lost on
  the GPS evidence only once the disagreeing fixes agree with each other.

The first rule that fires marks the track as lost at that stamp; every later firing is kept as
an event too (a run can be lost, re-anchored by GPS, and lost again).

The GPS gate moving its datum (``datum_shift``: before any GPS factor the first fixes agreed on
one offset from the track, so the datum fix was off) ends a run of disagreeing fixes and is a
warning (``gps_datum``), not a loss.

A window where at least ``bad_share`` of the cycles were degenerate is a warning
(``weak_geometry``), not a loss: in a hedge corridor or an open field most cycles are degenerate
while the track holds to centimetres across the weak direction (and may drift along it), so it
says where scan matching could not see, and the run is not marked lost for it.
"""
from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

__all__ = ["DivergenceMonitor", "DivergenceEvent", "BAD_REGISTRATION", "WARNING_RULES"]

BAD_REGISTRATION = ("too_few_features", "too_few_correspondences")
WARNING_RULES = ("weak_geometry", "gps_datum")


@dataclass
class DivergenceEvent:
    stamp: float
    rule: str         # registration | gps | gps_reanchor (losses) | weak_geometry | gps_datum (warnings)
    evidence: str     # one sentence with the numbers


@dataclass
class DivergenceMonitor:
    window: int = 10
    bad_share: float = 0.5
    gps_bound: float = 10.0
    gps_count: int = 3
    gps_span_s: float = 10.0
    events: list[DivergenceEvent] = field(default_factory=list)
    _cycles: deque = field(default_factory=deque, repr=False)
    _gps_run: int = field(default=0, repr=False)
    _gps_norms: list = field(default_factory=list, repr=False)
    _gps_since: float | None = field(default=None, repr=False)
    _active: set = field(default_factory=set, repr=False)
    start_stamp: float | None = None
    n_cycles: int = 0
    n_bad_cycles: int = 0
    n_degenerate_cycles: int = 0

    @property
    def losses(self) -> list[DivergenceEvent]:
        return [e for e in self.events if e.rule not in WARNING_RULES]

    @property
    def lost(self) -> bool:
        return bool(self.losses)

    @property
    def lost_at(self) -> float | None:
        losses = self.losses
        return losses[0].stamp if losses else None

    def _fire(self, stamp: float, rule: str, evidence: str) -> DivergenceEvent | None:
        if rule in self._active:  # already firing: one event per episode
            return None
        self._active.add(rule)
        ev = DivergenceEvent(stamp=stamp, rule=rule, evidence=evidence)
        self.events.append(ev)
        return ev

    def add_cycle(self, stamp: float, status: str, degenerate: bool) -> DivergenceEvent | None:
        """One mapping cycle's registration outcome; returns a new event, if any."""
        if self.start_stamp is None:
            self.start_stamp = stamp
        if status == "first_scan":
            return None
        self.n_cycles += 1
        failed = status in BAD_REGISTRATION
        self.n_bad_cycles += int(failed)
        self.n_degenerate_cycles += int(bool(degenerate))
        self._cycles.append((stamp, failed, bool(degenerate)))
        while len(self._cycles) > self.window:
            self._cycles.popleft()
        if len(self._cycles) < self.window:
            return None
        n_fail = sum(c[1] for c in self._cycles)
        n_deg = sum(c[2] for c in self._cycles)
        since = self._cycles[0][0]
        event = None
        if n_fail >= self.bad_share * self.window:
            event = self._fire(stamp, "registration",
                               f"{n_fail} of the last {self.window} mapping cycles failed "
                               f"(without enough features or correspondences; {n_deg} "
                               f"degenerate) since {since:.2f}")
        else:
            self._active.discard("registration")
        if n_deg >= self.bad_share * self.window:
            warning = self._fire(stamp, "weak_geometry",
                                 f"{n_deg} of the last {self.window} mapping cycles were "
                                 f"degenerate since {since:.2f}: scan matching cannot see some "
                                 "direction here, the track may drift along it")
            event = event or warning
        else:
            self._active.discard("weak_geometry")
        return event

    def add_gps(self, stamp: float, innovation: np.ndarray, reason: str) -> DivergenceEvent | None:
        """One GPS decision (innovation m, the gate's reason); returns a new event, if any."""
        if reason == "reanchor":
            self._gps_run = 0
            self._gps_norms = []
            self._active.discard("gps")
            self._active.discard("gps_reanchor")
            return self._fire(stamp, "gps_reanchor",
                              f"GPS disagreed for the gate's whole patience; re-anchored by "
                              f"{float(np.linalg.norm(innovation[:2])):.1f} m")
        norm = float(np.linalg.norm(np.asarray(innovation, dtype=float)[:2]))
        if reason == "datum_shift":  # the refusals were the datum's error, not the track's
            self._gps_run = 0
            self._gps_norms = []
            self._active.discard("gps_datum")
            return self._fire(stamp, "gps_datum", f"the first GPS fixes agree on one offset from "
                              f"the track ({norm:.1f} m): the datum fix was off, moved by it")
        if norm <= self.gps_bound and reason not in ("innovation", "multipath"):
            self._gps_run = 0
            self._gps_norms = []
            self._active.discard("gps")
            return None
        if self._gps_run == 0:
            self._gps_since = stamp
        self._gps_run += 1
        self._gps_norms.append(norm)
        span = stamp - self._gps_since
        if self._gps_run < self.gps_count or span < self.gps_span_s or reason == "multipath":
            return None
        return self._fire(stamp, "gps", f"{self._gps_run} GPS fixes in a row over {span:.1f} s "
                          f"disagree with the track by {min(self._gps_norms):.1f}-"
                          f"{max(self._gps_norms):.1f} m (refused by the innovation gate or "
                          f"beyond {self.gps_bound:g} m)")

    def summary(self) -> dict:
        return {
            "track_lost": self.lost,
            "lost_at": self.lost_at,
            "lost_after_s": (self.lost_at - self.start_stamp)
            if self.lost and self.start_stamp is not None else None,
            "evidence": self.losses[0].evidence if self.lost else None,
            "events": [{"stamp": e.stamp, "rule": e.rule, "evidence": e.evidence}
                       for e in self.events[:50]],
            "bad_registration_cycles": self.n_bad_cycles,
            "degenerate_cycles": self.n_degenerate_cycles,
            "cycles": self.n_cycles,
        }
