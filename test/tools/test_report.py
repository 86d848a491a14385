"""The report builder on hand-made run folders whose numbers are known exactly: the rows of the
thesis' tables, percentages of the static 0.1 s row, failure detection with its reasons, the
Pareto front, figures and the summary files."""
from __future__ import annotations

import csv
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from adaptive_lio_sam.config import params_from_flat, write_params_yaml
from adaptive_lio_sam.core.metrics import Trajectory, write_tum
from adaptive_lio_sam.core.static_curve import goal_check
from adaptive_lio_sam.report import (
    FailureBounds,
    ReportError,
    build_report,
    comparison_table,
    diagnose,
    load_run,
    pareto_front,
    summary_row,
    sweep_table,
)
from adaptive_lio_sam.report.format import percent_of
from adaptive_lio_sam.report.tables import curve_rows, goal_table

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
T0 = 1_700_000_000.0


def fake_run(root: Path, label: str, *, policy: str = "static", interval: float = 0.1,
             bag_s: float = 60.0, cycles: int | None = None, cycle_ms: float = 50.0,
             cpu_ms: float = 40.0, ate: float | None = 0.05, gps: float | None = 0.5,
             path_m: float = 100.0, rss_mb: float = 300.0, realtime: bool = False,
             cpu_max: float = 55.0, exit_codes: dict | None = None, resets: int = 0,
             lost: int = 0, degenerate: int = 0, stop_after_s: float | None = None,
             write_metrics: bool = True,
             rpe: tuple[float, float] | None = None, wobble: float = 0.0) -> Path:
    """A run folder as slam_run writes it, with chosen numbers. Cycles run every ``interval``
    over ``bag_s`` (or only until ``stop_after_s``); the first ``lost`` cycles had too few
    correspondences, the first ``degenerate`` were degenerate; the path is a circle of
    circumference ``path_m`` (its radius varying by ``wobble`` m, 7 times per lap: an error
    against :func:`ground_truth_circle`)."""
    run = root / "runs" / label
    (run / "logs").mkdir(parents=True)
    flat = {"interval_policy.type": policy}
    if policy == "static":
        flat["mappingProcessInterval"] = interval
    write_params_yaml(params_from_flat(flat), run / "params_effective.yaml")
    span = bag_s if stop_after_s is None else stop_after_s
    n = cycles if cycles is not None else int(round(span / interval))
    stamps = T0 + np.arange(n) * (span / n)
    angle = 2 * np.pi * (stamps - T0) / bag_s
    radius = path_m / (2 * np.pi) + wobble * np.sin(7 * angle)
    xyz = np.column_stack([radius * np.cos(angle), radius * np.sin(angle), 0 * angle])
    rows = []
    for i, (t, p) in enumerate(zip(stamps, xyz, strict=True)):
        keyframe = i % 5 == 0
        rows.append({"stamp": float(t), "wall_ms": cycle_ms, "cpu_ms": cpu_ms,
                     "interval": interval if policy == "static" else 0.1 + 1.9 * (i % 2),
                     "registration": "too_few_correspondences" if i < lost else "converged",
                     "degenerate": int(i < degenerate), "keyframe": i // 5 if keyframe else -1,
                     "x": float(p[0]), "y": float(p[1]), "z": 0.0,
                     "trPCov": 1.0 + 0.01 * i if keyframe else None,
                     "trOCov": 0.01 + 1e-4 * np.sin(i / 10) if keyframe else None})
    (run / "mapping_cycles.jsonl").write_text("".join(json.dumps(r) + "\n" for r in rows))
    write_tum(Trajectory.from_positions(stamps, xyz), run / "trajectory.tum")
    if not write_metrics:
        return run
    nodes = ("image_projection", "feature_extraction", "imu_preintegration", "map_optimization",
             "interval_policy", "bag_player")
    summary = {
        "policy": policy, "scans_received": int(bag_s * 10), "scans_processed": n,
        "scans_skipped": int(bag_s * 10) - n, "scans_dropped": 0, "drop_reasons": {},
        "mapping_cycles": n, "mapping_time_total_s": n * cycle_ms / 1e3,
        "mapping_cpu_total_s": n * cpu_ms / 1e3, "mapping_cycle_ms_median": cycle_ms,
        "mapping_cycle_ms_p95": cycle_ms, "cpu_max_percent": cpu_max, "rss_max_mb": rss_mb,
        "rss_total_max_mb": 3 * rss_mb, "keyframes": len(rows[::5]), "degenerate_cycles": 0,
        "loop_factors": 0, "gps_factors": 0, "lossless": not realtime, "interrupted": False,
        "wall_time_s": bag_s, "bag_duration_s": bag_s, "ate_rmse_m": ate,
        "path_length_m": path_m if ate is not None else None,
        "gps_error_m": {"rmse": gps} if gps is not None else None,
        "imu_failure_resets": resets,
        "rpe": {"translation_percent": rpe[0], "rotation_deg_per_m": rpe[1]} if rpe else None,
    }
    policy_rows = [{"stamp": r["stamp"], "policy": policy, "interval": r["interval"],
                    "x": float(i % 7 - 3)} for i, r in enumerate(rows[::5])]
    metrics = {
        "summary": summary,
        "per_node": {k: {"cpu_seconds": 10.0 + i, "cpu_max_percent": cpu_max, "rss_max_mb": rss_mb}
                     for i, k in enumerate(nodes)},
        "exit_codes": exit_codes or {k: 0 for k in nodes},
        "player": {"window_s": [0.0, bag_s]},
        "series": {
            "resources": {"map_optimization": [[float(t), cpu_max, rss_mb] for t in range(int(bag_s))]},
            "cycles": [{k: r[k] for k in ("stamp", "wall_ms", "cpu_ms", "interval", "trPCov",
                                          "trOCov", "keyframe", "degenerate")} for r in rows],
            "policy": policy_rows,
            "ate": [[float(t), ate] for t in stamps[::10]] if ate is not None else None,
            "gps_error": [[float(t), gps] for t in stamps[::10]] if gps is not None else None,
        },
    }
    (run / "metrics.json").write_text(json.dumps(metrics))
    return run


