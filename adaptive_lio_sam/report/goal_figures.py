"""The figures of issue 11's question (is a policy better than every fixed interval?): the
Pareto figure (mapping cycles and mapping CPU against the error, the static sweep as a curve,
each policy as a point), the interval chosen along the path over the error along the path, and
the sensitivity of each policy's main parameters. Same conventions as :mod:`.figures`."""
from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from ..core.metrics import MetricsError, Trajectory, trajectory_errors
from ..core.static_curve import GOAL_MARGIN, GOAL_MAX_CYCLE_SHARE, GoalCheck
from .figures import _figure, _save, error_key
from .runs import RunRecord
from .tables import pareto_front

__all__ = ["plot_pareto", "plot_interval_and_error", "plot_sensitivity", "distance_along",
           "aligned_errors"]

_COSTS = (("cycles", "mapping cycles (log)"), ("mapping_cpu_s", "mapping CPU time (s, sum over cycles)"))


def _interval_text(r: dict) -> str:
    return f"{r['interval_s']:g} s"


def _static_curve_lines(ax, rows: Sequence[dict], check: GoalCheck, cost: str, err_key: str,
                        *, goal_band: bool) -> None:
    """The static sweep: every healthy static run labelled with its interval, the goal check's
    curve through its points, and (cycles panel) the goal: 10 % below it, 30 % of the cycles."""
    by_label = {r["label"]: r for r in rows}
    statics = [r for r in rows if r.get("interval_s") is not None and r["status"] == "ok"
               and r.get(cost) is not None and r.get(err_key) is not None]
    for r in statics:
        ax.scatter(r[cost], r[err_key], marker="s", s=30, color="0.35", zorder=3)
        ax.annotate(_interval_text(r), (r[cost], r[err_key]), textcoords="offset points",
                    xytext=(4, -11), fontsize=8, color="0.3")
    curve = [(by_label[p.label][cost], p.ate) for p in check.curve.points
             if p.label in by_label and by_label[p.label].get(cost) is not None]
    if curve:
        xs, ys = np.asarray(curve).T
        ax.plot(xs, ys, "-", color="0.35", lw=1.4, zorder=2, label="static interval curve")
        if goal_band:
            ax.plot(xs, (1 - GOAL_MARGIN) * ys, ":", color="tab:green", lw=1.2,
                    label=f"goal: {100 * GOAL_MARGIN:g} % below the curve")
    if goal_band and check.reference:
        ax.axvline(GOAL_MAX_CYCLE_SHARE * check.reference[1], color="tab:green", ls="--", lw=0.9,
                   label=f"goal: {100 * GOAL_MAX_CYCLE_SHARE:g} % of {check.reference[0]} cycles")


def _error_axis(ax, pts: Sequence[dict], err_key: str) -> float | None:
    """Error limits from the healthy runs (a lost run's metres must not flatten them; log when
    they span more than 20x); returns the top, or None without a healthy run."""
    ok = [r[err_key] for r in pts if r["status"] == "ok" and r[err_key] > 0]
    if not ok:
        return None
    lo, hi = 0.8 * min(ok), 1.3 * max(ok)
    if hi / lo > 20:
        ax.set_yscale("log")
    ax.set_ylim(lo if hi / lo > 20 else 0.0, hi)
    return hi


def _point(ax, x: float, err: float, top: float | None, failed: bool, text: str,
           color: Any, marker: str = "o", size: float = 45, row: int = 0) -> bool:
    """A labelled point; a failed run as a red cross, at the top edge (a triangle, its label
    ``row`` lines down) when its error is beyond the healthy runs' range; returns whether so."""
    above = failed and top is not None and err > top
    y = 0.96 * top if above else err
    ax.scatter(x, y, marker="^" if above else ("x" if failed else marker), s=size, zorder=4,
               color="tab:red" if failed else color)
    ax.annotate(text, (x, y), textcoords="offset points",
                xytext=(5, -10 - 9 * row if above else 4), fontsize=7,
                color="tab:red" if failed else "black")
    return above


def _log_cycles_axis(ax) -> None:
    from matplotlib.ticker import FuncFormatter, LogLocator, NullFormatter

    ax.set_xscale("log")
    ax.xaxis.set_major_locator(LogLocator(subs=(1.0, 2.0, 5.0)))
    ax.xaxis.set_major_formatter(FuncFormatter(lambda v, _: f"{v:g}"))
    ax.xaxis.set_minor_formatter(NullFormatter())


