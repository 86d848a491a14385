"""Issue 11's goal check: is a configuration Pareto-better than the static interval sweep?

The **static interval curve** is the ATE of the static runs against their number of mapping
cycles, linear in ``log(cycles)`` between neighbouring static runs. Only static runs at the
issue's intervals (:data:`GOAL_INTERVALS`: 0.1, 0.5, 1.0 and 2.0 s; whichever are present) are
points of it, and a static run that failed (lost the track, crashed: any ``status`` other than
``"ok"``) or has no ATE is no point. Several points with the same cycle count: the lowest ATE
counts. Outside the curve's cycle range it has no value.

For every non-static configuration (``kind`` ``"policy"``) :func:`goal_check` gives the curve's
ATE at its cycles, its margin ``ATE / curve - 1`` (%), its ratio to the best static ATE (the
lowest of the curve's points), its cycles as a % of the static run with the shortest interval
(the 0.1 s run), and whether the goal holds: at least :data:`GOAL_MARGIN` (10 %) below the
curve, at most :data:`GOAL_MAX_RATIO` (1.2) times the best static ATE, and at most
:data:`GOAL_MAX_CYCLE_SHARE` (30 %) of the shortest interval's cycles. A criterion that cannot be
judged (no curve value at these cycles, no static run) does not hold; ``notes`` say why.

Input rows are mappings with the keys ``label``, ``kind`` (``"static"`` / ``"policy"``),
``interval`` (s, static rows; None otherwise), ``cycles``, ``ate`` (m, None when not measured)
and ``status`` (``"ok"``, ``"fail"``, ...). ``report.tables.curve_rows`` makes them from the
evaluation report's summary rows (``summary.json``).
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

__all__ = ["GOAL_INTERVALS", "GOAL_MARGIN", "GOAL_MAX_RATIO", "GOAL_MAX_CYCLE_SHARE",
           "CurvePoint", "StaticCurve", "GoalRow", "GoalCheck", "static_curve", "goal_check"]

GOAL_INTERVALS = (0.1, 0.5, 1.0, 2.0)
GOAL_MARGIN = 0.10            # at least 10 % below the curve
GOAL_MAX_RATIO = 1.2          # never worse than 1.2x the best static interval
GOAL_MAX_CYCLE_SHARE = 0.30   # at most 30 % of the static 0.1 s cycles
_INTERVAL_TOL = 1e-9


def _number(value: Any) -> float | None:
    try:
        v = float(value)
    except (TypeError, ValueError):
        return None
    return v if math.isfinite(v) else None


@dataclass(frozen=True)
class CurvePoint:
    label: str
    interval: float
    cycles: int
    ate: float


@dataclass(frozen=True)
class StaticCurve:
    """Points sorted by cycles (one per cycle count); ``excluded``: (label, why) of the static
    rows that are no point."""

    points: tuple[CurvePoint, ...]
    excluded: tuple[tuple[str, str], ...] = ()

    @property
    def cycle_range(self) -> tuple[int, int] | None:
        return (self.points[0].cycles, self.points[-1].cycles) if self.points else None

    @property
    def best(self) -> CurvePoint | None:
        return min(self.points, key=lambda p: p.ate) if self.points else None

    def ate_at(self, cycles: float) -> float | None:
        """The curve's ATE at ``cycles`` (None outside its cycle range or without points)."""
        c = _number(cycles)
        if not self.points or c is None or c <= 0:
            return None
        lo, hi = self.cycle_range
        if c < lo or c > hi:
            return None
        for a, b in zip(self.points, self.points[1:], strict=False):
            if a.cycles <= c <= b.cycles:
                w = (math.log(c) - math.log(a.cycles)) / (math.log(b.cycles) - math.log(a.cycles))
                return a.ate + w * (b.ate - a.ate)
        return self.points[0].ate          # a single point, and c is its cycle count


