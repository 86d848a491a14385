"""slam_evaluate end to end on the tiny synthetic bag (two real lossless pipeline runs, static
0.1 s and 2.0 s; four offline runs with a sensitivity grid point), resuming, the sensitivity
grid's plan, and its answers to bad input."""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from adaptive_lio_sam.config import default_config_dir
from adaptive_lio_sam.report import build_report
from adaptive_lio_sam.runner.evaluate_plan import finished, plan_sensitivity
from adaptive_lio_sam.tools.evaluate import main, parse_policies, parse_sweep, plan_runs

PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
ARGS = ("--policies", "static:0.1,static:2.0", "--sweep", "0.1,2")


def slam_evaluate(bag: Path, out: Path, *args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "adaptive_lio_sam.tools.evaluate", str(bag),
                           "--out", str(out), *args], capture_output=True, text=True,
                          timeout=300, env=dict(os.environ))


@pytest.fixture(scope="module")
def evaluation(tiny_bag, tmp_path_factory):
    out = tmp_path_factory.mktemp("evaluation")
    proc = slam_evaluate(tiny_bag.path, out, *ARGS)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return tiny_bag, out, proc


# ------------------------------------------------------------------------------ real runs
@pytest.mark.ros
@pytest.mark.slow
def test_one_progress_line_per_run_and_the_bag_parameters_layered(evaluation) -> None:
    bag, out, proc = evaluation
    lines = proc.stdout.splitlines()
    progress = [ln for ln in lines if ln.startswith("[")]
    assert len(progress) == 2, proc.stdout
    assert " 1/2 static_0.1s" in progress[0] and " 2/2 static_2s" in progress[1]
    assert "ETA" in progress[0]        # the last run has nothing left to estimate
    assert any(f"layering {bag.path / 'sim_params.yaml'}" in ln for ln in lines)
    context = json.loads((out / "evaluation.json").read_text())
    assert context["layered_params"] == [str(bag.path / "sim_params.yaml")]
    assert context["baseline"] == "static_0.1s"


@pytest.mark.ros
@pytest.mark.slow
def test_the_interval_gates_the_mapping_cycles(evaluation) -> None:
    """The physical meaning of the sweep: 10 Hz scans pass a 0.1 s gate every time, and a
    2.0 s gate lets no two cycles closer than 2.0 s of bag time."""
    _, out, _ = evaluation
    rows = {r["label"]: r for r in json.loads((out / "summary.json").read_text())["runs"]}
    fast, slow = rows["static_0.1s"], rows["static_2s"]
    assert fast["status"] == slow["status"] == "ok", (fast["reasons"], slow["reasons"])
    assert fast["cycles"] == fast["scans_received"]
    stamps = [json.loads(ln)["stamp"] for ln in
              (out / "runs" / "static_2s" / "mapping_cycles.jsonl").read_text().splitlines()]
    assert len(stamps) >= 2 and np.diff(stamps).min() >= 2.0 - 1e-6
    assert slow["mapping_time_s"] < fast["mapping_time_s"]
    # a healthy 0.1 s run on this bag stays within 10 cm of the truth (measured 2-3 cm)
    assert fast["ate_rmse_m"] < 0.10


@pytest.mark.ros
@pytest.mark.slow
def test_report_tables_percentages_and_figures(evaluation) -> None:
    _, out, _ = evaluation
    text = (out / "report.md").read_text()
    rows = {r["label"]: r for r in json.loads((out / "summary.json").read_text())["runs"]}
    n01, n2 = rows["static_0.1s"]["cycles"], rows["static_2s"]["cycles"]
    assert "| Interval | 0.1 s | 2 s |" in text                       # table 4.2
    table43 = text.split("(thesis table 4.3)")[1]
    assert "| Interval | 0.1 s (static) | 2 s (static) |" in table43
    assert f"| Num of cycles | {n01} (100.0%) | {n2} ({100 * n2 / n01:.1f}%) |" in table43
    assert "CPU s, all pipeline nodes" in text and "Max CPU %" not in text   # lossless
    figures = list((out / "figures").glob("*.png"))
    assert len(figures) >= 8
    for f in figures:
        data = f.read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, f.name
    assert not list((out / "runs").glob("*/*.pcd"))     # maps are dropped unless --keep-maps
    for label in ("static_0.1s", "static_2s"):
        assert (out / "runs" / label / "trajectory.tum").stat().st_size > 0
    csv_lines = (out / "summary.csv").read_text().splitlines()
    assert len(csv_lines) == 3 and csv_lines[0].startswith("label,policy,interval_s")


@pytest.mark.ros
@pytest.mark.slow
def test_rerun_reuses_finished_runs(evaluation) -> None:
    bag, out, _ = evaluation
    before = {p: p.stat().st_mtime_ns for p in (out / "runs").glob("*/metrics.json")}
    proc = slam_evaluate(bag.path, out, *ARGS)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.count(" reused: ") == 2
    assert {p: p.stat().st_mtime_ns for p in before} == before


