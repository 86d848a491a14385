"""Faults: nothing the user asked to keep is lost (issue 10 section 6).

SIGINT / SIGTERM to slam_run at any moment (start-up, mid-bag, during the save) leave the run
folder with the trajectory, the maps and metrics.json within 10 s; a node that dies (SIGKILL, or
an exception raised through the ``ADAPTIVE_LIO_SAM_TEST_RAISE`` test hook of nodes/base.py) is
named with its exit code, the others are stopped and slam_run exits 1 before the bag's end."""
from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from adaptive_lio_sam.runfolder import FINISHED_FILES, INTERRUPTED_FILES, MAPS, TRAJECTORY, RunFolder

pytestmark = [pytest.mark.ros, pytest.mark.slow]

# the bound from the signal to a complete run folder (and slam_run's exit)
SIGNAL_BOUND_S = 10.0
# from a node's death to slam_run's exit: noticed within 0.2 s, the others stopped, files written
DEATH_BOUND_S = 10.0
BAG_S = 12.0


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """12 s of the tiny route: long enough that a fault mid-bag leaves seconds of it unplayed."""
    from adaptive_lio_sam.sim import make_bag

    return make_bag(tmp_path_factory.mktemp("faults"), "tiny", name="faults", duration=BAG_S)


def _start(bag_path: Path, out: Path, *args: str, env: dict | None = None) -> subprocess.Popen:
    log = open(out.parent / f"{out.name}.out", "w")
    return subprocess.Popen([sys.executable, "-m", "adaptive_lio_sam.tools.run", str(bag_path), "--out",
                             str(out), "--quiet", "-p", "mappingProcessInterval:=0.1", *args],
                            stdout=log, stderr=subprocess.STDOUT, env={**os.environ, **(env or {})})


def _finish(proc: subprocess.Popen, out: Path, since: float,
            timeout: float = 120.0) -> tuple[int, float, str]:
    """(exit code, seconds from ``since`` to the exit, slam_run's output)."""
    try:
        proc.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        proc.kill()
        raise
    elapsed = time.monotonic() - since
    print(f"{out.name}: exit {proc.returncode} {elapsed:.1f} s after the fault")
    return proc.returncode, elapsed, (out.parent / f"{out.name}.out").read_text()


def _wait_for(predicate, timeout: float, what: str) -> None:
    deadline = time.monotonic() + timeout
    while not predicate():
        assert time.monotonic() < deadline, f"timed out waiting for {what}"
        time.sleep(0.05)


def _wait_for_mapping_poses(n: int, timeout: float) -> int:
    """Count lio_sam/mapping/odometry messages until ``n`` arrived (or the timeout)."""
    import rclpy
    from nav_msgs.msg import Odometry

    from adaptive_lio_sam.nodes.base import QOS_INTERNAL
    from adaptive_lio_sam.topics import MAPPING_ODOMETRY

    context = rclpy.Context()
    rclpy.init(context=context)
    try:
        node = rclpy.create_node("fault_probe", context=context)
        got = []
        node.create_subscription(Odometry, MAPPING_ODOMETRY, got.append, QOS_INTERNAL)
        executor = rclpy.executors.SingleThreadedExecutor(context=context)
        executor.add_node(node)
        deadline = time.monotonic() + timeout
        while len(got) < n and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.1)
        node.destroy_node()
        return len(got)
    finally:
        rclpy.try_shutdown(context=context)


def _node_pid(proc: subprocess.Popen, node: str) -> int:
    import psutil

    for child in psutil.Process(proc.pid).children():
        if f"adaptive_lio_sam.nodes.{node}" in " ".join(child.cmdline()):
            return child.pid
    raise AssertionError(f"no {node} process under slam_run")


def _check_kept(out: Path, files=INTERRUPTED_FILES) -> dict:
    folder = RunFolder(out)
    assert folder.missing(files) == [], folder.missing(files)
    metrics = folder.read_metrics()
    assert list(metrics)[:2] == ["summary", "run"]
    return metrics


@pytest.mark.parametrize("sig", [signal.SIGINT, signal.SIGTERM], ids=["SIGINT", "SIGTERM"])
def test_signal_mid_bag_keeps_what_was_mapped(bag, tmp_path, sig):
    out = tmp_path / "mid"
    proc = _start(bag.path, out)
    mapped = _wait_for_mapping_poses(15, timeout=120.0)
    t_sig = time.monotonic()
    proc.send_signal(sig)
    code, elapsed, text = _finish(proc, out, t_sig)
    assert mapped >= 15, text
    assert code == 130, text
    assert elapsed < SIGNAL_BOUND_S, (elapsed, text)
    metrics = _check_kept(out)
    run, s = metrics["run"], metrics["summary"]
    assert run["status"] == "interrupted" and run["signal"] == sig.name and s["interrupted"] is True
    # map_optimization saved its own trajectory (slam_run filled in nothing) of every cycle
    assert run["filled_in"] == [], run
    traj = np.loadtxt(out / TRAJECTORY, ndmin=2)
    assert traj.shape[0] >= 15 and traj.shape[0] == s["mapping_cycles"], (traj.shape, s["mapping_cycles"])
    assert (out / "map_global.pcd").stat().st_size > 200  # header plus points
    assert s["scans_received"] < BAG_S * 10 - 2, "it stopped before the bag's end"


