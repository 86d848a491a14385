"""Issue 11's goal check on hand-made rows: the issue's own park and urban tables, whose curve
values and margins are worked out by hand below."""
from __future__ import annotations

import math

import pytest

from adaptive_lio_sam.core.static_curve import goal_check, static_curve


def row(label, cycles, ate, *, interval=None, status="ok"):
    return {"label": label, "kind": "static" if interval is not None else "policy",
            "interval": interval, "cycles": cycles, "ate": ate, "status": status}


# issue 11, park table (held-out bag, 90 s)
PARK = [row("static_0.1s", 898, 0.056, interval=0.1), row("static_0.5s", 180, 0.064, interval=0.5),
        row("static_1s", 90, 0.074, interval=1.0), row("static_2s", 45, 0.106, interval=2.0),
        row("threshold", 630, 0.054), row("adaptive", 342, 0.064), row("budget", 235, 0.059)]
# issue 11, urban table: 2.0 s lost the track
URBAN = [row("static_0.1s", 598, 0.039, interval=0.1), row("static_0.5s", 120, 0.026, interval=0.5),
         row("static_1s", 60, 0.032, interval=1.0),
         row("static_2s", 30, 150.7, interval=2.0, status="fail"),
         row("threshold", 359, 0.075), row("adaptive", 247, 0.044), row("budget", 97, 0.421)]


def test_the_issues_park_margins() -> None:
    check = goal_check(PARK)
    # budget, 235 cycles, between 180 (0.064 m) and 898 (0.056 m):
    # w = ln(235/180) / ln(898/180) = 0.26664 / 1.60721 = 0.16590; curve = 0.064 - 0.008 w
    b = check.row("budget")
    assert b.curve_ate == pytest.approx(0.0626728, abs=1e-7)
    assert b.margin_percent == pytest.approx(-5.860, abs=1e-3)       # the issue: "about 6 % below"
    a = check.row("adaptive")    # w = ln(342/180) / 1.60721 = 0.39936
    assert a.margin_percent == pytest.approx(5.254, abs=1e-3)         # "adaptive 5 % above"
    assert b.ratio_to_best_static == pytest.approx(0.059 / 0.056)
    assert b.cycles_percent == pytest.approx(100 * 235 / 898)          # 26.2 %
    # none meets the goal: budget is only 5.9 % below; threshold uses 70 % of the cycles
    assert [r.goal for r in check.rows] == [False, False, False]
    assert (b.below_curve, b.within_ratio, b.within_cycles) == (False, True, True)
    t = check.row("threshold")
    assert (t.below_curve, t.within_ratio, t.within_cycles) == (False, True, False)
    assert check.reference == ("static_0.1s", 898)
    assert check.curve.best.label == "static_0.1s"


def test_a_lost_static_run_is_no_point_of_the_curve() -> None:
    check = goal_check(URBAN)
    assert [p.label for p in check.curve.points] == ["static_1s", "static_0.5s", "static_0.1s"]
    assert check.curve.excluded[0][0] == "static_2s" and "fail" in check.curve.excluded[0][1]
    assert check.curve.cycle_range == (60, 598)
    # budget, 97 cycles: between 60 (0.032) and 120 (0.026): w = ln(97/60) / ln 2 = 0.69290
    b = check.row("budget")
    assert b.curve_ate == pytest.approx(0.032 - 0.006 * math.log(97 / 60) / math.log(2))
    assert b.curve_ate == pytest.approx(0.0278419, abs=1e-7)
    assert b.margin_percent == pytest.approx(1412.11, abs=0.01)
    # the best static ATE is 0.5 s's 0.026 m, not the lost 2.0 s run's
    assert check.row("adaptive").ratio_to_best_static == pytest.approx(0.044 / 0.026)
    assert not any(r.goal for r in check.rows)


def test_a_policy_that_meets_the_goal() -> None:
    # 150 cycles between 90 (0.074) and 180 (0.064): curve = 0.074 - 0.010 ln(150/90)/ln 2
    # = 0.0666303; 0.050 m is 24.96 % below, 0.89x the best static, 16.7 % of the cycles
    check = goal_check([*PARK[:4], row("recommended", 150, 0.050)])
    r = check.row("recommended")
    assert r.curve_ate == pytest.approx(0.0666303, abs=1e-7)
    assert r.margin_percent == pytest.approx(-24.959, abs=1e-3)
    assert (r.below_curve, r.within_ratio, r.within_cycles, r.goal) == (True, True, True, True)


def test_each_criterion_at_its_bound() -> None:
    statics = [row("s01", 1000, 0.10, interval=0.1), row("s05", 100, 0.10, interval=0.5)]
    # a flat curve at 0.10 m: exactly 10 % below, exactly 30 % of the cycles
    r = goal_check([*statics, row("p", 300, 0.09)]).row("p")
    assert r.margin_percent == pytest.approx(-10.0) and r.cycles_percent == pytest.approx(30.0)
    assert r.goal
    assert not goal_check([*statics, row("p", 301, 0.09)]).row("p").within_cycles
    assert not goal_check([*statics, row("p", 300, 0.0901)]).row("p").below_curve
    # the ratio bound: the best static is 0.05 m at 0.1 s, the curve rises to 0.5 m
    steep = [row("s01", 1000, 0.05, interval=0.1), row("s05", 100, 0.5, interval=0.5)]
    # at 200 cycles the curve is 0.05 + 0.45 ln(1000/200)/ln 10 = 0.36453: 0.061 is far below
    # it but 1.22x the best static ATE
    r = goal_check([*steep, row("p", 200, 0.061)]).row("p")
    assert r.below_curve and not r.within_ratio and not r.goal


def test_outside_the_curve_range_there_is_no_value() -> None:
    check = goal_check([*PARK[:4], row("cheap", 30, 0.05), row("dear", 900, 0.05)])
    for label, cycles in (("cheap", 30), ("dear", 900)):
        r = check.row(label)
        assert r.curve_ate is None and r.margin_percent is None and not r.goal
        assert f"{cycles} cycles are outside the static curve's range 45-898" in r.notes[0]
    # at the range's ends the curve is the end point itself
    assert static_curve(PARK).ate_at(45) == pytest.approx(0.106)
    assert static_curve(PARK).ate_at(898) == pytest.approx(0.056)


def test_only_the_issues_intervals_unless_asked() -> None:
    rows = [*PARK[:4], row("static_0.3s", 300, 0.01, interval=0.3)]
    assert "static_0.3s" not in [p.label for p in static_curve(rows).points]
    assert "static_0.3s" in [p.label for p in static_curve(rows, intervals=None).points]


def test_a_failed_policy_never_meets_the_goal_and_missing_statics_are_said() -> None:
    r = goal_check([*PARK[:4], row("budget", 150, 0.05, status="fail")]).row("budget")
    assert r.margin_percent == pytest.approx(-24.959, abs=1e-3) and not r.goal
    assert r.notes == ("status fail",)
    r = goal_check([row("budget", 150, 0.05)]).row("budget")
    assert (r.curve_ate, r.ratio_to_best_static, r.cycles_percent) == (None, None, None)
    assert any("no usable static run" in n for n in r.notes)