def static_curve(rows: Iterable[Mapping[str, Any]],
                 intervals: Sequence[float] | None = GOAL_INTERVALS) -> StaticCurve:
    """The static interval curve of ``rows`` (see the module docstring); ``intervals=None``
    takes every static row as a point."""
    by_cycles: dict[int, CurvePoint] = {}
    excluded: list[tuple[str, str]] = []
    for r in rows:
        if r.get("kind") != "static":
            continue
        label, interval = str(r.get("label")), _number(r.get("interval"))
        if interval is None:
            excluded.append((label, "no interval"))
            continue
        if intervals is not None and not any(abs(interval - i) < _INTERVAL_TOL for i in intervals):
            continue
        cycles, ate = _number(r.get("cycles")), _number(r.get("ate"))
        if r.get("status") != "ok":
            excluded.append((label, f"status {r.get('status')}: a run that failed is no point"))
        elif ate is None:
            excluded.append((label, "no ATE"))
        elif cycles is None or cycles < 1:
            excluded.append((label, "no mapping cycles"))
        else:
            p = CurvePoint(label, interval, int(cycles), ate)
            if p.cycles not in by_cycles or p.ate < by_cycles[p.cycles].ate:
                by_cycles[p.cycles] = p
    return StaticCurve(tuple(by_cycles[c] for c in sorted(by_cycles)), tuple(excluded))


@dataclass(frozen=True)
class GoalRow:
    """The goal check of one non-static configuration (None: cannot be computed, see notes)."""

    label: str
    status: str
    cycles: int | None
    ate: float | None
    curve_ate: float | None
    margin_percent: float | None          # 100 * (ate / curve_ate - 1): negative is better
    ratio_to_best_static: float | None
    cycles_percent: float | None          # of the shortest static interval's cycles
    below_curve: bool
    within_ratio: bool
    within_cycles: bool
    notes: tuple[str, ...] = ()

    @property
    def goal(self) -> bool:
        return self.status == "ok" and self.below_curve and self.within_ratio and self.within_cycles


@dataclass(frozen=True)
class GoalCheck:
    curve: StaticCurve
    reference: tuple[str, int] | None     # (label, cycles) of the shortest static interval
    rows: tuple[GoalRow, ...] = field(default=())

    def row(self, label: str) -> GoalRow:
        return next(r for r in self.rows if r.label == label)


def _reference(rows: Sequence[Mapping[str, Any]]) -> tuple[str, int] | None:
    statics = [(_number(r.get("interval")), str(r.get("label")), _number(r.get("cycles")))
               for r in rows if r.get("kind") == "static"]
    statics = [s for s in statics if s[0] is not None and s[2] is not None and s[2] > 0]
    if not statics:
        return None
    _, label, cycles = min(statics)
    return label, int(cycles)


def goal_check(rows: Iterable[Mapping[str, Any]], *,
               intervals: Sequence[float] | None = GOAL_INTERVALS, margin: float = GOAL_MARGIN,
               max_ratio: float = GOAL_MAX_RATIO,
               max_cycle_share: float = GOAL_MAX_CYCLE_SHARE) -> GoalCheck:
    """Issue 11's goal for every non-static row of ``rows`` (module docstring)."""
    rows = list(rows)
    curve = static_curve(rows, intervals)
    ref = _reference(rows)      # the shortest interval's cycles count even if that run failed
    best = curve.best
    out = []
    for r in rows:
        if r.get("kind") == "static":
            continue
        label, status = str(r.get("label")), str(r.get("status"))
        cycles, ate = _number(r.get("cycles")), _number(r.get("ate"))
        notes = []
        if status != "ok":
            notes.append(f"status {status}")
        curve_ate = curve.ate_at(cycles) if cycles is not None else None
        if curve_ate is None:
            rng = curve.cycle_range
            notes.append(f"{cycles:.0f} cycles are outside the static curve's range "
                         f"{rng[0]}-{rng[1]}: no curve value" if rng and cycles is not None else
                         "no static curve value (no usable static run or no cycle count)")
        if ate is None:
            notes.append("no ATE")
        margin_pct = 100.0 * (ate / curve_ate - 1.0) if ate is not None and curve_ate else None
        ratio = ate / best.ate if ate is not None and best is not None and best.ate > 0 else None
        if best is None:
            notes.append("no usable static run: no best static ATE")
        share = 100.0 * cycles / ref[1] if cycles is not None and ref else None
        if ref is None:
            notes.append("no static run: no cycle share")
        out.append(GoalRow(
            label, status, int(cycles) if cycles is not None else None, ate, curve_ate,
            margin_pct, ratio, share,
            below_curve=margin_pct is not None and margin_pct <= -100.0 * margin + 1e-9,
            within_ratio=ratio is not None and ratio <= max_ratio + 1e-12,
            within_cycles=share is not None and share <= 100.0 * max_cycle_share + 1e-9,
            notes=tuple(notes)))
    return GoalCheck(curve, ref, tuple(out))