def test_sigint_during_start_up(bag, tmp_path):
    out = tmp_path / "startup"
    proc = _start(bag.path, out)
    # the node processes exist (their logs are open) and are still importing / connecting
    _wait_for(lambda: (out / "logs" / "map_optimization.log").exists(), 60.0, "the nodes to start")
    time.sleep(1.0)
    t_sig = time.monotonic()
    proc.send_signal(signal.SIGINT)
    code, elapsed, text = _finish(proc, out, t_sig)
    assert code == 130, text
    assert elapsed < SIGNAL_BOUND_S, (elapsed, text)
    metrics = _check_kept(out)
    assert metrics["run"]["status"] == "interrupted" and metrics["run"]["signal"] == "SIGINT"
    assert metrics["summary"]["mapping_cycles"] == 0
    assert "Traceback" not in text.split("slam_run: SIGINT")[0], text


def test_sigint_during_the_save_lets_the_save_finish(bag, tmp_path):
    out = tmp_path / "saving"
    proc = _start(bag.path, out, "--lossless")
    log = out / "logs" / "map_optimization.log"
    # printed by map_optimization's on_shutdown right before it writes its files
    _wait_for(lambda: log.exists() and "scans received" in log.read_text(errors="replace"), 240.0,
              "map_optimization to start saving")
    t_sig = time.monotonic()
    proc.send_signal(signal.SIGINT)
    code, elapsed, text = _finish(proc, out, t_sig)
    assert code == 130, text
    assert elapsed < SIGNAL_BOUND_S, (elapsed, text)
    metrics = _check_kept(out, FINISHED_FILES)
    run, s = metrics["run"], metrics["summary"]
    # the whole bag was played: the run is complete, the signal is on record
    assert run["status"] == "finished" and run["signal"] == "SIGINT", run
    assert run["filled_in"] == [] and s["interrupted"] is False
    assert s["scans_received"] == s["scans_processed"] + s["scans_skipped"] + s["scans_dropped"]
    assert np.loadtxt(out / TRAJECTORY, ndmin=2).shape[0] == s["mapping_cycles"] > 50


def test_sigkill_of_map_optimization_is_noticed(bag, tmp_path):
    out = tmp_path / "killed"
    proc = _start(bag.path, out)
    mapped = _wait_for_mapping_poses(15, timeout=120.0)
    # slam_run's own subscriber gets the same poses a moment later; a pose published just
    # before the SIGKILL may never reach it (seen once: 14 poses kept against the probe's 15)
    time.sleep(0.5)
    t_kill = time.monotonic()
    os.kill(_node_pid(proc, "map_optimization"), signal.SIGKILL)
    code, elapsed, text = _finish(proc, out, t_kill)
    assert mapped >= 15, text
    assert code == 1, text
    assert elapsed < DEATH_BOUND_S, (elapsed, text)
    assert "map_optimization died" in text and "killed by SIGKILL" in text, text
    metrics = _check_kept(out)
    run, s = metrics["run"], metrics["summary"]
    assert run["status"] == "node_failed" and run["failed_node"] == "map_optimization"
    assert run["exit_codes"]["map_optimization"] == -signal.SIGKILL
    # the others were stopped cleanly; slam_run wrote the trajectory from the poses it saw
    assert all(run["exit_codes"][n] in (0, -2) for n in ("image_projection", "feature_extraction"))
    assert set(run["filled_in"]) == {TRAJECTORY, *MAPS}, run
    assert np.loadtxt(out / TRAJECTORY, ndmin=2).shape[0] >= 15
    assert s["scans_received"] < BAG_S * 10 - 2, "it did not wait for the bag's end"


def test_a_node_raising_is_noticed(bag, tmp_path):
    out = tmp_path / "raised"
    t0 = time.monotonic()
    proc = _start(bag.path, out, "--lossless",
                  env={"ADAPTIVE_LIO_SAM_TEST_RAISE": "feature_extraction:30"})
    code, _, text = _finish(proc, out, t0, timeout=240.0)
    assert code == 1, text
    assert "feature_extraction died" in text and "exit code 1" in text, text
    assert "test hook" in (out / "logs" / "feature_extraction.log").read_text()
    metrics = _check_kept(out)
    run, s = metrics["run"], metrics["summary"]
    assert run["status"] == "node_failed" and run["failed_node"] == "feature_extraction"
    # map_optimization was stopped in order and saved what it had mapped itself
    assert run["filled_in"] == [] and run["exit_codes"]["map_optimization"] == 0, run
    traj = np.loadtxt(out / TRAJECTORY, ndmin=2)
    assert 0 < traj.shape[0] <= 30 and traj.shape[0] == s["mapping_cycles"]
    assert s["scans_received"] < BAG_S * 10 - 2, "it did not wait for the bag's end"
    assert json.loads((out / "player_summary.json").read_text())
