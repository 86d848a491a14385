"""GPS factor selection: why LIO-SAM's rules add no factor at long intervals, and the
innovation gate that replaces them."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.config import Params
from adaptive_lio_sam.core.divergence import DivergenceMonitor
from adaptive_lio_sam.core.geodesy import LocalENU
from adaptive_lio_sam.core.gps import GpsFactorSource, gps_source_from_params
from adaptive_lio_sam.core.sensors import GpsFix

DATUM = LocalENU(40.5, -74.45, 30.0)
SPEED = 1.6  # m/s along east


def _fix(t: float, east: float, north: float = 0.0, sigma: float = 0.5) -> GpsFix:
    lat, lon, alt = DATUM.to_lla(np.array([[east, north, 0.0]]))[0]
    return GpsFix(t=t, latitude=lat, longitude=lon, altitude=alt,
                  covariance=np.diag([sigma ** 2, sigma ** 2, 1.0]))


def _source(gate: str, **kw) -> GpsFactorSource:
    base = dict(gps_cov_threshold=2.0, pose_cov_threshold=25.0, use_elevation=False, gate=gate)
    if gate == "innovation":
        base["max_time_offset"] = 0.5
    return GpsFactorSource(**{**base, **kw})


def _drive(src: GpsFactorSource, keyframe_stamps, *, track_error=lambda t: 0.0, pose_var=1e8,
           fix_offset=lambda t: 0.0, duration=60.0):
    """Fixes at 1 Hz of a sensor driving east at 1.6 m/s (the datum fix at t = 0 first), and
    keyframes at ``keyframe_stamps`` whose position is off by ``track_error(t)`` (east). Returns
    the accepted measurements."""
    src.add_fix(_fix(0.0, 0.0))
    fixes = iter(np.arange(1.0, duration + 1.0))
    next_fix = next(fixes)
    used = []
    first = np.zeros(3)
    for s in keyframe_stamps:
        while next_fix <= s + 0.1:  # a scan is published when its sweep ends
            src.add_fix(_fix(next_fix, SPEED * next_fix + fix_offset(next_fix)))
            next_fix = next(fixes, np.inf)
        pos = np.array([SPEED * s + track_error(s), 0.0, 0.0])
        m = src.factor_for(s, first_keyframe_position=first, current_position=pos,
                           pose_position_variances=np.array([pose_var, pose_var]),
                           position_covariance=np.eye(3) * pose_var,
                           velocity=np.array([SPEED, 0.0, 0.0]))
        if m is not None:
            used.append(m)
    return used


def test_lio_sam_rules_add_no_factor_when_keyframes_fall_between_fixes():
    # a 2.0 s interval whose mapped scans sit at x.5 s: 0.5 s from every 1 Hz fix
    stamps = np.arange(0.5, 60.0, 2.0)
    assert _drive(_source("lio_sam"), stamps) == []
    # the innovation gate takes the nearest fix (0.5 s away), moved along the velocity
    used = _drive(_source("innovation"), stamps)
    # keyframes 3.2 m apart, min_spacing 5 m: every second one, 6.4 m apart over the 89 m
    # driven after the first 5 m
    assert len(used) == 14
    # each factor sits at the keyframe stamp: the fix minus v dt
    stamps_used = [min(stamps, key=lambda s, t=m.t: abs(s - t)) for m in used]
    assert np.allclose([m.enu[0] for m in used], [SPEED * s for s in stamps_used], atol=1e-6)


def test_lio_sam_covariance_rule_stops_gps_once_the_graph_is_anchored():
    # keyframes right on the fixes, but a marginal below poseCovThreshold (what the 1e-6
    # odometry noise gives once a few GPS factors fixed the gauge): no factor, ever
    stamps = np.arange(1.0, 60.0, 1.0)
    assert _drive(_source("lio_sam"), stamps, pose_var=1.0) == []
    # while the gauge is free (LIO-SAM's 1e8 m^2 prior) the same rules do add them
    assert len(_drive(_source("lio_sam"), stamps, pose_var=1e8)) == 14
    # the innovation gate does not care how small the marginal is, only whether the fix agrees:
    # keyframes 1.6 m apart, one factor every 6.4 m (min_spacing 5 m)
    assert len(_drive(_source("innovation"), stamps, pose_var=1e-4)) == 14


def test_innovation_gate_refuses_a_multipath_jump_and_accepts_the_fixes_after_it():
    stamps = np.arange(1.0, 60.0, 1.0)
    src = _source("innovation")
    def jump(t: float) -> float:   # a 5 s reflection
        return 8.0 if 20.0 <= t < 25.0 else 0.0

    used = _drive(src, stamps, fix_offset=jump, pose_var=0.01)  # an anchored graph
    assert not any(20.0 <= m.t < 25.0 for m in used)
    assert any(m.t >= 25.0 for m in used)
    refused = [d for d in src.decisions if d.reason == "innovation"]
    assert {d.t for d in refused} == {20.0, 21.0, 22.0, 23.0, 24.0}
    assert all(abs(d.innovation[0] - 8.0) < 0.5 and d.chi2 > src.chi2_gate for d in refused)


def test_innovation_gate_widens_with_the_distance_since_the_last_fix():
    # a 3.5 m disagreement (chi2 12.3 against 1 m^2 of fix variance): refused right after a
    # used fix, accepted after 200 m without GPS
    # (drift_rate 2 % of 200 m = 4 m sigma on top of the 1 m^2 fix variance)
    src = _source("innovation", min_spacing=0.0)
    src.add_fix(_fix(0.0, 0.0))
    first = np.zeros(3)
    src.add_fix(_fix(10.0, 16.0))
    kw = dict(first_keyframe_position=first, pose_position_variances=np.array([1e-4, 1e-4]),
              position_covariance=np.eye(3) * 1e-4, velocity=np.zeros(3))
    assert src.factor_for(10.0, current_position=np.array([16.0, 0, 0]), **kw) is not None
    src.add_fix(_fix(11.0, 16.0 + 3.5))
    assert src.factor_for(11.0, current_position=np.array([16.0, 0, 0]), **kw) is None
    src.factor_for(100.0, current_position=np.array([216.0, 0, 0]), **kw)  # 200 m, no fix
    src.add_fix(_fix(101.0, 216.0 + 3.5))
    assert src.factor_for(101.0, current_position=np.array([216.0, 0, 0]), **kw) is not None


def test_a_lost_track_is_reanchored_after_lost_after_seconds_of_disagreement():
    stamps = np.arange(1.0, 60.0, 1.0)
    src = _source("innovation", lost_after=10.0)
    # the track jumps 40 m behind at t = 20 s and stays there
    used = _drive(src, stamps, track_error=lambda t: -40.0 if t >= 20.0 else 0.0, pose_var=0.01)
    reanchor = [d for d in src.decisions if d.reason == "reanchor"]
    # the script never corrects the track (no graph here): it is re-anchored every 10 s
    assert [d.t for d in reanchor] == pytest.approx([30.0, 41.0, 52.0])
    assert src.n_reanchored == 3 and any(m.t == pytest.approx(30.0) for m in used)
    assert all(d.reason == "innovation" for d in src.decisions if 20.0 <= d.t < 30.0)


def test_params_select_the_gate():
    assert gps_source_from_params(Params()).gate == "innovation"
    legacy = Params(gpsGate="lio_sam")
    src = gps_source_from_params(legacy)
    assert src.gate == "lio_sam" and src.max_time_offset == 0.2
    assert "gpsGate" in str(_errors(Params(gpsGate="kalman")))


def _errors(p: Params) -> list[str]:
    try:
        p.validate()
    except Exception as exc:
        return [str(exc)]
    return []

# ---------------------------------------------------------------- invalid fixes

COV = np.diag([4.0, 4.0, 9.0])


def source() -> GpsFactorSource:
    return GpsFactorSource(gps_cov_threshold=2.0, pose_cov_threshold=25.0, use_elevation=False)


def fix(t: float, lat: float = 40.5, lon: float = -74.45, alt: float = 30.0, status: int = 0,
        cov: np.ndarray = COV) -> GpsFix:
    return GpsFix(t=t, latitude=lat, longitude=lon, altitude=alt, covariance=cov, status=status)


def test_nan_no_fix_and_zero_fixes_are_ignored_and_counted():
    gps = source()
    nan = float("nan")
    bad = [fix(0.0, lat=nan), fix(0.1, alt=nan), fix(0.2, lon=float("inf")),
           fix(0.3, cov=np.full((3, 3), nan)), fix(0.4, lat=0.0, lon=0.0),
           fix(0.5, status=-1), fix(0.6, lat=0.0, lon=0.0, alt=0.0, status=-1)]
    assert all(gps.add_fix(f) is None for f in bad)
    # none of them set the datum: the first good fix does, at its own position
    m = gps.add_fix(fix(1.0))
    assert m is not None and np.allclose(m.enu, 0.0) and gps.enu is not None
    m = gps.add_fix(fix(2.0, lat=40.5 + 1e-4))
    assert np.all(np.isfinite(m.enu)) and abs(m.enu[1] - 11.1) < 0.1   # 1e-4 deg north
    assert gps.counts() == {"received": 9, "no_fix": 2, "invalid": 5, "valid": 2, "used": 0}


def test_the_first_fix_is_judged_against_the_datum_not_the_gauge_prior():
    """Before any GPS factor the marginal is LIO-SAM's 1e8 m^2 prior: a multipath fix 6 m off at
    the start passed against it and set the map's yaw. It is now judged against the datum fix's
    variance and the map's yaw uncertainty times the distance travelled."""
    stamps = np.arange(1.0, 40.0, 1.0)
    def burst(t: float) -> float:   # a reflection over the first fixes after the robot moved 5 m
        return 6.0 if 4.0 <= t < 7.0 else 0.0

    src = _source("innovation")
    used = _drive(src, stamps, fix_offset=burst, pose_var=1e8, duration=40.0)
    first = [d for d in src.decisions if 4.0 <= d.t < 7.0]
    assert first and all(d.reason == "innovation" and not d.accepted for d in first)
    assert used and used[0].t >= 7.0          # the first factor is a good fix
    assert abs(used[0].enu[0] - SPEED * used[0].t) < 1e-6
    # a good first fix 0.8 m off (inside datum + fix variance) is still accepted at once
    src = _source("innovation")
    used = _drive(src, stamps, fix_offset=lambda t: 0.8, pose_var=1e8, duration=40.0)
    assert used and used[0].t < 7.0