def plot_pareto(rows: Sequence[dict], check: GoalCheck, path: Path) -> Path | None:
    """Two panels, mapping cycles (log x) and mapping CPU time against the error: the static
    sweep as a curve (points labelled with the interval), every other configuration as a
    labelled point (its margin to the curve beside it), failed runs as red crosses off the
    curve, the Pareto-optimal healthy runs starred."""
    err_key, err_title = error_key(rows)
    margins = {g.label: g.margin_percent for g in check.rows}
    panels = [(k, t) for k, t in _COSTS
              if any(r.get(k) is not None and r.get(err_key) is not None for r in rows)]
    if not panels:
        return None
    fig, axes = _figure(len(panels), height=4.2, width=8.0)
    for ax, (cost, title) in zip(axes, panels, strict=True):
        pts = [r for r in rows if r.get(cost) is not None and r.get(err_key) is not None]
        _static_curve_lines(ax, rows, check, cost, err_key, goal_band=cost == "cycles")
        top = _error_axis(ax, pts, err_key)
        above = 0
        for r in sorted(pts, key=lambda r: r[cost]):
            failed = r["status"] != "ok"
            if r.get("interval_s") is not None and not failed:
                continue          # drawn with the curve
            text = r["label"] + (f" (fail, {r[err_key]:.3g} m)" if failed else "")
            if cost == "cycles" and margins.get(r["label"]) is not None and not failed:
                text += f" ({margins[r['label']]:+.0f} %)"
            above += _point(ax, r[cost], r[err_key], top, failed, text, "tab:blue", row=above)
        ok = [r for r in pts if r["status"] == "ok"]
        front = pareto_front([r[cost] for r in ok], [r[err_key] for r in ok])
        best = sorted((r for r, f in zip(ok, front, strict=True) if f), key=lambda r: r[cost])
        if best:
            ax.step([r[cost] for r in best], [r[err_key] for r in best], where="post",
                    color="tab:orange", lw=0.9, alpha=0.7, zorder=1)
            ax.scatter([r[cost] for r in best], [r[err_key] for r in best], marker="*", s=160,
                       facecolors="none", edgecolors="tab:orange", zorder=5, label="Pareto-optimal")
        if cost == "cycles":
            _log_cycles_axis(ax)
        ax.set(xlabel=title, ylabel=err_title)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("Compute vs error: the static sweep as a curve, each policy as a point")
    return _save(fig, path)


def distance_along(ref: Trajectory, stamps: np.ndarray) -> np.ndarray:
    """Distance travelled along ``ref`` (m from its first pose) at each of ``stamps``."""
    pos = ref.positions
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pos, axis=0), axis=1))])
    return np.interp(np.asarray(stamps, float), ref.stamps, cum)


def aligned_errors(run: RunRecord, gt: Trajectory) -> tuple[np.ndarray, np.ndarray] | None:
    """(stamps, position error) after the SE(3) alignment of the run's ATE (core.metrics)."""
    traj = run.trajectory()
    if traj is None:
        return None
    try:
        res = trajectory_errors(gt, traj).ate
    except MetricsError:
        return None
    return res.stamps, res.errors


