"""adaptive_lio_sam.pipeline: the node graph's cores in one process, fed from a bag in the
lossless player's order. On the tiny bag (6 s, 2 s at rest then a 60 deg/s turn): it tracks the
ground truth, accounts for every scan once, runs the gate's exact cycle count for each policy,
skips in the front end only what the gate would skip, and gives the same trajectory twice."""
from __future__ import annotations

from collections import Counter

import numpy as np
import pytest

from adaptive_lio_sam.config import default_config_dir, load_params
from adaptive_lio_sam.conversions import stamp_to_ns
from adaptive_lio_sam.core.metrics import Trajectory, read_tum, trajectory_errors
from adaptive_lio_sam.pipeline import LOSSLESS_LEAD_S, OfflinePipeline, bag_events, run_offline
from adaptive_lio_sam.playback import cloud_sweep_end


def _params(bag, *overrides: str):
    return load_params([default_config_dir() / "params.yaml", bag.path / "sim_params.yaml"],
                       list(overrides))


@pytest.fixture(scope="module")
def runs(tiny_bag):
    configs = {"static_0.1": ("mappingProcessInterval:=0.1",),
               "static_2.0": ("mappingProcessInterval:=2.0",),
               "adaptive": ("interval_policy.type:=adaptive",),
               "adaptive_front_end_all": ("interval_policy.type:=adaptive",
                                          "image_projection.skip_gated_scans:=false")}
    return {name: run_offline(tiny_bag.path, _params(tiny_bag, *over)) for name, over in configs.items()}


def _gate_rule(stamps_ns: np.ndarray, interval: float, tolerance: float = 0.01) -> list[int]:
    """LIO-SAM's rule written out: a scan maps when it is at least the interval (less the
    jitter tolerance) after the last mapped one."""
    mapped = [int(stamps_ns[0])]
    for s in stamps_ns[1:]:
        if (int(s) - mapped[-1]) * 1e-9 + tolerance >= interval:
            mapped.append(int(s))
    return mapped


def test_static_01_tracks_the_ground_truth(tiny_bag, runs):
    stamps, poses = runs["static_0.1"].trajectory()
    errors = trajectory_errors(read_tum(tiny_bag.path / "ground_truth.txt"), Trajectory(stamps, poses))
    # every pose has its ground truth (the interpolating rule may leave out the last one, whose
    # float stamp lands a few hundred ns after the reference's last)
    assert errors.pairs >= len(stamps) - 1
    # 1.5 cm range noise, a 60 deg/s turn, IMU bias: about 2 cm; 5 cm would be a real fault
    # (the node graph's tests hold the same pipeline to 10 cm over 14 s)
    assert errors.ate.stats.rmse < 0.05, errors.ate.stats.rmse
    assert errors.ate.stats.max < 0.10, errors.ate.stats.max


def test_every_scan_is_accounted_for_once(tiny_bag, runs):
    bag_stamps = [int(s) for s in tiny_bag.scan_stamps_ns()]
    for name, pipe in runs.items():
        outcomes = pipe.outcomes
        assert sorted(o.stamp_ns for o in outcomes) == bag_stamps, name
        counts = Counter(o.outcome for o in outcomes)
        assert counts["dropped"] == 0, (name, pipe.drop_reasons)
        r = pipe.result()["counts"]
        assert (r["scans"], r["mapped"], r["skipped"]) == \
            (len(bag_stamps), counts["processed"], counts["skipped"]), name
        stamps, _ = pipe.trajectory()
        processed = sorted(o.stamp_ns for o in outcomes if o.outcome == "processed")
        assert np.allclose(stamps, np.array(processed) * 1e-9, rtol=0, atol=1e-6), name
        assert len(pipe.cycles) == len(processed) == pipe.mapper.n_cycles, name
        stages = pipe.result()["stages"]
        assert stages["mapping_cycle"]["count"] == len(processed), name
        assert stages["front_end"]["count"] + r["skipped_by_front_end"] == len(bag_stamps), name


def test_the_gate_runs_the_exact_cycle_counts(tiny_bag, runs):
    stamps = tiny_bag.scan_stamps_ns()
    n = {name: len(pipe.cycles) for name, pipe in runs.items()}
    assert n["static_0.1"] == len(stamps)
    # 6 s at 2.0 s: t = 0, 2, 4 s (whatever the jitter, the rule decides, not the count)
    mapped = {o.stamp_ns for o in runs["static_2.0"].outcomes if o.outcome == "processed"}
    assert sorted(mapped) == _gate_rule(stamps, 2.0)
    assert n["static_2.0"] == 3
    # the adaptive policy sits between, and its run obeys the gate rule with the interval in
    # force at each cycle (a row's interval: the policy's answer to the cycles before it),
    # mapping the first scan that the rule lets through
    assert n["static_2.0"] < n["adaptive"] < n["static_0.1"], n
    rows = runs["adaptive"].cycles
    assert len({r["interval"] for r in rows}) > 2          # the policy did change the interval
    period = float(np.median(np.diff(stamps))) * 1e-9
    for prev, row in zip(rows, rows[1:], strict=False):
        gap = row["stamp"] - prev["stamp"]
        assert gap + 0.01 >= row["interval"] - 1e-6, (prev, row)
        assert gap - period + 0.01 < row["interval"] + 1e-6, (prev, row)
    skipped = [o for o in runs["adaptive"].outcomes if o.outcome == "skipped"]
    assert skipped and all(o.node == "image_projection" for o in skipped[1:])