def ground_truth_circle(root: Path, bag_s: float = 60.0, path_m: float = 100.0) -> Path:
    """The exact circle of :func:`fake_run` at 100 Hz, as a TUM file."""
    stamps = T0 + np.arange(int(bag_s * 100) + 1) * 0.01
    angle = 2 * np.pi * (stamps - T0) / bag_s
    r = path_m / (2 * np.pi)
    path = root / "ground_truth.tum"
    write_tum(Trajectory.from_positions(stamps, np.column_stack(
        [r * np.cos(angle), r * np.sin(angle), 0 * angle])), path)
    return path


def row_of(root: Path, label: str, **kw) -> dict:
    return summary_row(load_run(root / "runs" / label), **kw)


# ------------------------------------------------------------------------------ numbers
def test_rpe_rows_show_the_difference_to_the_baseline(tmp_path: Path) -> None:
    fake_run(tmp_path, "static_0.1s", interval=0.1, rpe=(1.25, 0.0123))
    fake_run(tmp_path, "adaptive", policy="adaptive", rpe=(2.0, 0.01))
    base, ada = row_of(tmp_path, "static_0.1s"), row_of(tmp_path, "adaptive")
    assert (ada["rpe_translation_percent"], ada["rpe_rotation_deg_per_m"]) == (2.0, 0.01)
    table = comparison_table([base, ada], base)
    assert "| RPE over 10-100 m, translation (%) | 1.25 (+0.00 %) | 2.00 (+0.75 %) |" in table
    assert "| RPE over 10-100 m, rotation (deg/m) | 0.0123 (+0.0000 deg/m) | 0.0100 (-0.0023 deg/m) |" \
        in table
    # a run without ground truth has no RPE row at all
    fake_run(tmp_path, "no_gt", ate=None)
    assert "RPE" not in comparison_table([row_of(tmp_path, "no_gt")], None)


