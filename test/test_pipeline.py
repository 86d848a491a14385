"""The whole pipeline through real ROS nodes (one process each, as slam_run starts them) on short
synthetic bags: the tiny route (2 s at rest, then a ~60 deg/s turn) for 14 s."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytestmark = [pytest.mark.ros, pytest.mark.slow]

N_SCANS = 139  # 14 s at 10 Hz (the last sweep would end after the bag)


def slam_run(bag: Path, out: Path, *args: str, timeout: float = 240.0) -> tuple[int, dict, str]:
    proc = subprocess.run([sys.executable, "-m", "adaptive_lio_sam.tools.run", str(bag), "--out",
                           str(out), "--quiet", *args], capture_output=True, text=True,
                          timeout=timeout, env=dict(os.environ))
    metrics = json.loads((out / "metrics.json").read_text()) if (out / "metrics.json").exists() else {}
    return proc.returncode, metrics, proc.stdout + proc.stderr


@pytest.fixture(scope="module")
def short_bag(tmp_path_factory):
    """14 s of the tiny route (2 s at rest, a 60 deg/s turn, about 17 m): long enough for GPS
    factors (LIO-SAM adds them after 5 m), whose corrections make the covariance shrink, so that
    the covariance-driven policies see both signs of its rate."""
    from adaptive_lio_sam.sim import make_bag

    return make_bag(tmp_path_factory.mktemp("short"), "tiny", name="short", duration=14.0)


@pytest.fixture(scope="module")
def runs(short_bag, tmp_path_factory):
    """static 0.1 s, static 2.0 s, threshold and adaptive, lossless."""
    root = tmp_path_factory.mktemp("runs")
    configs = {
        "static_0.1": ["-p", "mappingProcessInterval:=0.1"],
        "static_2.0": ["-p", "mappingProcessInterval:=2.0"],
        "threshold": ["-p", "interval_policy.type:=threshold"],
        "adaptive": ["-p", "interval_policy.type:=adaptive"],
        # answers each keyframe twice (covariance and cycle cost)
        "budget": ["-p", "interval_policy.type:=budget"],
        # every scan through the front end, as LIO-SAM: must map the same scans the same way
        "adaptive_front_end_all": ["-p", "interval_policy.type:=adaptive",
                                   "-p", "image_projection.skip_gated_scans:=false"],
    }
    out = {}
    for name, args in configs.items():
        code, metrics, log = slam_run(short_bag.path, root / name, "--lossless", *args)
        assert code == 0, f"{name} failed:\n{log}"
        out[name] = (root / name, metrics["summary"])
    return out


def test_every_scan_is_accounted_for(runs):
    for name, (_, s) in runs.items():
        assert s["scans_received"] == N_SCANS, name
        assert s["scans_processed"] + s["scans_skipped"] + s["scans_dropped"] == N_SCANS, name
        # lossless replay: the player waits for each scan, so nothing may be dropped
        assert s["scans_dropped"] == 0, (name, s["drop_reasons"])
        assert s["mapping_cycles"] == s["scans_processed"], name


def test_interval_scales_the_mapping_cycles(runs):
    n = {name: s["mapping_cycles"] for name, (_, s) in runs.items()}
    # 0.1 s maps every scan; 2.0 s maps t = 0, 2, ..., 12 s: about 20x fewer cycles
    assert n["static_0.1"] == N_SCANS
    assert n["static_2.0"] == 7
    assert 15 <= n["static_0.1"] / n["static_2.0"] <= 25
    # the covariance-driven policies land in between
    for name in ("threshold", "adaptive"):
        assert n["static_2.0"] < n[name] < n["static_0.1"], (name, n)


def test_front_end_skips_only_what_the_gate_would_skip(runs):
    """The mapping gate announces its horizon; image projection leaves out the scans before it.
    Each of those must be one the gate would have closed on: closer to the last mapped scan
    than the interval in force (the one the next cycle ran with, as no cycle came between).
    With every scan through the front end the run must look the same (lossless runs of one
    configuration differ by about a centimetre: scheduling at the margins)."""
    from adaptive_lio_sam.runfolder import RunFolder

    for name in ("adaptive", "budget", "static_2.0"):
        run_dir, s = runs[name]
        outcomes = RunFolder(run_dir).read_scan_outcomes()
        assert len(outcomes) == N_SCANS, name
        cycles = {round(r["stamp"] * 1e9): r["interval"] for r in
                  (json.loads(line) for line in (run_dir / "mapping_cycles.jsonl").read_text().splitlines())}
        early = 0
        last_mapped = None
        pending: list[int] = []   # front-end skips since the last mapped scan
        for stamp_ns, node, outcome, _ in outcomes:
            if outcome == "processed":
                interval = min((v for k, v in cycles.items() if abs(k - stamp_ns) < 1_000_000))
                for skipped in pending:
                    # the gate's rule with its 10 ms tolerance
                    assert (skipped - last_mapped) * 1e-9 + 0.01 < interval + 1e-6, \
                        (name, skipped, last_mapped, interval)
                last_mapped, pending = stamp_ns, []
            elif outcome == "skipped" and node == "image_projection":
                assert last_mapped is not None, name
                pending.append(stamp_ns)
                early += 1
        # most skipped scans never reach map optimization (the first after a keyframe may,
        # while the policy's answer is on its way)
        assert early >= 0.5 * s["scans_skipped"], (name, early, s["scans_skipped"])

    _, skip = runs["adaptive"]
    all_dir, every = runs["adaptive_front_end_all"]
    assert json.loads((all_dir / "image_projection_summary.json").read_text())["skipped_by_gate"] == 0
    assert abs(skip["mapping_cycles"] - every["mapping_cycles"]) <= 0.1 * every["mapping_cycles"]
    assert abs(skip["ate_rmse_m"] - every["ate_rmse_m"]) < 0.01


def test_every_policy_answer_arrives(runs):
    """Map optimization counts the interval answers it waits for; a lost one (a too short
    subscription queue dropped the budget policy's second answer to a keyframe) holds the
    scan's status for 0.5 s and stops the front end from skipping."""
    for name, (run_dir, _) in runs.items():
        summary = json.loads((run_dir / "mapping_summary.json").read_text())
        assert summary["cycles_unanswered_by_policy"] == 0, name


def test_static_01_tracks_the_ground_truth(runs):
    run_dir, s = runs["static_0.1"]
    # 1.5 cm range noise, a 60 deg/s turn, IMU with bias: a few cm over 17 m; 10 cm would mean
    # a real fault (no deskew costs more, see test_deskew_improves_accuracy)
    assert s["ate_rmse_m"] < 0.10, s["ate_rmse_m"]
    assert s["gps_factors"] >= 1
    traj = np.loadtxt(run_dir / "trajectory.tum")
    assert traj.shape == (N_SCANS, 8)
    assert np.all(np.diff(traj[:, 0]) > 0)
    assert np.allclose(np.linalg.norm(traj[:, 4:], axis=1), 1.0, atol=1e-6)


def test_run_folder_has_everything_a_user_keeps(runs):
    from adaptive_lio_sam.config import load_params
    from adaptive_lio_sam.runfolder import SUMMARY_KEYS

    run_dir, s = runs["adaptive"]
    for name in ("trajectory.tum", "keyframes.tum", "map_global.pcd", "map_corner.pcd",
                 "map_surf.pcd", "params_effective.yaml", "metrics.json", "gps_enu.csv",
                 "mapping_cycles.jsonl", "scan_outcomes.csv", "player_summary.json",
                 "logs/map_optimization.log"):
        assert (run_dir / name).exists(), name
    assert set(SUMMARY_KEYS) <= set(s)
    assert s["policy"] == "adaptive"
    effective = load_params([run_dir / "params_effective.yaml"])
    assert effective.interval_policy.type == "adaptive"
    # lossless: the nodes take the player's sensor topics reliably (nothing lost in transport)
    assert effective.sensorQosReliability == "reliable"
    metrics = json.loads((run_dir / "metrics.json").read_text())
    assert metrics["series"]["policy"], "the policy's diagnostics were recorded"
    assert {"map_optimization", "image_projection"} <= set(metrics["per_node"])


def test_deskew_improves_accuracy(tiny_bag, runs, tmp_path):
    code, metrics, log = slam_run(tiny_bag.path, tmp_path / "nodeskew", "--lossless",
                                  "-p", "mappingProcessInterval:=0.1",
                                  "-p", "image_projection.deskew:=false",
                                  "-p", "odomTopic:=odometry/imu")   # the default, a topic name
    assert code == 0, log
    # the overrides are slam_run's own options: rcl must not read them as remap rules
    assert "deprecated" not in log and "remap rule" not in log, log[-2000:]
    with_deskew = runs["static_0.1"][1]["ate_rmse_m"]
    without = metrics["summary"]["ate_rmse_m"]
    # the bag turns at 60 deg/s: points move up to 0.2 m within a sweep without deskew
    assert without > 1.5 * with_deskew, (with_deskew, without)


def test_a_bag_that_starts_moving(tiny_bag, tmp_path):
    # skip the 2 s at rest: IMU preintegration starts from a zero-velocity guess while moving
    code, metrics, log = slam_run(tiny_bag.path, tmp_path / "moving", "--lossless", "--start", "2.5",
                                  "-p", "mappingProcessInterval:=0.1")
    assert code == 0, log
    s = metrics["summary"]
    assert s["scans_processed"] >= 30
    assert s["ate_rmse_m"] < 0.15, s["ate_rmse_m"]


def test_bad_input_is_one_clear_line(tmp_path):
    for args, match in (([str(tmp_path / "missing_bag")], "does not exist"),
                        ([str(tmp_path), "-p", "interval_policy.type:=fastest"], "unknown policy")):
        proc = subprocess.run([sys.executable, "-m", "adaptive_lio_sam.tools.run", *args],
                              capture_output=True, text=True, timeout=60)
        assert proc.returncode == 2
        assert match in proc.stderr and "Traceback" not in proc.stderr
