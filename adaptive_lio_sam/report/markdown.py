"""report.md, summary.csv and summary.json of an evaluation folder (the thesis' tables 4.2 /
4.3, figures 4.2-4.11, a compute-vs-error plot), from its run folders (``<out>/runs/<label>/``)
and ``<out>/evaluation.json``, the context slam_evaluate records. A folder without
``evaluation.json`` works too: every ``runs/*/`` is read, static runs form the sweep and the
static run with the shortest interval is the baseline."""
from __future__ import annotations

import csv
import json
import time
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

from ..config import Params, flatten_params
from ..core.static_curve import GoalCheck, goal_check
from .figures import (
    colors_of,
    error_key,
    plot_covariance,
    plot_cpu,
    plot_error,
    plot_intervals,
    plot_memory,
    plot_orientation_rate_map,
    plot_sigmoid,
    plot_trajectories,
)
from .format import fmt, percent_of
from .goal_figures import plot_interval_and_error, plot_pareto, plot_sensitivity
from .runs import (
    LOCATION_PARAMS,
    PIPELINE_NODES,
    FailureBounds,
    ReportError,
    RunRecord,
    bag_end_stamp,
    choose_groups,
    ground_truth,
    jsonable,
    load_context,
    load_runs,
    machine_info,
    reference_path_length,
)
from .tables import (
    SUMMARY_COLUMNS,
    comparison_table,
    curve_rows,
    display_name,
    goal_table,
    md_table,
    pareto_front,
    sensitivity_table,
    summary_row,
    sweep_table,
)

__all__ = ["build_report"]

# --------------------------------------------------------------------------------------------
# The report
# --------------------------------------------------------------------------------------------
def _param_differences(runs: Sequence[RunRecord]) -> tuple[list[str], dict[str, Any]]:
    """Parameter names whose values differ between runs, and the common values that differ
    from the built-in defaults."""
    flats = [{k: v for k, v in r.params.items() if k not in LOCATION_PARAMS} for r in runs if r.params]
    if not flats:
        return [], {}
    keys = sorted(set().union(*flats))
    differing = [k for k in keys if len({json.dumps(f.get(k), sort_keys=True) for f in flats}) > 1]
    defaults = flatten_params(Params())
    common = {k: flats[0].get(k) for k in keys if k not in differing
              and json.dumps(flats[0].get(k)) != json.dumps(defaults.get(k))}
    return differing, common


def _bag_section(context: dict[str, Any], path_m: float | None, path_src: str) -> list[str]:
    bag = context.get("bag") or {}
    if not bag:
        return ["No bag summary recorded (report built without slam_evaluate's evaluation.json)."]
    lines = [md_table(["bag", "storage", "duration (s)", "messages", "path length (m)"],
                       [[f"`{bag.get('path')}`", bag.get("storage", "?"),
                         fmt(bag.get("duration_s"), ".1f", missing="–"), bag.get("message_count", "?"),
                         (f"{path_m:.1f} ({path_src})" if path_m else "–")]])]
    topics = bag.get("topics") or []
    if topics:
        lines += ["", md_table(["topic", "type", "messages", "rate (Hz)"],
                                [[t["name"], t["type"], t["count"], fmt(t.get("rate_hz"), ".1f", missing="–")]
                                 for t in topics])]
    if context.get("ground_truth"):
        lines += ["", f"Ground truth: `{context['ground_truth']}`."]
    if context.get("layered_params"):
        lines += ["", "Bag parameters layered automatically after the user's: "
                  + ", ".join(f"`{p}`" for p in context["layered_params"]) + "."]
    return lines


def _machine_section(machine: dict[str, Any]) -> list[str]:
    v = machine.get("versions") or {}
    return [md_table(["CPU", "cores", "memory (GB)", "OS"],
                      [[machine.get("cpu", "?"), machine.get("cores", "?"),
                        fmt(machine.get("memory_gb"), ".1f", missing="–"), machine.get("os", "?")]]),
            "", "Versions: " + ", ".join(f"{k} {val}" for k, val in v.items() if val) + "."]