@pytest.mark.ros
@pytest.mark.slow
def test_rerun_with_other_parameters_is_refused(evaluation) -> None:
    bag, out, _ = evaluation
    proc = slam_evaluate(bag.path, out, *ARGS, "-p", "surroundingKeyframeSearchRadius:=40.0")
    assert proc.returncode == 2
    assert "made with other parameters (surroundingKeyframeSearchRadius: 50.0 -> 40.0)" in proc.stderr
    assert "--force" in proc.stderr


@pytest.mark.ros
@pytest.mark.slow
def test_a_forced_divergence_is_reported_as_fail(evaluation, tmp_path: Path) -> None:
    """A real run folder turned into a crashed, diverged 2.2 s run."""
    _, src, _ = evaluation
    out = tmp_path / "eval"
    shutil.copytree(src, out)
    bad = out / "runs" / "static_2.2s"
    shutil.copytree(out / "runs" / "static_2s", bad)
    m = json.loads((bad / "metrics.json").read_text())
    m["summary"]["ate_rmse_m"] = 50.0
    m["exit_codes"]["map_optimization"] = 1
    (bad / "metrics.json").write_text(json.dumps(m))
    (bad / "params_effective.yaml").write_text(
        (bad / "params_effective.yaml").read_text().replace("mappingProcessInterval: 2.0",
                                                            "mappingProcessInterval: 2.2"))
    context = json.loads((out / "evaluation.json").read_text())
    context["sweep"].append("static_2.2s")
    context["runs"].append({"label": "static_2.2s"})
    (out / "evaluation.json").write_text(json.dumps(context))
    text = build_report(out).read_text()
    assert "| Interval | 0.1 s | 2 s | 2.2 s |" in text
    note = next(ln for ln in text.splitlines() if ln.startswith("[1] static_2.2s:"))
    assert "map_optimization crashed (exit code 1" in note
    assert "ATE RMSE 50.00 m > 1.00 m" in note     # a 4 m path: the 1 m floor applies


@pytest.fixture(scope="module")
def sensitivity(tiny_bag, tmp_path_factory):
    """Offline: the sweep 0.1 / 2 s, the budget policy and one grid point of it (4 runs)."""
    out = tmp_path_factory.mktemp("sensitivity")
    proc = slam_evaluate(tiny_bag.path, out, "--offline", "--policies", "static:0.1,budget",
                         "--sweep", "0.1,2", "--grid", "budget.cpu_share=0.05")
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out, proc


@pytest.mark.slow
def test_sensitivity_runs_the_grid_and_reports_it(sensitivity) -> None:
    out, proc = sensitivity
    progress = [ln for ln in proc.stdout.splitlines() if ln.startswith("[")]
    assert len(progress) == 4 and any(" budget.cpu_share=0.05 " in ln for ln in progress)
    context = json.loads((out / "evaluation.json").read_text())
    assert [(p["label"], p["param"], p["value"]) for p in context["sensitivity"]] == [
        ("budget", None, None), ("budget.cpu_share=0.05", "cpu_share", 0.05)]
    grid_run = out / "runs" / "budget.cpu_share=0.05"
    assert "cpu_share: 0.05" in (grid_run / "params_effective.yaml").read_text()
    rows = {r["label"]: r for r in json.loads((out / "summary.json").read_text())["runs"]}
    # a sixth of the CPU share can only map less often
    assert rows["budget.cpu_share=0.05"]["cycles"] <= rows["budget"]["cycles"]
    goal = {g["label"]: g for g in json.loads((out / "summary.json").read_text())["goal_check"]["rows"]}
    assert set(goal) == {"budget", "budget.cpu_share=0.05"}
    text = (out / "report.md").read_text()
    table = text.split("## Sensitivity of the policies' parameters")[1].split("\n## ")[0]
    assert f"| budget | cpu_share | 0.05 | {rows['budget.cpu_share=0.05']['cycles']} |" in table
    for name in ("sensitivity.png", "pareto_compute_vs_error.png",
                 "interval_and_error_along_path.png"):
        data = (out / "figures" / name).read_bytes()
        assert data.startswith(PNG_MAGIC) and len(data) > 10_000, name


# ------------------------------------------------------------------------------ no ROS
def test_plan_runs_deduplicates_and_layers_the_policy_files(tmp_path: Path) -> None:
    runs, sweep, policies = plan_runs(parse_sweep("2,0.1"), parse_policies(
        "static:0.1,static:2.0,adaptive"), [tmp_path / "user.yaml"], ["N_SCAN:=32"])
    assert [r.label for r in runs] == ["static_0.1s", "static_2s", "adaptive"]
    assert sweep == ["static_0.1s", "static_2s"] and policies == ["static_0.1s", "static_2s", "adaptive"]
    adaptive = runs[2]
    assert adaptive.param_files[0] == tmp_path / "user.yaml"
    assert adaptive.param_files[-1].name == "adaptive.yaml" and adaptive.overrides == ("N_SCAN:=32",)
    assert runs[1].overrides[-2:] == ("interval_policy.type:=static", "mappingProcessInterval:=2.0")


