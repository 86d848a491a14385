"""The report's tables: one summary row per run, the static sweep (thesis table 4.2) and the
policy comparison (table 4.3) in Markdown, and the Pareto front of compute vs error."""
from __future__ import annotations

from collections.abc import Iterable, Sequence
from typing import Any

import numpy as np

from ..core.static_curve import GOAL_MARGIN, GOAL_MAX_CYCLE_SHARE, GOAL_MAX_RATIO, GoalCheck
from .format import finite, fmt, percent_of
from .runs import PIPELINE_NODES, FailureBounds, RunRecord, diagnose, imu_resets, lost_cycles

__all__ = ["SUMMARY_COLUMNS", "summary_row", "pareto_front", "md_table", "present",
           "sweep_table", "comparison_table", "display_name", "percent_of", "curve_rows",
           "goal_table", "sensitivity_table"]

# --------------------------------------------------------------------------------------------
# One row per run
# --------------------------------------------------------------------------------------------
SUMMARY_COLUMNS = (
    "label", "policy", "interval_s", "mode", "status", "reasons", "notes",
    "cycles", "cycle_ms_mean", "cycle_ms_median", "cycle_ms_p95",
    "mapping_time_s", "mapping_cpu_s",
    *(f"cpu_s_{n}" for n in PIPELINE_NODES), "cpu_s_all_nodes",
    "cpu_max_percent_realtime", "rss_max_mb", "rss_total_max_mb",
    "keyframes", "loop_factors", "gps_factors", "degenerate_cycles", "lost_cycles",
    "imu_failure_resets", "scans_received", "scans_processed", "scans_dropped",
    "ate_rmse_m", "ate_percent_of_path", "rpe_translation_percent", "rpe_rotation_deg_per_m",
    "gps_rmse_m", "path_length_m",
    "wall_time_s", "bag_duration_s", "folder",
)


def _notes(run: RunRecord) -> list[str]:
    """Why an error column is empty although its reference exists."""
    s = run.summary
    notes = []
    if s.get("ate_rmse_m") is None and s.get("ground_truth_error"):
        notes.append(f"no ATE: {s['ground_truth_error']}")
    if (s.get("gps_error_m") or {}).get("rmse") is None and s.get("gps_error_reason"):
        notes.append(f"no GPS error: {s['gps_error_reason']}")
    return notes


