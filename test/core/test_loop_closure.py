"""Loop closure (core/loop_closure.py) on ray-cast scans of the registration scenes
(benchmarking/scenes.py): a keyframe store whose last keyframe returns to the start after a
160 m way round with a known injected drift of a few metres and degrees. The overlap fitness must
accept that loop and recover the true relative pose; LIO-SAM's 30 m fitness rejects it (the
issue's partial-overlap failure); a candidate whose cloud was taken elsewhere, a corridor that
cannot tell the drift along it and a correction beyond the plausible drift must be rejected,
and the attempts are counted by reason. End to end (slow): a 60 s park-rig loop without GPS whose
odometry is given a drift must close and end far closer to the truth than without loops."""
from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from adaptive_lio_sam.config import Params, default_config_dir, load_params
from adaptive_lio_sam.core.geometry import pose_from_xyzrpy, pose_inverse, se3_exp, se3_log, so3_log
from adaptive_lio_sam.core.keyframes import KeyframeStore
from adaptive_lio_sam.core.loop_closure import LoopClosure, loop_closure_from_params

scenes = pytest.importorskip("adaptive_lio_sam.benchmarking.scenes")

# the drift the odometry accumulated on the way round: 3 deg of yaw and 3.4 m of translation,
# applied to the last keyframe's pose in the map frame (stored = DRIFT @ true)
DRIFT = pose_from_xyzrpy(3.0, -1.5, 0.05, 0.0, 0.0, math.radians(3.0))
N_START, N_DETOUR = 6, 50