def plot_interval_and_error(runs: Sequence[RunRecord], gt: Trajectory | None, t0: float,
                            path: Path, colors: dict[str, Any]) -> Path | None:
    """Top: the interval in effect at each mapping cycle against the distance travelled along
    the ground truth (bag time without one); bottom: the position error there (vs ground truth,
    SE(3)-aligned as the ATE; vs GPS without ground truth)."""
    series = []
    for r in runs:
        cyc = np.asarray([(c["stamp"], c["interval"]) for c in r.cycles
                          if c.get("stamp") is not None and c.get("interval") is not None],
                         float).reshape(-1, 2)
        if gt is not None:
            err = aligned_errors(r, gt)
        else:
            gps = np.asarray(r.series.get("gps_error") or [], float).reshape(-1, 2)
            err = (gps[:, 0], gps[:, 1]) if gps.shape[0] else None
        if cyc.shape[0] or err is not None:
            series.append((r, cyc, err))
    if not series:
        return None

    def x_of(stamps: np.ndarray) -> np.ndarray:
        return distance_along(gt, stamps) if gt is not None else np.asarray(stamps) - t0

    fig, axes = _figure(2, height=3.4, width=9.0)
    err_max = []
    for r, cyc, err in series:
        if cyc.shape[0]:
            axes[0].step(x_of(cyc[:, 0]), cyc[:, 1], where="post", color=colors[r.label], lw=1.1,
                         label=r.display)
        if err is not None:
            axes[1].plot(x_of(err[0]), err[1], color=colors[r.label], lw=1.1, label=r.display)
            err_max.append(float(np.max(err[1])))
    axes[0].set(ylabel="interval in effect (s, log)", title="Interval chosen along the path")
    axes[0].set_yscale("log")
    ticks = [t for t in (0.1, 0.2, 0.5, 1.0, 2.0, 5.0) if any(
        c.shape[0] and c[:, 1].min() <= t * 1.01 and t <= 1.01 * c[:, 1].max() * 2 for _, c, _ in series)]
    if ticks:
        axes[0].set_yticks(ticks, [f"{t:g}" for t in ticks])
    axes[1].set(ylabel="position error vs ground truth (m), SE3-aligned" if gt is not None
                else "error vs GPS (m)", title="Error along the path")
    if err_max and min(err_max) > 0 and max(err_max) > 20 * min(err_max):
        axes[1].set_yscale("log")       # a lost run must not flatten the others
    for ax in axes:
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3)
    axes[1].set_xlabel("distance travelled along the ground truth (m)" if gt is not None
                       else "bag time (s)")
    return _save(fig, path)


def plot_sensitivity(rows: dict[str, dict], check: GoalCheck, points: Sequence[dict],
                     path: Path) -> Path | None:
    """One panel per policy: each grid point (one parameter changed from the policy's file) in
    the cycles-vs-error plane, labelled ``parameter=value``, beside the static curve; the
    policy as configured starred, failed points as crosses."""
    all_rows = list(rows.values())
    err_key, err_title = error_key(all_rows)
    policies = list(dict.fromkeys(p["policy"] for p in points
                                  if p["label"] in rows and p.get("param") is not None))
    if not policies:
        return None
    from matplotlib import colormaps

    cmap = colormaps["tab10"]
    fig, axes = _figure(len(policies), height=4.0, width=8.0)
    for ax, policy in zip(axes, policies, strict=True):
        _static_curve_lines(ax, all_rows, check, "cycles", err_key, goal_band=True)
        mine = [p for p in points if p["policy"] == policy and p["label"] in rows]
        params = list(dict.fromkeys(p["param"] for p in mine if p.get("param")))
        drawn = [rows[p["label"]] for p in mine if rows[p["label"]].get("cycles") is not None
                 and rows[p["label"]].get(err_key) is not None]
        statics = [r for r in all_rows if r.get("interval_s") is not None
                   and r.get("cycles") is not None and r.get(err_key) is not None]
        top = _error_axis(ax, drawn + statics, err_key)
        # grid points that land on the same result (a parameter that never binds) share a label
        same: dict[tuple[int, float], list[dict]] = {}
        for p in mine:
            r = rows[p["label"]]
            if r in drawn:
                same.setdefault((r["cycles"], round(r[err_key], 9)), []).append(p)
        above = 0
        for (cycles, err), group in sorted(same.items()):
            group.sort(key=lambda p: p.get("param") is not None)     # the policy's own first
            own = group[0].get("param") is None
            failed = rows[group[0]["label"]]["status"] != "ok"
            text = " = ".join("as configured" if p.get("param") is None
                              else f"{p['param']}={p['value']}" for p in group)
            above += _point(ax, cycles, err, top, failed,
                            text + (f" (fail, {err:.3g} m)" if failed else ""),
                            "black" if own else cmap(params.index(group[0]["param"]) % 10),
                            marker="*" if own else "o", size=150 if own else 40, row=above)
        _log_cycles_axis(ax)
        ax.set(xlabel="mapping cycles (log)", ylabel=err_title,
               title=f"{policy}: one parameter at a time")
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7, loc="lower left")
    fig.suptitle("Sensitivity of each policy's main parameters")
    return _save(fig, path)
