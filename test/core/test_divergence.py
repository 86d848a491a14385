"""Lost-track detection on scripted sequences of mapping cycles and GPS innovations."""
from __future__ import annotations

import numpy as np
import pytest

from adaptive_lio_sam.core.divergence import DivergenceMonitor


def test_good_cycles_raise_nothing_and_a_failing_window_marks_the_track_lost():
    mon = DivergenceMonitor(window=10, bad_share=0.5)
    mon.add_cycle(0.0, "first_scan", False)
    for k in range(1, 21):
        assert mon.add_cycle(0.1 * k, "converged", False) is None
    assert not mon.lost
    # then alternating too-few-correspondence / degenerate cycles, as in the lost 2.0 s run
    fired = []
    for k in range(21, 41):
        status = "too_few_correspondences" if k % 2 else "converged"
        ev = mon.add_cycle(0.1 * k, status, degenerate=(k % 2 == 0))
        if ev is not None:
            fired.append((k, ev))
    # failures at the odd cycles: 5 of the window (the share) from cycle 29 on; the degenerate
    # even ones reach the share at 30, a warning beside the loss
    assert [(k, ev.rule) for k, ev in fired] == [(29, "registration"), (30, "weak_geometry")]
    ev = fired[0][1]
    assert mon.lost and mon.lost_at == ev.stamp == pytest.approx(2.9)
    assert ev.rule == "registration" and "5 of the last 10" in ev.evidence
    assert "4 degenerate" in ev.evidence
    s = mon.summary()
    assert s["track_lost"] and s["lost_after_s"] == pytest.approx(2.9) and s["bad_registration_cycles"] == 10
    assert s["degenerate_cycles"] == 10


def test_degenerate_cycles_are_a_warning_not_a_lost_track():
    """A corridor: most cycles degenerate, every one converged (the track holds across)."""
    mon = DivergenceMonitor(window=10, bad_share=0.5)
    mon.add_cycle(0.0, "first_scan", False)
    events = [mon.add_cycle(0.1 * k, "converged", degenerate=k % 4 != 0) for k in range(1, 31)]
    fired = [e for e in events if e is not None]
    assert [e.rule for e in fired] == ["weak_geometry"]      # one warning per episode
    assert "degenerate" in fired[0].evidence and "drift along it" in fired[0].evidence
    assert not mon.lost and mon.lost_at is None
    s = mon.summary()
    assert s["track_lost"] is False and s["evidence"] is None
    assert [e["rule"] for e in s["events"]] == ["weak_geometry"]
    # a loss later in the run is still one
    for k in range(31, 41):
        mon.add_cycle(0.1 * k, "too_few_features", degenerate=False)
    assert mon.lost and mon.summary()["evidence"].startswith("5 of the last 10")


def test_gps_disagreement_must_persist_and_a_reanchor_is_an_event():
    mon = DivergenceMonitor(gps_bound=10.0, gps_count=3, gps_span_s=2.0)
    far, near = np.array([30.0, 40.0, 0.0]), np.array([2.0, 1.0, 0.0])
    # two far fixes then a good one: a multipath pair, not a lost track
    assert mon.add_gps(1.0, far, "innovation") is None
    assert mon.add_gps(2.0, far, "innovation") is None
    assert mon.add_gps(3.0, near, "accepted") is None
    assert not mon.lost
    for t in (4.0, 5.0):
        assert mon.add_gps(t, far * t / 4.0, "innovation") is None
    ev = mon.add_gps(6.0, far * 1.5, "innovation")
    assert ev is not None and ev.rule == "gps" and ev.stamp == 6.0
    assert "3 GPS fixes in a row over 2.0 s" in ev.evidence and "50.0-75.0 m" in ev.evidence
    assert mon.add_gps(7.0, far * 2, "innovation") is None  # same episode: one event
    ev = mon.add_gps(8.0, far * 2, "reanchor")
    assert ev is not None and ev.rule == "gps_reanchor" and "100.0 m" in ev.evidence
    assert [e.rule for e in mon.events] == ["gps", "gps_reanchor"] and mon.lost_at == 6.0