def _features(scene, pose: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    pts, label = scenes.simulate_scan(scene, pose, range_noise=0.02, rng=rng)
    return scenes.scan_features(pts, label)


@pytest.fixture(scope="module")
def start_scene():
    return scenes.make_structured_scene(seed=4)


def _store(scene, last_cloud_scene, last_true: np.ndarray) -> tuple[KeyframeStore, np.ndarray]:
    """Keyframes 0-5 at the start (true poses, 1 m apart), a way round 20-60 m away (160 m of
    path) whose drift grows from 0 to DRIFT (no clouds needed: only its path length matters
    here), then the returning keyframe with the drifted pose and a scan of ``last_cloud_scene``
    taken at ``last_true``. Returns the store and the true poses."""
    rng = np.random.default_rng(11)
    store = KeyframeStore()
    truth = []
    empty = np.zeros((0, 3))
    for i in range(N_START):
        pose = pose_from_xyzrpy(-3.0 + i, 0.0, 1.0, 0.0, 0.0, 0.0)
        store.add(float(i), pose, *_features(scene, pose, rng))
        truth.append(pose)
    drift_log = se3_log(DRIFT)
    for k in range(N_DETOUR):
        a = 2.0 * math.pi * (k + 1) / (N_DETOUR + 1)
        pose = pose_from_xyzrpy(20.0 * math.sin(a), 40.0 - 20.0 * math.cos(a), 1.0, 0.0, 0.0, a)
        store.add(10.0 + k, se3_exp(drift_log * (k + 1) / N_DETOUR) @ pose, empty, empty)
        truth.append(pose)
    store.add(100.0, DRIFT @ last_true, *_features(last_cloud_scene, last_true, rng))
    truth.append(last_true)
    return store, np.stack(truth)


# the returning keyframe: 5 m beside the start line and turned 30 deg (it sees from elsewhere
# part of what the start saw, and things the start did not: a partial overlap)
RETURN = pose_from_xyzrpy(7.0, 5.0, 1.0, 0.0, 0.0, math.radians(30.0))


def _loop(fitness: str) -> LoopClosure:
    p = Params()
    p.loopClosureFitness = fitness
    return loop_closure_from_params(p.validate())


def test_overlap_fitness_closes_a_drifted_loop_at_the_true_relative_pose(start_scene):
    store, truth = _store(start_scene, start_scene, RETURN)
    loop = _loop("overlap")
    lc = loop.detect(store)
    attempt = loop.attempts[-1]
    assert lc is not None, f"rejected: {attempt}"
    # the candidate is a start keyframe, the drift was undone: the relative pose is the truth's
    assert lc.index_from == len(store) - 1 and lc.index_to < N_START
    want = pose_inverse(truth[lc.index_from]) @ truth[lc.index_to]
    err = pose_inverse(want) @ lc.relative_pose
    assert np.linalg.norm(err[:3, 3]) < 0.05
    assert math.degrees(np.linalg.norm(so3_log(err[:3, :3]))) < 0.5
    # the correction found is the injected drift, undone (3 m at the keyframe)
    assert attempt.correction_m > 2.5 and attempt.overlap >= loop.min_overlap
    assert loop.summary()["accepted"] == 1 and loop.summary()["rejected"] == {}


def test_lio_sam_fitness_rejects_the_same_loop(start_scene):
    # the failure: the points of the returning keyframe that see beyond the candidate's
    # submap count at metres each in the 30 m mean, far above LIO-SAM's 0.3 m^2 gate
    store, _ = _store(start_scene, start_scene, RETURN)
    loop = _loop("lio_sam")
    assert loop.detect(store) is None
    assert loop.attempts[-1].reason == "fitness"
    assert loop.attempts[-1].lio_sam_fitness > 0.3


def test_a_candidate_seen_elsewhere_is_rejected(start_scene):
    # the returning keyframe's cloud comes from another town (seed 9) though its pose is near
    # the start: no overlap beyond the ground, no loop
    store, _ = _store(start_scene, scenes.make_structured_scene(seed=9), RETURN)
    loop = _loop("overlap")
    assert loop.detect(store) is None
    attempt = loop.attempts[-1]
    assert attempt.reason in ("overlap", "rmse", "implausible")
    assert loop.summary()["rejected"] == {attempt.reason: 1} and loop.summary()["accepted"] == 0


def test_a_corridor_loop_is_rejected_as_degenerate():
    # a 600 m corridor: every shift along it overlaps as well, so the drift along it (3 m) cannot
    # be measured; without the check the loop was accepted 1.0 m off the true relative pose
    corridor = scenes.make_corridor_scene()
    rng = np.random.default_rng(1)
    store = KeyframeStore()
    for i in range(N_START):
        pose = pose_from_xyzrpy(-3.0 + i, 0.0, 1.0, 0.0, 0.0, 0.0)
        store.add(float(i), pose, *_features(corridor, pose, rng))
    empty = np.zeros((0, 3))
    for k in range(N_DETOUR):   # the way round, elsewhere (only its path length matters)
        store.add(10.0 + k, pose_from_xyzrpy(0.0, 40.0 + k, 1.0, 0.0, 0.0, 0.0), empty, empty)
    back = pose_from_xyzrpy(1.0, 0.3, 1.0, 0.0, 0.0, math.radians(5.0))
    store.add(100.0, pose_from_xyzrpy(3.0, 0.0, 0.0, 0.0, 0.0, math.radians(1.0)) @ back,
              *_features(corridor, back, rng))
    loop = _loop("overlap")
    assert loop.detect(store) is None
    attempt = loop.attempts[-1]
    assert attempt.reason == "degenerate", attempt
    assert attempt.overlap > 0.9     # the overlap alone would have accepted it


def test_a_correction_beyond_the_plausible_drift_is_rejected(start_scene):
    # the same true loop, but the odometry could only have drifted 1 m + 0 % of the path: the
    # 3 m correction is not believed
    store, _ = _store(start_scene, start_scene, RETURN)
    loop = _loop("overlap")
    loop.max_drift_ratio = 0.0
    assert loop.detect(store) is None
    assert loop.attempts[-1].reason == "implausible"


def test_bad_fitness_mode_is_one_clear_error():
    with pytest.raises(ValueError, match="loop closure fitness 'pcl' is not one of lio_sam, overlap"):
        LoopClosure(search_radius=15, time_diff=30, search_num=25, fitness_threshold=0.3,
                    leaf_size=0.4, fitness="pcl")
    p = Params()
    p.loopClosureFitness = "pcl"
    with pytest.raises(ValueError, match="loopClosureFitness = 'pcl': must be one of lio_sam, overlap"):
        p.validate()


class DriftingRegistration:
    """Scan-to-map registration whose every optimized pose is moved by ``world`` (map frame)
    and ``body`` (lidar frame): an injected odometry drift (the synthetic scans register too
    well to drift by themselves: 0.04 m ATE without loops or GPS)."""

    def __init__(self, inner, world: np.ndarray, body: np.ndarray) -> None:
        self.inner, self.world, self.body = inner, world, body

    def register(self, *args, **kwargs):
        res = self.inner.register(*args, **kwargs)
        return dataclasses.replace(res, pose=self.world @ res.pose @ self.body) if res.optimized else res

    def __getattr__(self, name):
        return getattr(self.inner, name)


@pytest.fixture(scope="module")
def drifted_bag(tmp_path_factory):
    from adaptive_lio_sam.sim import make_bag

    # generate_bag --preset park-rig --duration 60 --seed 3 --no-gps --imu-error-scale 5
    return make_bag(tmp_path_factory.mktemp("loops"), "park-rig", duration=60.0, seed=3, gps=False,
                    imu_error_scale=5.0)


def _drifted_run(bag, *overrides: str):
    from adaptive_lio_sam.core.metrics import Trajectory, associate, ate, read_tum
    from adaptive_lio_sam.pipeline import OfflinePipeline, bag_events

    cfg = default_config_dir()
    files = [cfg / "params.yaml", bag.path / "sim_params.yaml", cfg / "policies" / "static.yaml"]
    params = load_params(files, ["mappingProcessInterval:=0.5", "lidarMaxRange:=25.0",
                                         "surroundingKeyframeSearchRadius:=15.0", *overrides])
    pipe = OfflinePipeline(params, use_gps=False)
    # per mapping cycle 0.2 deg of yaw and 0.1 m east: 2.5 m and 4 deg off at the loop's end
    pipe.mapper.registration = DriftingRegistration(
        pipe.mapper.registration, pose_from_xyzrpy(0.1, 0.0, 0.0, 0.0, 0.0, 0.0),
        pose_from_xyzrpy(0.0, 0.0, 0.0, 0.0, 0.0, math.radians(0.2)))
    for event in bag_events(bag.path, params):
        pipe.feed(event)
    pipe.finish()
    pipe.mapper.close()
    est = Trajectory(*pipe.trajectory())
    truth = read_tum(bag.path / "ground_truth.txt")
    ref_m, est_m = associate(truth, est)
    end = pose_inverse(pose_inverse(ref_m.poses[0]) @ ref_m.poses[-1]) @ (
        pose_inverse(est_m.poses[0]) @ est_m.poses[-1])
    return pipe, ate(ref_m, est_m).stats.rmse, float(np.linalg.norm(end[:3, 3]))


@pytest.mark.slow
def test_a_drifted_run_closes_its_loop(drifted_bag):
    off, ate_off, end_off = _drifted_run(drifted_bag, "loopClosureEnableFlag:=false")
    assert end_off > 2.0, "the injected drift must leave the loop's end metres off"
    on, ate_on, end_on = _drifted_run(drifted_bag, "loopClosureFitness:=overlap")
    summary = on.mapper.loop.summary()
    assert summary["accepted"] >= 1 and on.mapper.graph.n_loop_factors >= 1
    assert summary["attempts"] == summary["accepted"] + sum(summary["rejected"].values())
    assert ate_on < 0.5 * ate_off and end_on < 0.5 * end_off


def test_a_rejected_candidate_is_not_tried_again_until_something_changed(start_scene):
    store, _ = _store(start_scene, scenes.make_structured_scene(seed=9), RETURN)
    loop = _loop("overlap")
    assert loop.detect(store) is None and loop.n_attempts == 1
    assert loop.prepare(store) is None          # no keyframe added, no pose moved
    moved = store.poses.copy()
    moved[:, :3, 3] += 0.01
    store.set_poses(moved)
    assert loop.prepare(store) is not None      # a correction moved the poses: try again