def test_percentages_are_of_the_static_01_row(tmp_path: Path) -> None:
    # the thesis' table 4.3 numbers as inputs; percentages hand-computed from them
    # (a 1 km path: the 5.21 m GPS error stays under the failure bound of 20 m)
    fake_run(tmp_path, "static_0.1s", interval=0.1, cycles=2990, cycle_ms=177.2e3 / 2990,
             rss_mb=340.3, gps=1.63, ate=None, path_m=1000.0)
    fake_run(tmp_path, "threshold", policy="threshold", cycles=1171, cycle_ms=67.6e3 / 1171,
             rss_mb=321.5, gps=5.21, ate=None, path_m=1000.0)
    base = row_of(tmp_path, "static_0.1s")
    thr = row_of(tmp_path, "threshold")
    table = comparison_table([base, thr], base)
    assert "| 1171 (39.2%) |" in table            # 100 * 1171 / 2990 = 39.16
    assert "67.6 (38.1%)" in table                # 100 * 67.6 / 177.2 = 38.15
    assert "321.5 (94.5%)" in table               # 100 * 321.5 / 340.3 = 94.48
    assert "5.210 (+3.580 m)" in table            # errors: the difference to the baseline
    assert "2990 (100.0%)" in table
    # mean processing time per cycle = consumed time / cycles
    assert thr["cycle_ms_mean"] == pytest.approx(67.6e3 / 1171)


def test_percent_of_handles_missing_and_zero() -> None:
    assert percent_of(273, 2990) == "9.1%"
    assert percent_of(None, 2990) == ""
    assert percent_of(5, 0) == ""


def test_cpu_percent_only_for_real_time_runs(tmp_path: Path) -> None:
    """Lossless replay runs flat out: its CPU % must not appear; a real-time run's does."""
    fake_run(tmp_path, "static_0.1s", cpu_max=99.0)
    fake_run(tmp_path, "static_0.5s", interval=0.5, cpu_max=87.5, realtime=True)
    rows = [row_of(tmp_path, "static_0.1s"), row_of(tmp_path, "static_0.5s")]
    assert rows[0]["cpu_max_percent_realtime"] is None
    table = sweep_table(rows)
    cpu_row = next(line for line in table.splitlines() if line.startswith("| Max CPU %"))
    assert cpu_row == "| Max CPU % (real-time runs only) | – | 87.5 |"
    # CPU seconds are reported in every mode
    assert rows[0]["cpu_s_map_optimization"] == 13.0


def test_sweep_table_sorted_by_interval_with_a_failed_column(tmp_path: Path) -> None:
    fake_run(tmp_path, "static_2.2s", interval=2.2, ate=30.0, path_m=100.0)
    fake_run(tmp_path, "static_0.1s", interval=0.1)
    fake_run(tmp_path, "static_0.5s", interval=0.5)
    rows = [row_of(tmp_path, k) for k in ("static_2.2s", "static_0.1s", "static_0.5s")]
    table = sweep_table(rows)
    lines = table.splitlines()
    assert lines[0] == "| Interval | 0.1 s | 0.5 s | 2.2 s |"
    assert [ln.split(" | ")[0] for ln in lines[2:]][:3] == [
        "| P.T./cycle mean (ms)", "| P.T./cycle median (ms)", "| Num of cycles"]
    assert "| Num of cycles | 600 | 120 | 27 |" in table     # 60 s / interval
    err = next(ln for ln in lines if ln.startswith("| Error vs ground truth"))
    assert err.endswith("| 0.050 | 0.050 | fail (30.000) |")
    assert "| Status | ok | ok | fail [1] |" in table
    # bound: max(1 m, 2 % of 100 m) = 2 m
    assert "[1] static_2.2s: ATE RMSE 30.00 m > 2.00 m" in table