def _verdict(rows: Sequence[dict], baseline: dict | None) -> list[str]:
    err_key, err_title = error_key(rows)
    ok = [r for r in rows if r["status"] == "ok"]
    front = pareto_front([r.get("mapping_cpu_s") for r in ok], [r.get(err_key) for r in ok])
    best = sorted((r for r, f in zip(ok, front, strict=True) if f), key=lambda r: r["mapping_cpu_s"])
    failed = [r for r in rows if r["status"] == "fail"]
    lines = []
    if best:
        lines.append("Pareto-optimal configurations (no other run is both cheaper and more "
                     f"accurate; cost = mapping CPU time, error = {err_title}):")
        lines.append("")
        for r in best:
            share = percent_of(r["mapping_cpu_s"], baseline.get("mapping_cpu_s")) if baseline else ""
            lines.append(f"- **{display_name(r)}**: {r['mapping_cpu_s']:.1f} s CPU"
                         + (f" ({share} of {baseline['label']})" if share else "")
                         + f", error {r[err_key]:.3f} m")
        lines.append("")
        lines.append("Deploy the cheapest of these whose error your application accepts.")
    else:
        lines.append("No configuration finished without failing and with both a cost and an "
                     "error: nothing to recommend.")
    if failed:
        lines.append("")
        lines.append("Failed (reasons under the tables): " + ", ".join(
            f"{r['label']} ({r['reasons'][0].split(':')[0]})" for r in failed) + ".")
    return lines


def _goal_json(check: GoalCheck, err_key: str) -> dict[str, Any]:
    """summary.json's ``goal_check``: the curve, the reference and one entry per configuration."""
    return {"error": err_key,
            "curve": [asdict(p) for p in check.curve.points],
            "excluded": [{"label": label, "why": why} for label, why in check.curve.excluded],
            "reference": dict(zip(("label", "cycles"), check.reference, strict=True))
            if check.reference else None,
            "rows": [{**asdict(g), "goal": g.goal} for g in check.rows]}