def summary_row(run: RunRecord, bounds: FailureBounds | None = None, *,
                path_m: float | None = None, bag_end_s: float | None = None) -> dict[str, Any]:
    """The columns :data:`SUMMARY_COLUMNS` of one run (None where a value does not exist)."""
    bounds = bounds or FailureBounds()
    s = run.summary
    per_node = run.metrics.get("per_node") or {}
    status, reasons = diagnose(run, bounds, path_m=path_m, bag_end_s=bag_end_s)
    walls = np.asarray([c["wall_ms"] for c in run.cycles if c.get("wall_ms") is not None], float)
    n = s.get("mapping_cycles", len(run.cycles)) if run.metrics else len(run.cycles)
    total = s.get("mapping_time_total_s")
    cpu_nodes = {f"cpu_s_{k}": finite((per_node.get(k) or {}).get("cpu_seconds"))
                 for k in PIPELINE_NODES}
    known = [v for v in cpu_nodes.values() if v is not None]
    mode = ("real time" + (f" x{run.status['rate']:g}" if run.status.get("rate") not in (None, 1.0) else "")
            if run.realtime else "lossless")
    row: dict[str, Any] = {
        "label": run.label,
        "policy": run.policy,
        "interval_s": run.interval,
        "mode": mode,
        "status": status,
        "reasons": reasons,
        "notes": _notes(run),
        "cycles": int(n) if n is not None else None,
        "cycle_ms_mean": (1e3 * total / n) if total is not None and n else
                         (float(walls.mean()) if walls.size else None),
        "cycle_ms_median": s.get("mapping_cycle_ms_median",
                                 float(np.median(walls)) if walls.size else None),
        "cycle_ms_p95": s.get("mapping_cycle_ms_p95"),
        "mapping_time_s": total,
        "mapping_cpu_s": s.get("mapping_cpu_total_s"),
        **cpu_nodes,
        "cpu_s_all_nodes": float(sum(known)) if known else None,
        # in lossless replay the pipeline runs flat out: CPU % then measures replay speed
        "cpu_max_percent_realtime": s.get("cpu_max_percent") if run.realtime else None,
        "rss_max_mb": s.get("rss_max_mb"),
        "rss_total_max_mb": s.get("rss_total_max_mb"),
        "keyframes": s.get("keyframes"),
        "loop_factors": s.get("loop_factors"),
        "gps_factors": s.get("gps_factors"),
        "degenerate_cycles": s.get("degenerate_cycles"),
        "lost_cycles": lost_cycles(run)[0] if run.cycles else None,
        "imu_failure_resets": imu_resets(run),
        "scans_received": s.get("scans_received"),
        "scans_processed": s.get("scans_processed"),
        "scans_dropped": s.get("scans_dropped"),
        "ate_rmse_m": s.get("ate_rmse_m"),
        "ate_percent_of_path": s.get("ate_percent_of_path"),
        "rpe_translation_percent": (s.get("rpe") or {}).get("translation_percent"),
        "rpe_rotation_deg_per_m": (s.get("rpe") or {}).get("rotation_deg_per_m"),
        "gps_rmse_m": (s.get("gps_error_m") or {}).get("rmse"),
        "path_length_m": s.get("path_length_m"),
        "wall_time_s": s.get("wall_time_s", run.status.get("wall_s")),
        "bag_duration_s": s.get("bag_duration_s"),
        "folder": str(run.path),
    }
    return {k: (finite(v) if isinstance(v, float) else v) for k, v in row.items()}


# --------------------------------------------------------------------------------------------
# Tables
# --------------------------------------------------------------------------------------------
def pareto_front(costs: Sequence[float | None], errors: Sequence[float | None]) -> list[bool]:
    """True for the points no other point beats in both cost and error (both minimized; a
    point with a missing value is never on the front)."""
    pts = [(c, e) if c is not None and e is not None else None for c, e in zip(costs, errors, strict=True)]
    front = []
    for i, p in enumerate(pts):
        if p is None:
            front.append(False)
            continue
        dominated = any(q is not None and j != i and q[0] <= p[0] and q[1] <= p[1]
                        and (q[0] < p[0] or q[1] < p[1]) for j, q in enumerate(pts))
        front.append(not dominated)
    return front


def md_table(header: Sequence[str], rows: Iterable[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c).replace("|", "\\|") for c in r) + " |" for r in rows]
    return "\n".join(lines)


# (title, column, format, percentages in the comparison table)
_COMPUTE_ROWS = (
    ("P.T./cycle mean (ms)", "cycle_ms_mean", ".2f", False),
    ("P.T./cycle median (ms)", "cycle_ms_median", ".2f", False),
    ("Num of cycles", "cycles", "d", True),
    ("Consumed time (s, mapping wall)", "mapping_time_s", ".1f", True),
    ("Mapping CPU (s, sum over cycles)", "mapping_cpu_s", ".1f", True),
    ("CPU s, map_optimization process", "cpu_s_map_optimization", ".1f", True),
    ("CPU s, all pipeline nodes", "cpu_s_all_nodes", ".1f", True),
    ("Max CPU % (real-time runs only)", "cpu_max_percent_realtime", ".1f", True),
    ("Max resident memory (MB)", "rss_max_mb", ".1f", True),
)
# (title, column, format, unit of the difference to the baseline)
_ERROR_ROWS = (
    ("Error vs ground truth, ATE RMSE (m)", "ate_rmse_m", ".3f", "m"),
    ("RPE over 10-100 m, translation (%)", "rpe_translation_percent", ".2f", "%"),
    ("RPE over 10-100 m, rotation (deg/m)", "rpe_rotation_deg_per_m", ".4f", "deg/m"),
    ("Error vs GPS, RMSE (m)", "gps_rmse_m", ".3f", "m"),
)