def test_front_end_skipping_changes_nothing(runs):
    """The horizon only leaves out scans the gate would skip: with every scan through the front
    end the same scans are mapped, to the same poses (bit for bit: one process, no races)."""
    skip, every = runs["adaptive"], runs["adaptive_front_end_all"]
    assert every.result()["counts"]["skipped_by_front_end"] == 0
    assert skip.result()["counts"]["skipped_by_front_end"] > 0
    s1, p1 = skip.trajectory()
    s2, p2 = every.trajectory()
    assert np.array_equal(s1, s2)
    assert np.array_equal(p1, p2)


def test_two_runs_give_the_same_trajectory_bit_for_bit(tiny_bag, runs):
    again = run_offline(tiny_bag.path, _params(tiny_bag, "mappingProcessInterval:=0.1"))
    s1, p1 = runs["static_0.1"].trajectory()
    s2, p2 = again.trajectory()
    assert np.array_equal(s1, s2) and np.array_equal(p1, p2)


def test_scan_k_back_end_waits_for_its_sweep_and_margin_as_the_lossless_player(tiny_bag):
    """After scan k the pipeline takes only the bag logged up to scan k's header stamp + sweep
    end + lead (bag_player --lossless's need, playback.lossless_schedule) before scan k's
    mapping cycle: the IMU just past the sweep goes to preintegration before the correction,
    the rest after it. The cloud's log time does not count: counting the lead from it let in
    one IMU sample more than the player does (the cloud is logged at the sweep's end, a few us
    after its last point), so from scan 3 on the node graph's IMU prediction differed."""
    params = _params(tiny_bag, "mappingProcessInterval:=0.1")
    pipe = OfflinePipeline(params)
    events = bag_events(tiny_bag.path, params)
    seen_clouds = 0
    for event in events:
        pipe.feed(event)
        if event.kind == "cloud":
            seen_clouds += 1
            if seen_clouds == 5:
                cloud = event
                break
    stamp_ns = stamp_to_ns(cloud.msg.header.stamp)
    need_ns = stamp_ns + round(cloud_sweep_end(cloud.msg) * 1e9) + round(LOSSLESS_LEAD_S * 1e9)
    # the bag has an IMU sample between the two rules: this test tells them apart
    assert need_ns < cloud.log_time_ns + round(LOSSLESS_LEAD_S * 1e9)
    cycles_before = pipe.mapper.n_cycles
    inside = 0
    for event in events:
        pipe.feed(event)
        if event.log_time_ns > need_ns or event.kind == "cloud":
            # the first message past the need: scan 5's back end ran before it was delivered
            assert pipe.mapper.n_cycles == cycles_before + 1
            break
        inside += event.kind == "imu"
        assert pipe.mapper.n_cycles == cycles_before, "mapped inside the lead"
    events.close()
    # 200 Hz IMU: the samples 0.105 ... 0.145 s after the stamp (the cloud is logged after
    # the one at 0.100)
    assert cycles_before == 4 and inside == 9


def test_an_unreadable_bag_is_one_clear_error(tmp_path, tiny_bag):
    from adaptive_lio_sam.bagio import BagError

    params = _params(tiny_bag, "pointCloudTopic:=no_such_topic")
    with pytest.raises(BagError, match="pointCloudTopic"):
        run_offline(tiny_bag.path, params)
    (tmp_path / "empty").mkdir()
    with pytest.raises(BagError):
        run_offline(tmp_path / "empty", _params(tiny_bag))