def test_a_datum_taken_after_the_track_moved_does_not_refuse_the_first_fixes():
    """GPS that comes up 20 s (32 m) into the run: its datum is not the map's start, so the
    first fixes cannot be judged against it; the first factor comes as soon as the 5 m rule
    allows, as before the datum check."""
    src = _source("innovation")
    first = np.zeros(3)
    kw = dict(first_keyframe_position=first, pose_position_variances=np.array([1e8, 1e8]),
              position_covariance=np.eye(3) * 1e8, velocity=np.array([SPEED, 0.0, 0.0]))
    for t in np.arange(1.0, 21.0):
        assert src.factor_for(t, current_position=np.array([SPEED * t, 0, 0]), **kw) is None
    used = []
    for t in np.arange(20.0, 30.0):
        src.add_fix(_fix(t, SPEED * (t - 20.0)))   # ENU from the late datum
        m = src.factor_for(t + 0.05, current_position=np.array([SPEED * (t + 0.05), 0, 0]), **kw)
        if m is not None:
            used.append(m)
    assert used and used[0].t == pytest.approx(21.0)
    assert not any(d.reason == "innovation" for d in src.decisions)


# ---------------------------------------------------------------- re-anchoring: drift or multipath

def _bursts(rng: np.random.Generator, t0: float, t1: float) -> dict[float, np.ndarray]:
    """Multipath from t0 to t1 with no clean fix between: bursts of 1-4 fixes at 1 Hz, each burst
    one jump of 8-17 m in a random direction (a reflection the receiver tracks for a while)."""
    jumps, t = {}, t0
    while t < t1:
        norm, heading = rng.uniform(8.0, 17.0), rng.uniform(0.0, 2 * np.pi)
        jump = norm * np.array([np.cos(heading), np.sin(heading)])
        for _ in range(int(rng.integers(1, 5))):
            jumps[t] = jump
            t += 1.0
    return jumps