def test_a_multipath_burst_is_not_a_lost_track_but_a_persistent_disagreement_is():
    """A burst of 5 fixes at 1 Hz off by 15-20 m (a reflection the receiver tracks for a few
    seconds) while the track is fine raises nothing; 12 s of growing disagreement does."""
    mon = DivergenceMonitor()          # defaults: 3 fixes over at least 10 s beyond 10 m
    for k in range(5):
        assert mon.add_gps(10.0 + k, np.array([15.0 + k, 5.0, 0.0]), "innovation") is None
    assert mon.add_gps(15.0, np.array([1.0, 0.5, 0.0]), "accepted") is None
    assert not mon.lost
    fired = [t for t in range(20, 40)
             if mon.add_gps(float(t), np.array([2.0 * (t - 14), 0.0, 0.0]), "innovation")]
    # beyond 10 m from t = 20 on (12 m): the span reaches 10 s at t = 30
    assert fired == [30] and mon.lost_at == 30.0
    assert "11 GPS fixes in a row over 10.0 s" in mon.events[0].evidence


def test_fixes_the_innovation_gate_keeps_refusing_mark_the_track_lost_below_the_metre_bound():
    """The stress-unit run: the track jumped 4-6 m, every fix refused by the gate (chi2 10-22)
    for 13 s; a 5 s burst of refusals (multipath) and accepted fixes 5 m off are no loss."""
    off = np.array([-5.0, 2.5, 0.0])
    burst = DivergenceMonitor(gps_bound=10.0, gps_count=3, gps_span_s=10.0)
    for t in range(20, 26):
        assert burst.add_gps(float(t), off, "innovation") is None
    burst.add_gps(26.0, np.array([0.3, 0.2, 0.0]), "accepted")   # agreement ends the run
    for t in range(27, 33):
        assert burst.add_gps(float(t), off, "innovation") is None
    assert not burst.lost

    accepted = DivergenceMonitor(gps_bound=10.0, gps_count=3, gps_span_s=10.0)
    for t in range(20, 40):
        assert accepted.add_gps(float(t), off, "accepted") is None
    assert not accepted.lost

    lost = DivergenceMonitor(gps_bound=10.0, gps_count=3, gps_span_s=10.0)
    events = [lost.add_gps(float(t), off, "innovation") for t in range(22, 36)]
    fired = [e for e in events if e is not None]
    assert len(fired) == 1 and fired[0].rule == "gps" and fired[0].stamp == pytest.approx(32.0)
    assert "refused by the innovation gate" in fired[0].evidence and "5.6-5.6 m" in fired[0].evidence
    assert lost.lost and lost.lost_at == pytest.approx(32.0)


def test_scattered_refusals_are_no_lost_track_until_the_refused_fixes_agree():
    """The GPS gate labels refusals ``multipath`` while the refused fixes scatter (no common
    offset): 20 s of them raise nothing; once they agree (``innovation``) the run that was
    going fires at once, its span counted from the first refusal."""
    mon = DivergenceMonitor()          # 3 fixes over at least 10 s
    rng = np.random.default_rng(1)
    for t in range(10, 30):
        jump = rng.uniform(8.0, 17.0) * np.array([np.cos(t), np.sin(t), 0.0])
        assert mon.add_gps(float(t), jump, "multipath") is None
    assert not mon.lost
    ev = mon.add_gps(30.0, np.array([0.0, -12.0, 0.0]), "innovation")
    assert ev is not None and ev.rule == "gps" and mon.lost_at == 30.0
    assert "21 GPS fixes in a row over 20.0 s" in ev.evidence
    # an accepted fix ends the run; multipath alone again raises nothing
    mon2 = DivergenceMonitor()
    mon2.add_gps(40.0, np.array([0.5, 0.2, 0.0]), "accepted")
    assert all(mon2.add_gps(float(t), np.array([15.0, 0.0, 0.0]), "multipath") is None
               for t in range(41, 60))
    assert not mon2.lost