@pytest.mark.slow
@pytest.mark.ros
def test_offline_and_lossless_node_graph_give_the_same_trajectory(tiny_bag, tmp_path):
    """The node graph (five processes over DDS, paced by the lossless player) and the offline
    pipeline map the same scans to the same poses, bit for bit: the same ``trajectory.tum``
    (17 digits, after the graph's corrections) and the same poses in ``mapping_cycles.jsonl``.
    A tolerance would hide what the 10 cm correspondence reuse amplifies: when the pipeline
    counted the lossless lead from the cloud's log time, the IMU prediction differed by
    sub-micrometres from scan 3 on, in every run. A second lossless run is allowed for the
    message races that extreme load can still cause (README, "Offline pipeline and
    determinism"; a correction that overtook lead IMU still queued made 2 of 9 tiny20 runs at
    10 cm reuse differ before the spinner served corrections in publication order); a
    systematic difference fails both."""
    import json
    import os
    import subprocess
    import sys

    from adaptive_lio_sam.core.metrics import write_tum

    offline = run_offline(tiny_bag.path, _params(tiny_bag, "mappingProcessInterval:=0.1"))
    write_tum(Trajectory(*offline.trajectory()), tmp_path / "offline.tum")
    keys = ("stamp", "x", "y", "z", "iterations", "keyframe")
    offline_cycles = [tuple(r[k] for k in keys) for r in offline.cycles]
    assert len(offline_cycles) == len(tiny_bag.scan_stamps_ns())
    files = [default_config_dir() / "params.yaml", tiny_bag.path / "sim_params.yaml"]
    differences = []
    for attempt in range(2):
        out = tmp_path / f"lossless{attempt}"
        argv = [sys.executable, "-m", "adaptive_lio_sam.tools.run", str(tiny_bag.path), "--out",
                str(out), "--quiet", "--lossless", "-p", "mappingProcessInterval:=0.1"]
        for f in files:
            argv += ["--params", str(f)]
        proc = subprocess.run(argv, capture_output=True, text=True, timeout=300, env=dict(os.environ))
        assert proc.returncode == 0, proc.stdout + proc.stderr
        rows = [json.loads(line) for line in (out / "mapping_cycles.jsonl").read_text().splitlines()]
        node_cycles = [tuple(r[k] for k in keys) for r in rows]
        assert len(node_cycles) == len(offline_cycles)
        first = next((i for i, (a, b) in enumerate(zip(node_cycles, offline_cycles, strict=True))
                      if a != b), None)
        same_file = (out / "trajectory.tum").read_bytes() == (tmp_path / "offline.tum").read_bytes()
        if first is None and same_file:
            return
        differences.append(f"run {attempt}: first differing cycle {first}"
                           + ("" if first is None else f" ({node_cycles[first]} vs {offline_cycles[first]})")
                           + ("" if same_file else ", trajectory.tum differs"))
    raise AssertionError("; ".join(differences))


def test_slam_run_offline_writes_the_node_graphs_run_folder(tiny_bag, runs, tmp_path):
    """``slam_run BAG --offline``: every file a finished node-graph run holds, the same scan
    accounting, and the trajectory of the module run in-process."""
    import json
    import subprocess
    import sys

    from adaptive_lio_sam.runfolder import FINISHED_FILES, SUMMARY_KEYS, RunFolder

    out = tmp_path / "offline"
    argv = [sys.executable, "-m", "adaptive_lio_sam.tools.run", str(tiny_bag.path), "--offline",
            "--quiet", "--out", str(out), "-p", "mappingProcessInterval:=0.1"]
    for f in (default_config_dir() / "params.yaml", tiny_bag.path / "sim_params.yaml"):
        argv += ["--params", str(f)]
    proc = subprocess.run(argv, capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    folder = RunFolder(out)
    assert folder.missing(FINISHED_FILES) == []
    metrics = json.loads(folder.metrics.read_text())
    s = metrics["summary"]
    assert set(SUMMARY_KEYS) <= set(s)
    n = len(tiny_bag.scan_stamps_ns())
    assert (s["scans_received"], s["scans_processed"], s["scans_dropped"]) == (n, n, 0)
    assert s["mapping_cycles"] == n and s["lossless"] is True
    assert metrics["run"]["status"] == "finished"
    assert len(folder.read_scan_outcomes()) == n
    traj = folder.read_trajectory()
    _, poses = runs["static_0.1"].trajectory()
    assert np.abs(traj.poses[:, :3, 3] - poses[:, :3, 3]).max() < 1e-9


def test_every_mapping_cycle_logs_how_well_the_scan_fit(runs):
    """The cycle log carries the registration's fit (RMS point-to-surface distance, accepted
    correspondences, the smallest eigenvalue of J^T J): what tells a wrong convergence from a
    good one (README, "Scan-to-map registration"). A correspondence is accepted within 1 m, so
    the RMS is below that; every match of the generator's clean world has hundreds of
    correspondences and a well-posed J^T J; the first scan has no match."""
    first, *matched = runs["static_0.1"].cycles
    assert first["fitness_m"] is None and first["correspondences"] == 0
    assert matched and all(r["registration"] == "converged" for r in matched)
    fitness = [r["fitness_m"] for r in matched]
    assert 0 < min(fitness) and max(fitness) < 1.0
    assert min(r["correspondences"] for r in matched) > 200
    assert min(r["min_eigenvalue"] for r in matched) > 0