def present(rows: Sequence[dict], key: str) -> bool:
    return any(r.get(key) is not None for r in rows)


def _failure_notes(rows: Sequence[dict]) -> tuple[dict[str, str], list[str]]:
    """Status cells (``fail [1]``) and the numbered footnotes with the reasons and notes."""
    marks, notes = {}, []
    for r in rows:
        if r["status"] != "ok":
            k = len(notes) + 1
            marks[r["label"]] = f"{r['status']} [{k}]"
            notes.append(f"[{k}] {r['label']}: " + "; ".join(r["reasons"]))
    for r in rows:
        for n in r.get("notes") or []:
            notes.append(f"{r['label']}: {n}")
    return marks, notes


def sweep_table(rows: Sequence[dict]) -> str:
    """Table 4.2: one column per static interval (ascending), the thesis' rows."""
    rows = sorted(rows, key=lambda r: (r.get("interval_s") is None, r.get("interval_s") or 0))
    marks, notes = _failure_notes(rows)
    header = ["Interval"] + [f"{r['interval_s']:g} s" if r.get("interval_s") is not None
                             else r["label"] for r in rows]
    body = []
    for title, key, spec, _ in _COMPUTE_ROWS:
        if present(rows, key):
            body.append([title] + [fmt(r.get(key), spec, missing="–") for r in rows])
    for title, key, spec, _ in _ERROR_ROWS:
        if present(rows, key):
            body.append([title] + [_with_fail(r, key, marks, spec) for r in rows])
    body.append(["Status"] + [marks.get(r["label"], "ok") for r in rows])
    return md_table(header, body) + ("\n\n" + "\n".join(f"{n}  " for n in notes) if notes else "")


def _with_fail(r: dict, key: str, marks: dict[str, str], spec: str = ".3f") -> str:
    value = fmt(r.get(key), spec, missing="–")
    if r["label"] in marks and r["status"] == "fail":
        return f"fail ({value})" if value != "–" else "fail"
    return value


def comparison_table(rows: Sequence[dict], baseline: dict | None) -> str:
    """Table 4.3: one column per configuration; counts, times and memory with their
    percentage of the baseline (the static 0.1 s run), errors with their difference to it."""
    marks, notes = _failure_notes(rows)
    header = ["Interval"] + [display_name(r) for r in rows]
    body = []
    for title, key, spec, pct in _COMPUTE_ROWS:
        if not present(rows, key):
            continue
        cells = []
        for r in rows:
            text = fmt(r.get(key), spec, missing="–")
            share = percent_of(r.get(key), baseline.get(key)) if pct and baseline else ""
            cells.append(f"{text} ({share})" if share and text != "–" else text)
        body.append([title] + cells)
    for title, key, spec, unit in _ERROR_ROWS:
        if not present(rows, key):
            continue
        cells = []
        for r in rows:
            text = _with_fail(r, key, marks, spec)
            base = baseline.get(key) if baseline else None
            if r.get(key) is not None and base is not None and "fail" not in text:
                text += f" ({r[key] - base:+{spec}} {unit})"
            cells.append(text)
        body.append([title] + cells)
    body.append(["Status"] + [marks.get(r["label"], "ok") for r in rows])
    return md_table(header, body) + ("\n\n" + "\n".join(f"{n}  " for n in notes) if notes else "")


def display_name(r: dict) -> str:
    return f"{r['interval_s']:g} s (static)" if r.get("interval_s") is not None else r["label"]