# ------------------------------------------------------------------------------ failures
@pytest.mark.parametrize("kwargs, reason", [
    (dict(exit_codes={"map_optimization": 1, "image_projection": 0}),
     "map_optimization crashed (exit code 1"),
    (dict(exit_codes={"bag_player": 1}), "the bag player exited with code 1"),
    (dict(resets=5), "reset storm: 5 IMU-preintegration failure resets"),
    # 200 of 600 cycles = 33 % > 20 %
    (dict(lost=200), "lost track: 200 of 600 cycles (33 %)"),
    # poses for 20 s of a 60 s bag (the last at 19.9 s): 40.1 s without a pose > 10 s
    (dict(stop_after_s=20.0), "stopped producing poses: none for 40.1 s"),
    # GPS bound: max(5 m, 2 % of 100 m) = 5 m
    (dict(gps=12.0, ate=None), "GPS error RMSE 12.00 m > 5.00 m"),
    (dict(ate=2.5), "ATE RMSE 2.50 m > 2.00 m"),
    (dict(write_metrics=False), "the pipeline wrote no metrics"),
])
def test_a_diverged_run_fails_with_its_reason(tmp_path: Path, kwargs: dict, reason: str) -> None:
    run = load_run(fake_run(tmp_path, "static_0.1s", **kwargs))
    status, reasons = diagnose(run)
    assert status == "fail"
    assert any(reason in r for r in reasons), reasons


@pytest.mark.parametrize("kwargs", [
    dict(),
    dict(ate=1.9),            # under max(1 m, 2 % of 100 m)
    dict(ate=0.9, path_m=10.0),   # under the 1 m floor although 9 % of a 10 m path
    dict(resets=2),           # one or two resets are tolerated
    dict(lost=100),           # 100 of 600 = 17 %
    dict(cycles=3, bag_s=6.0, lost=1),   # 33 %, but one failed match of three is no divergence
    dict(degenerate=400),     # weak geometry (a corridor): a warning, not a lost track
    dict(stop_after_s=55.0),  # the last 5 s without a pose: under 10 s
    dict(gps=12.0),           # GPS with multipath far off, but the ground truth says the track is good
    dict(exit_codes={"map_optimization": -2, "interval_policy": 130}),   # stopped by SIGINT
    # saved, then the teardown alarm ended a hung teardown (nodes/base.py)
    dict(exit_codes={"image_projection": -14}),
])
def test_a_healthy_run_is_ok(tmp_path: Path, kwargs: dict) -> None:
    status, reasons = diagnose(load_run(fake_run(tmp_path, "static_0.1s", **kwargs)))
    assert (status, reasons) == ("ok", [])


def test_bounds_are_configurable(tmp_path: Path) -> None:
    run = load_run(fake_run(tmp_path, "static_0.1s", ate=0.5))
    assert diagnose(run)[0] == "ok"
    assert diagnose(run, FailureBounds(ate_floor_m=0.2, ate_path_fraction=0.0))[0] == "fail"


def test_interrupted_run_is_incomplete(tmp_path: Path) -> None:
    run_dir = fake_run(tmp_path, "adaptive", policy="adaptive")
    m = json.loads((run_dir / "metrics.json").read_text())
    m["summary"]["interrupted"] = True
    (run_dir / "metrics.json").write_text(json.dumps(m))
    assert diagnose(load_run(run_dir))[0] == "incomplete"


def test_pareto_front() -> None:
    # (cost, error): (3, 3.5) is beaten by (2, 3); a missing value is never on the front
    costs = [1.0, 2.0, 3.0, 4.0, None, 2.0]
    errors = [5.0, 3.0, 3.5, 1.0, 0.1, 3.0]
    assert pareto_front(costs, errors) == [True, True, False, True, False, True]