def build_report(out_dir: str | Path, runs: Sequence[RunRecord] | None = None, *,
                 context: dict[str, Any] | None = None,
                 bounds: FailureBounds | None = None) -> Path:
    """Write ``report.md``, ``summary.csv``, ``summary.json`` and ``figures/*.png`` in
    ``out_dir`` from ``runs`` (default: every ``out_dir/runs/*``); returns report.md's path.

    ``context`` (default ``out_dir/evaluation.json``) names the sweep, the comparison and the
    baseline and holds the bag and machine summaries."""
    bounds = bounds or FailureBounds()
    out = Path(out_dir)
    context = load_context(out) if context is None else context
    if runs is None:
        labels = [r["label"] for r in context.get("runs", [])] or None
        runs = load_runs(out, labels)
    if not runs:
        raise ReportError(f"no run folders in {out / 'runs'}: nothing to report")
    sweep, comparison, baseline = choose_groups(runs, context)
    path_m, path_src = reference_path_length(runs, baseline)
    rows = {r.label: summary_row(r, bounds, path_m=path_m, bag_end_s=bag_end_stamp(r, context))
            for r in runs}
    base_row = rows.get(baseline.label) if baseline else None
    # the sensitivity grid (slam_evaluate --sensitivity): its runs get their own table / figure
    grid = [p for p in context.get("sensitivity") or [] if p.get("label") in rows]
    grid_labels = {p["label"] for p in grid if p.get("param") is not None}
    main_runs = [r for r in runs if r.label not in grid_labels]

    # summary.csv / summary.json: every run
    all_rows = [rows[r.label] for r in runs]
    err_key, err_title = error_key(all_rows)
    check = goal_check(curve_rows(all_rows, err_key))
    with (out / "summary.csv").open("w", newline="") as fh:
        w = csv.DictWriter(fh, fieldnames=SUMMARY_COLUMNS)
        w.writeheader()
        for row in all_rows:
            w.writerow({**row, "reasons": "; ".join(row["reasons"]), "notes": "; ".join(row["notes"])})
    (out / "summary.json").write_text(json.dumps(jsonable(
        {"baseline": baseline.label if baseline else None, "bounds": asdict(bounds),
         "path_length_m": path_m, "path_length_source": path_src, "runs": all_rows,
         "goal_check": _goal_json(check, err_key)}), indent=2))

    # figures
    fig_dir = out / "figures"
    fig_dir.mkdir(exist_ok=True)
    for old in fig_dir.glob("*.png"):
        old.unlink()
    colors = colors_of(runs)
    starts = [r.cycles[0]["stamp"] for r in runs if r.cycles]
    t0 = (context.get("bag") or {}).get("start_s") or (min(starts) if starts else 0.0)
    gt = ground_truth(runs, context)
    method_runs = comparison or list(runs)
    cov_runs = sweep or list(runs)
    adaptive = next((r for r in runs if r.policy == "adaptive"), None) or next(
        (r for r in runs if r.policy == "budget"
         and r.params.get("interval_policy.budget.wrapped") == "adaptive"), None)
    figures: list[tuple[str, Path | None]] = [
        ("Trace of the position covariance by interval (fig. 4.2)",
         plot_covariance(cov_runs, "trPCov", t0, fig_dir / "fig4_2_trPCov.png", colors)),
        ("Trace of the orientation covariance by interval (fig. 4.3)",
         plot_covariance(cov_runs, "trOCov", t0, fig_dir / "fig4_3_trOCov.png", colors)),
        ("Rate of trOCov along the path (fig. 4.4)",
         plot_orientation_rate_map(baseline or runs[0], fig_dir / "fig4_4_trOCov_rate_map.png")),
        ("Interval over time, threshold / adaptive / budget (figs. 4.5, 4.7)",
         plot_intervals(method_runs, t0, fig_dir / "fig4_5_4_7_interval.png", colors)),
        ("Adaptive interval function (fig. 4.6)",
         plot_sigmoid(adaptive, fig_dir / "fig4_6_sigmoid.png") if adaptive else None),
        ("CPU by method (fig. 4.8)", plot_cpu(method_runs, t0, fig_dir / "fig4_8_cpu.png", colors)),
        ("Memory by method (fig. 4.9)", plot_memory(method_runs, fig_dir / "fig4_9_memory.png", colors)),
        ("Error by method (fig. 4.10)", plot_error(method_runs, t0, fig_dir / "fig4_10_error.png", colors)),
        ("Paths of every method (fig. 4.11)",
         plot_trajectories(method_runs, gt, fig_dir / "fig4_11_trajectories.png", colors)),
        ("Compute vs error: the static sweep as a curve, each policy as a point",
         plot_pareto([rows[r.label] for r in main_runs], check,
                     fig_dir / "pareto_compute_vs_error.png")),
        ("Interval chosen along the path over the error along the path",
         plot_interval_and_error(method_runs, gt, t0, fig_dir / "interval_and_error_along_path.png",
                                 colors)),
    ]
    if grid:
        figures.append(("Sensitivity of each policy's main parameters",
                        plot_sensitivity(rows, check, grid, fig_dir / "sensitivity.png")))

    # report.md
    realtime = any(r.realtime for r in runs)
    lossless = any(not r.realtime for r in runs)
    bag_name = Path((context.get("bag") or {}).get("path") or out.name).name
    md: list[str] = [f"# Evaluation: {bag_name}", ""]
    md.append(f"Generated {time.strftime('%Y-%m-%d %H:%M:%S')}"
              + (f" by `{' '.join(context['command'])}`" if context.get("command") else "") + ".")
    md.append("")
    if lossless:
        md.append("Replay: **lossless** (the player waits for the pipeline, so no scan is dropped "
                  "and the results do not depend on machine load). The pipeline then runs flat out, "
                  "so CPU % says nothing about load and is not reported; CPU seconds are."
                  + (" Some runs are real-time." if realtime else ""))
    else:
        md.append("Replay: **real time** (the thesis' setting): results depend on this machine's "
                  "speed and load; CPU % is the measured maximum of map_optimization.")
    md += ["", "## Which policy to deploy", ""] + _verdict([rows[r.label] for r in method_runs]
                                                            + [rows[r.label] for r in sweep
                                                               if r not in method_runs],
                                                            base_row)
    policy_labels = [r.label for r in method_runs if r.interval is None]
    md += ["", "## Better than every fixed interval? (issue 11's goal)", ""]
    md += [goal_table(check, policy_labels, err_title) if policy_labels
           else "No non-static configuration compared."]
    if grid:
        md += ["", "## Sensitivity of the policies' parameters", "",
               "Each policy as configured, and with one main parameter at a time changed "
               "(slam_evaluate --sensitivity); the goal columns as above.", "",
               sensitivity_table(check, grid, rows)]
    md += ["", "## Bag", ""] + _bag_section(context, path_m, path_src)
    if sweep:
        md += ["", "## Static interval sweep (thesis table 4.2)", "",
               "P.T. = processing time of one mapping cycle (wall). Consumed time = their sum. "
               "Memory = max resident set of map_optimization.", "",
               sweep_table([rows[r.label] for r in sweep])]
    if comparison:
        md += ["", "## Policies compared (thesis table 4.3)", "",
               f"Percentages are of the baseline **{display_name(base_row)}**; errors show their "
               "difference to it." if base_row else "No static baseline run: no percentages.", "",
               comparison_table([rows[r.label] for r in comparison], base_row)]
        if base_row and base_row["status"] != "ok":
            md += ["", f"Note: the baseline {base_row['label']} itself did not finish cleanly "
                       f"({base_row['status']}): the percentages compare against a broken run."]
    md += ["", "## CPU seconds per node", "",
           "User + system CPU time of each node process over the whole run (start-up included), "
           "in every replay mode.", "",
           md_table(["node"] + [r.label for r in main_runs],
                     [[n] + [fmt(rows[r.label].get(f"cpu_s_{n}"), ".1f", missing="–")
                             for r in main_runs] for n in PIPELINE_NODES])]
    md += ["", "## When a run counts as failed", ""] + [f"- {b}" for b in bounds.describe()]
    md += [f"- path length used for the bounds: {path_m:.1f} m ({path_src})" if path_m else
           "- no path length: error bounds use their floors"]
    md += ["", "## Figures", ""]
    for title, fpath in figures:
        if fpath is not None:
            md += [f"### {title}", "", f"![{title}](figures/{fpath.name})", ""]
        else:
            md += [f"### {title}", "", "_No data for this figure in these runs._", ""]
    md += ["## Runs", "",
           "Trajectories are TUM files (evo: `evo_ape tum <ground_truth> "
           "runs/<label>/trajectory.tum -va`).", "",
           md_table(["run", "policy", "mode", "status", "trajectory", "metrics", "parameters"],
                     [[r.label, r.policy, rows[r.label]["mode"], rows[r.label]["status"],
                       f"[trajectory.tum](runs/{r.label}/trajectory.tum)",
                       f"[metrics.json](runs/{r.label}/metrics.json)",
                       f"[params_effective.yaml](runs/{r.label}/params_effective.yaml)"]
                      for r in runs]),
           "", "All rows: [summary.csv](summary.csv), [summary.json](summary.json)."]
    differing, common = _param_differences(main_runs)
    md += ["", "## Parameters", ""]
    if differing:
        md += ["Parameters that differ between runs"
               + (" (the sensitivity grid's: its table's parameter column)" if grid else "") + ":", "",
               md_table(["parameter"] + [r.label for r in main_runs],
                         [[k] + [json.dumps(r.params.get(k)) for r in main_runs] for k in differing])]
    if common:
        md += ["", "Common to every run and different from the built-in defaults:", "",
               md_table(["parameter", "value"], [[k, json.dumps(v)] for k, v in common.items()])]
    md += ["", "## Machine", ""] + _machine_section(context.get("machine") or machine_info())
    if not context.get("machine"):
        md.append("(The machine building the report; the runs' machine was not recorded.)")
    report = out / "report.md"
    report.write_text("\n".join(md) + "\n")
    return report