def test_the_sensitivity_grid_halves_and_doubles_each_main_parameter(tmp_path: Path) -> None:
    """Each main parameter at half and twice its value in the policy's file (budget.yaml:
    cpu_share 0.3, window 20), one at a time; the policy's own run is the grid's centre."""
    (tmp_path / "user.yaml").write_text("/**:\n  ros__parameters:\n    N_SCAN: 16\n")
    runs, points, notes = plan_sensitivity(parse_policies("static:0.1,budget"),
                                           [tmp_path / "user.yaml"], ["N_SCAN:=32"])
    assert [r.label for r in runs] == ["budget.cpu_share=0.15", "budget.cpu_share=0.6",
                                       "budget.window=10", "budget.window=40"]
    assert runs[0].overrides == ("N_SCAN:=32", "interval_policy.budget.cpu_share:=0.15")
    assert runs[3].overrides[-1] == "interval_policy.budget.window:=40"
    assert runs[0].param_files == (tmp_path / "user.yaml", default_config_dir() / "policies" / "budget.yaml")
    assert all(r.policy == "budget" and r.interval is None for r in runs)
    assert points[0] == {"label": "budget", "policy": "budget", "param": None, "value": None}
    assert [p["value"] for p in points[1:]] == [0.15, 0.6, 10, 40] and notes == []


def test_a_grid_of_your_own_and_values_the_policy_refuses(tmp_path: Path) -> None:
    runs, points, notes = plan_sensitivity(
        parse_policies("budget,recommended"), [], [],
        grid=["budget.cpu_share=0.3,0.1,1.5", "recommended.max_interval=2"])
    # 0.3 is the file's value (the policy's own run); 1.5 is outside (0, 1]: skipped with the
    # core's own words
    assert [r.label for r in runs] == ["budget.cpu_share=0.1", "recommended.max_interval=2"]
    assert runs[1].overrides == ("interval_policy.innovation.max_interval:=2.0",)
    assert len(notes) == 1 and notes[0].startswith("budget.cpu_share=1.5 skipped: ")
    assert "cpu_share = 1.5: must be in (0, 1]" in notes[0]
    assert [p["label"] for p in points if p["param"] is None] == ["budget", "recommended"]


def test_interrupted_or_missing_runs_are_redone(tmp_path: Path) -> None:
    assert not finished(tmp_path)
    (tmp_path / "metrics.json").write_text(json.dumps({"summary": {"interrupted": True}}))
    assert not finished(tmp_path)
    (tmp_path / "metrics.json").write_text(json.dumps({"summary": {"interrupted": False}}))
    assert finished(tmp_path)
    (tmp_path / "metrics.json").write_text(json.dumps({"summary": {"interrupted": False},
                                                      "run": {"status": "node_failed"}}))
    assert not finished(tmp_path)


@pytest.mark.parametrize("args, message", [
    (["{missing}"], "does not exist"),
    (["{bag}", "--policies", "static:0.1,fancy"], "unknown policy spec 'fancy'"),
    (["{bag}", "--policies", "static"], "static needs its interval"),
    (["{bag}", "--policies", "static:-1"], "must be a positive number"),
    (["{bag}", "--sweep", "0.1,0"], "sweep interval '0' must be a positive number"),
    (["{bag}", "--sweep", "0.1,-2"], "sweep interval '-2' must be a positive number"),
    (["{bag}", "--sweep", "0.1,abc"], "sweep interval 'abc' is not a number"),
    (["{bag}", "--rate", "2"], "--rate sets the real-time replay speed"),
    (["{bag}", "-p", "interval_policy.type:=adaptive"], "remove this override"),
    (["{bag}", "--grid", "adaptive"], "expected POLICY.PARAM=V1,V2"),
    (["{bag}", "--policies", "static:0.1", "--grid", "budget.cpu_share=0.1"],
     "budget is not among --policies (no non-static policy)"),
    (["{bag}", "--policies", "budget", "--grid", "budget.nope=1"],
     "the budget policy has no parameter 'nope'; its parameters: cpu_share, window, wrapped"),
])
def test_bad_input_is_one_clear_line_and_exit_2(tmp_path: Path, capsys, args, message) -> None:
    argv = [a.format(missing=tmp_path / "nope", bag=tmp_path) for a in args]
    assert main([*argv, "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("slam_evaluate: error: ") and message in err
    assert len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()