def _run(src: GpsFactorSource, *, track_error, fix_error, duration=60.0, seed=0,
         datum_error=(0.0, 0.0)):
    """1 Hz fixes (noise 0.5 m per axis, datum at t = 0) of a sensor driving east at 1.6 m/s, a
    keyframe at each fix, its position off by ``track_error(t)`` (east, north); the fixes off by
    ``fix_error(t)`` on top of their noise, the datum fix by ``datum_error``. The gate's decisions
    go to a DivergenceMonitor (its defaults: 3 fixes over 10 s). Returns {stamp: (measurement,
    true position)}, the monitor."""
    rng = np.random.default_rng(seed)
    mon = DivergenceMonitor()
    src.add_fix(_fix(0.0, *datum_error))
    used = {}
    kw = dict(first_keyframe_position=np.zeros(3), pose_position_variances=np.array([0.01, 0.01]),
              position_covariance=np.eye(3) * 0.01, velocity=np.array([SPEED, 0.0, 0.0]))
    for t in np.arange(1.0, duration):
        truth = np.array([SPEED * t, 0.0])
        e, n = truth + np.asarray(fix_error(t), dtype=float) + rng.normal(0.0, 0.5, 2)
        src.add_fix(_fix(t, e, n))
        track = truth + np.asarray(track_error(t), dtype=float)
        n_decisions = len(src.decisions)
        m = src.factor_for(t, current_position=np.array([track[0], track[1], 0.0]), **kw)
        for d in src.decisions[n_decisions:]:
            mon.add_gps(t, d.innovation, d.reason)
        if m is not None:
            used[t] = (m, truth)
    return used, mon