# ------------------------------------------------------------------------------ the report
def test_build_report_writes_tables_figures_and_summaries(tmp_path: Path) -> None:
    fake_run(tmp_path, "static_0.1s", interval=0.1, cycle_ms=60.0, ate=0.05)
    fake_run(tmp_path, "static_2s", interval=2.0, cycle_ms=80.0, ate=0.30)
    fake_run(tmp_path, "static_2.2s", interval=2.2, ate=40.0)
    fake_run(tmp_path, "adaptive", policy="adaptive", cycles=200, ate=0.08)
    fake_run(tmp_path, "threshold", policy="threshold", cycles=150, ate=0.12,
             exit_codes={"map_optimization": -11})
    report = build_report(tmp_path)
    text = report.read_text()
    assert "## Static interval sweep (thesis table 4.2)" in text
    assert "| Interval | 0.1 s | 2 s | 2.2 s |" in text
    assert "## Policies compared (thesis table 4.3)" in text
    assert "| Interval | 0.1 s (static) | 2 s (static) | threshold | adaptive |" in text
    # 200 of 600 cycles of the 0.1 s baseline
    assert "200 (33.3%)" in text
    assert "static_2.2s: ATE RMSE 40.00 m" in text
    assert "threshold: map_optimization crashed (exit code -11" in text
    # the Pareto front among the healthy runs: 2 s (cheapest), adaptive, 0.1 s (most accurate)
    verdict = text.split("## Which policy to deploy")[1].split("##")[0]
    assert [ln.split("**")[1] for ln in verdict.splitlines() if ln.startswith("- **")] == [
        "2 s (static)", "adaptive", "0.1 s (static)"]
    figures = sorted(p.name for p in (tmp_path / "figures").glob("*.png"))
    assert figures == sorted([
        "fig4_2_trPCov.png", "fig4_3_trOCov.png", "fig4_4_trOCov_rate_map.png",
        "fig4_5_4_7_interval.png", "fig4_6_sigmoid.png", "fig4_8_cpu.png", "fig4_9_memory.png",
        "fig4_10_error.png", "fig4_11_trajectories.png", "pareto_compute_vs_error.png",
        "interval_and_error_along_path.png"])
    for name in figures:
        data = (tmp_path / "figures" / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name
        assert f"](figures/{name})" in text
    with (tmp_path / "summary.csv").open() as fh:
        rows = list(csv.DictReader(fh))
    assert sorted(r["label"] for r in rows) == ["adaptive", "static_0.1s", "static_2.2s",
                                                "static_2s", "threshold"]
    assert {r["label"]: r["status"] for r in rows}["static_2.2s"] == "fail"
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["baseline"] == "static_0.1s"


def test_build_report_without_runs_is_a_clear_error(tmp_path: Path) -> None:
    with pytest.raises(ReportError, match="no runs/ folder"):
        build_report(tmp_path)


# ------------------------------------------------------------------------------ issue 11's goal
PARK = (("static_0.1s", 0.1, 898, 0.056), ("static_0.5s", 0.5, 180, 0.064),
        ("static_1s", 1.0, 90, 0.074), ("static_2s", 2.0, 45, 0.106))


def park_runs(root: Path, **policies: tuple[int, float]) -> None:
    """Issue 11's park table (90 s, 135 m) as run folders, with the given policies' cycles/ATE."""
    for label, interval, n, ate in PARK:
        fake_run(root, label, interval=interval, cycles=n, ate=ate, bag_s=90.0, path_m=135.0)
    for label, (n, ate) in policies.items():
        policy = {"recommended": "innovation"}.get(label, label.split(".")[0])
        fake_run(root, label, policy=policy, cycles=n, ate=ate, bag_s=90.0, path_m=135.0)


def test_the_goal_table_and_summary_json(tmp_path: Path) -> None:
    # budget 235 cycles: curve 0.0626728 m between 0.5 s and 0.1 s (test_static_curve.py)
    park_runs(tmp_path, budget=(235, 0.059), recommended=(150, 0.050))
    fake_run(tmp_path, "static_2.2s", interval=2.2, cycles=41, ate=30.0, bag_s=90.0, path_m=135.0)
    text = build_report(tmp_path).read_text()
    goal = text.split("(issue 11's goal)")[1].split("\n## ")[0]
    assert "| budget | 235 | 0.059 | 0.063 | -5.9 % | 1.05x | 26.2 % | no |" in goal
    # 150 cycles: curve 0.0666303 m, 24.96 % below, 0.89x the best static, 16.7 % of 898
    assert "| recommended | 150 | 0.050 | 0.067 | -25.0 % | 0.89x | 16.7 % | **yes** |" in goal
    summary = json.loads((tmp_path / "summary.json").read_text())["goal_check"]
    assert [p["label"] for p in summary["curve"]] == ["static_2s", "static_1s", "static_0.5s",
                                                       "static_0.1s"]
    assert summary["reference"] == {"label": "static_0.1s", "cycles": 898}
    rows = {r["label"]: r for r in summary["rows"]}
    assert rows["budget"]["margin_percent"] == pytest.approx(-5.860, abs=1e-3)
    assert (rows["budget"]["goal"], rows["recommended"]["goal"]) == (False, True)


def test_a_lost_static_run_is_said_in_the_goal_table(tmp_path: Path) -> None:
    park_runs(tmp_path, budget=(97, 0.05))
    shutil.rmtree(tmp_path / "runs" / "static_2s")
    fake_run(tmp_path, "static_2s", interval=2.0, cycles=45, ate=150.7, bag_s=90.0, path_m=135.0)
    rows = [row_of(tmp_path, label) for label in (*(p[0] for p in PARK), "budget")]
    assert rows[3]["status"] == "fail"      # 150.7 m > max(1 m, 2 % of 135 m)
    text = goal_table(goal_check(curve_rows(rows)), ["budget"])
    assert "Not a point of the curve: static_2s (status fail: a run that failed is no point)." in text
    # 97 cycles are now between 1 s (90) and 0.5 s (180)
    assert "| budget | 97 | 0.050 | 0.073 |" in text


def test_the_sensitivity_table_and_figure(tmp_path: Path) -> None:
    park_runs(tmp_path, budget=(235, 0.059), **{"budget.cpu_share=0.15": (120, 0.080),
                                              "budget.cpu_share=0.6": (400, 0.055)})
    grid = [{"label": "budget", "policy": "budget", "param": None, "value": None},
            {"label": "budget.cpu_share=0.15", "policy": "budget", "param": "cpu_share", "value": 0.15},
            {"label": "budget.cpu_share=0.6", "policy": "budget", "param": "cpu_share", "value": 0.6}]
    context = {"sweep": [p[0] for p in PARK], "policies": ["static_0.1s", "budget"],
               "baseline": "static_0.1s", "sensitivity": grid}
    text = build_report(tmp_path, context=context).read_text()
    table = text.split("## Sensitivity of the policies' parameters")[1].split("\n## ")[0]
    # 120 cycles between 90 (0.074) and 180 (0.064): curve 0.074 - 0.010 ln(120/90)/ln 2 = 0.06985
    assert "| budget | cpu_share | 0.15 | 120 | 0.080 | ok | 0.070 | +14.5 % | 1.43x | 13.4 % | no |" \
        in table
    assert "| budget | (as configured) |  | 235 | 0.059 | ok | 0.063 | -5.9 % |" in table
    data = (tmp_path / "figures" / "sensitivity.png").read_bytes()
    assert data.startswith(PNG_MAGIC) and len(data) > 10_000
    # the grid's runs are not columns of the policy comparison or of the CPU table
    cpu = text.split("## CPU seconds per node")[1].split("\n## ")[0]
    assert "cpu_share" not in cpu and "cpu_share" not in text.split("(thesis table 4.3)")[1][:400]


def test_the_error_along_the_path_is_after_the_ate_alignment(tmp_path: Path) -> None:
    """A run that is the ground truth moved by 5 m and turned by 0.3 rad has no error after the
    SE(3) alignment the ATE uses; the distance axis is the ground truth's travelled distance."""
    from adaptive_lio_sam.core.geometry import make_pose
    from adaptive_lio_sam.core.metrics import read_tum
    from adaptive_lio_sam.report.goal_figures import aligned_errors, distance_along

    run_dir = fake_run(tmp_path, "adaptive", policy="adaptive")
    gt = read_tum(ground_truth_circle(tmp_path))
    c, s = np.cos(0.3), np.sin(0.3)
    moved = make_pose(np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]), np.array([5.0, -2.0, 1.0]))
    traj = read_tum(run_dir / "trajectory.tum")
    write_tum(traj.transformed(moved), run_dir / "trajectory.tum")
    stamps, errors = aligned_errors(load_run(run_dir), gt)
    assert stamps.size == len(traj) and errors.max() < 1e-6
    line = Trajectory.from_positions(np.array([0.0, 1.0, 2.0, 4.0]),
                                     np.array([[0, 0, 0], [1.5, 0, 0], [3, 0, 0], [3, 4, 0]], float))
    assert distance_along(line, np.array([0.0, 1.5, 3.0, 4.0])).tolist() == [0.0, 2.25, 5.0, 7.0]