# --------------------------------------------------------------------------------------------
# Issue 11's goal check (core/static_curve.py) in the report
# --------------------------------------------------------------------------------------------
def curve_rows(rows: Sequence[dict], err_key: str = "ate_rmse_m") -> list[dict[str, Any]]:
    """Summary rows (:func:`summary_row`, ``summary.json``'s ``runs``) as the rows of
    :func:`adaptive_lio_sam.core.static_curve.goal_check`; ``err_key`` is the error compared."""
    return [{"label": r["label"], "kind": "static" if r.get("interval_s") is not None else "policy",
             "interval": r.get("interval_s"), "cycles": r.get("cycles"), "ate": r.get(err_key),
             "status": r["status"]} for r in rows]


def _goal_cells(g) -> list[str]:
    if g.margin_percent is not None:
        vs = f"{g.margin_percent:+.1f} %"
    else:
        vs = "no value"
    return [fmt(g.curve_ate, ".3f", missing="–"), vs,
            fmt(g.ratio_to_best_static, ".2f", "x", missing="–"),
            fmt(g.cycles_percent, ".1f", " %", missing="–"),
            "**yes**" if g.goal else "no" if g.status == "ok" else f"no ({g.status})"]


def goal_table(check: GoalCheck, labels: Sequence[str], err_title: str = "ATE (m)") -> str:
    """One row per configuration in ``labels`` (non-static): its cycles and error, the static
    curve at its cycles, its margin to it, its ratio to the best static run, its cycles as a
    share of the shortest static interval's and whether issue 11's goal holds."""
    ref = f"% of {check.reference[0]} cycles" if check.reference else "% of static cycles"
    header = ["configuration", "cycles", err_title, "static curve at its cycles",
              "vs curve", "x best static", ref, "goal"]
    by_label = {g.label: g for g in check.rows}
    body, notes = [], []
    for label in labels:
        g = by_label.get(label)
        if g is None:
            continue
        body.append([label, fmt(g.cycles, "d", missing="–"), fmt(g.ate, ".3f", missing="–"),
                     *_goal_cells(g)])
        notes += [f"{label}: {n}" for n in g.notes]
    c = check.curve
    lines = [md_table(header, body), "",
             f"Goal: at least {100 * GOAL_MARGIN:g} % below the static curve, at most "
             f"{GOAL_MAX_RATIO:g}x the best static error"
             + (f" ({c.best.label}, {c.best.ate:.3f})" if c.best else "")
             + f", at most {100 * GOAL_MAX_CYCLE_SHARE:g} % of the shortest interval's cycles. "
             "Curve points: " + (", ".join(f"{p.label} ({p.cycles} cycles, {p.ate:.3f})"
                                           for p in c.points) or "none") + "."]
    lines += [f"Not a point of the curve: {label} ({why})." for label, why in c.excluded]
    lines += [f"{n}." for n in notes]
    return "\n".join(lines[:2]) + "\n" + "  \n".join(lines[2:])


def sensitivity_table(check: GoalCheck, points: Sequence[dict], rows: dict[str, dict]) -> str:
    """The sensitivity grid: one row per point (``policy``, ``param``, ``value``, ``label``;
    the policy's own run with ``param`` None), with the goal check's columns."""
    by_label = {g.label: g for g in check.rows}
    body = []
    for p in points:
        g, r = by_label.get(p["label"]), rows.get(p["label"])
        if g is None or r is None:
            continue
        body.append([p["policy"], p.get("param") or "(as configured)",
                     "" if p.get("value") is None else f"{p['value']:g}" if isinstance(
                         p["value"], float) else str(p["value"]),
                     fmt(g.cycles, "d", missing="–"), fmt(g.ate, ".3f", missing="–"),
                     r["status"], *_goal_cells(g)])
    return md_table(["policy", "parameter", "value", "cycles", "error (m)", "status",
                     "static curve at its cycles", "vs curve", "x best static",
                     "% of shortest interval's cycles", "goal"], body)