def test_a_drifted_track_is_reanchored_on_the_offset_the_refused_fixes_agree_on():
    """The odometry jumps 12 m (north-west) at 20 s and stays there: every fix is refused, by
    the same offset; after lost_after (15 s) the track is re-anchored onto that offset."""
    src = _source("innovation")
    offset = 12.0 * np.array([-np.cos(0.5), np.sin(0.5)])       # the track's error
    used, mon = _run(src, track_error=lambda t: offset if t >= 20.0 else np.zeros(2),
                     fix_error=lambda t: np.zeros(2))
    reanchors = [d for d in src.decisions if d.reason == "reanchor"]
    assert reanchors and reanchors[0].t == pytest.approx(35.0)
    assert all(d.reason == "innovation" for d in src.decisions if 20.0 <= d.t < 35.0)
    m, truth = used[35.0]
    assert np.linalg.norm(m.enu[:2] - truth) < 1.0      # where the sensor is, not where the track is
    # the robust estimate: the median offset of the 15 refused fixes, within their noise / sqrt(15)
    assert np.linalg.norm(m.enu[:2] - truth) < 0.4
    assert mon.lost and mon.events[0].rule == "gps" and mon.lost_at == pytest.approx(30.0)


def test_multipath_around_a_right_track_is_refused_and_never_reanchors():
    """40 s of fixes jumping 8-17 m in random directions (no clean fix between) while the
    odometry is right: refused, never re-anchored, and the track is not declared lost."""
    src = _source("innovation")
    jumps = _bursts(np.random.default_rng(3), 15.0, 60.0)
    used, mon = _run(src, track_error=lambda t: np.zeros(2),
                     fix_error=lambda t: jumps.get(t, np.zeros(2)))
    assert src.n_reanchored == 0
    assert not any(t in jumps for t in used)             # no jump became a factor
    judged = [d for d in src.decisions if d.t in jumps]
    assert len(judged) == 45 and all(not d.accepted for d in judged)
    assert sum(d.reason == "multipath" for d in judged) >= 30
    assert not mon.lost, mon.events


def test_multipath_then_a_genuine_drift_reanchors_to_the_drift():
    """Multipath bursts from 10 to 40 s (the track right), then the odometry off by 12 m (south)
    from 40 s with clean fixes: no re-anchor on the multipath, one on the drift's offset."""
    src = _source("innovation")
    jumps = _bursts(np.random.default_rng(5), 10.0, 40.0)
    offset = np.array([0.0, -12.0])
    used, mon = _run(src, track_error=lambda t: offset if t >= 40.0 else np.zeros(2),
                     fix_error=lambda t: jumps.get(t, np.zeros(2)), duration=70.0)
    reanchors = [d for d in src.decisions if d.reason == "reanchor"]
    assert reanchors and all(d.t >= 40.0 for d in reanchors)
    # the refusals since 10 s are scattered until 70 % of the last 15 s agree on the drift
    assert reanchors[0].t <= 40.0 + 15.0
    m, truth = used[reanchors[0].t]
    assert np.linalg.norm(m.enu[:2] - truth) < 1.0
    assert not any(t in jumps for t in used)
    assert mon.lost and mon.lost_at >= 40.0


def test_reanchor_agreement_is_a_validated_parameter():
    assert gps_source_from_params(Params(gpsReanchorAgreement=0.9)).reanchor_agreement == 0.9
    assert "gpsReanchorAgreement" in str(_errors(Params(gpsReanchorAgreement=0.0)))
    assert "gpsReanchorAgreement" in str(_errors(Params(gpsReanchorAgreement=1.5)))


def test_the_second_fix_is_judged_against_the_datum_while_the_map_yaw_is_free():
    """One GPS factor fixes a point of the map, not its yaw: the marginal of the next keyframe
    is then wide across the track (111 m^2 north, 5 m on, in a vehicle-urban run), and a
    multipath fix 18 m north passed it (chi2 4.6). Judged against the datum and the heading's
    0.1 rad it is refused; a good fix still passes, and an anchored marginal still decides."""
    def second(north_error: float, marginal: np.ndarray):
        src = _source("innovation", min_spacing=0.0)
        src.add_fix(_fix(0.0, 0.0))
        kw = dict(first_keyframe_position=np.zeros(3), velocity=np.zeros(3))
        src.add_fix(_fix(6.0, 9.6))
        assert src.factor_for(6.0, current_position=np.array([9.6, 0, 0]),
                              pose_position_variances=np.array([1e8, 1e8]),
                              position_covariance=np.eye(3) * 1e8, **kw) is not None
        src.add_fix(_fix(9.0, 14.4, north_error))
        m = src.factor_for(9.0, current_position=np.array([14.4, 0, 0]),
                           pose_position_variances=np.diag(marginal)[:2],
                           position_covariance=marginal, **kw)
        return m, src.decisions[-1]

    free_yaw = np.diag([1.3, 111.0, 1.1])
    m, d = second(18.0, free_yaw)
    assert m is None and d.reason == "innovation" and d.chi2 > 50
    m, d = second(1.0, free_yaw)
    assert m is not None and d.reason == "accepted"
    m, d = second(3.5, np.eye(3) * 1e-4)       # anchored: the marginal (tighter) decides
    assert m is None and d.reason == "innovation"


def test_a_multipath_datum_is_moved_by_the_offset_the_first_fixes_agree_on():
    """The datum (the first fix, never judged) is a reflection 19 m north; the track is right
    and every later fix is good, but all of them sit 19 m south of the datum's frame, and some
    are multipath too. No factor is in yet, so it is the datum that is off: after 5 fixes that
    agree it is moved by their offset, the good fixes are used from then on, no re-anchor, and
    the run is not lost (a gps_datum warning)."""
    src = _source("innovation")
    datum_error = np.array([0.0, 19.0])
    jumps = {9.0: np.array([3.0, -20.0]), 20.0: np.array([-13.0, 0.0]),
             23.0: np.array([10.0, -13.0]), 24.0: np.array([10.0, -13.0])}
    used, mon = _run(src, track_error=lambda t: np.zeros(2), datum_error=datum_error,
                     fix_error=lambda t: jumps.get(t, np.zeros(2)))
    shifts = [d for d in src.decisions if d.reason == "datum_shift"]
    assert len(shifts) == 1 and shifts[0].t < 15.0
    assert np.linalg.norm(src.datum_shift[:2] + datum_error) < 1.0
    assert src.n_reanchored == 0 and not any(t in jumps for t in used)
    # the factors are where the sensor is in the map (which starts at the true start)
    assert len(used) >= 5 and all(np.linalg.norm(m.enu[:2] - truth) < 2.0
                                  for m, truth in used.values())
    assert not mon.lost and [e.rule for e in mon.events] == ["gps_datum"]
