from __future__ import annotations

import numpy as np

from adaptive_lio_sam.core.geodesy import LocalENU, ecef_to_lla, lla_to_ecef


def test_ecef_known_points():
    # equator / prime meridian is (a, 0, 0); the north pole is (0, 0, b)
    assert np.allclose(lla_to_ecef(0, 0, 0), [6378137.0, 0, 0])
    assert np.allclose(lla_to_ecef(90, 0, 0), [0, 0, 6356752.314245], atol=1e-3)


def test_lla_round_trip_submillimetre():
    rng = np.random.default_rng(0)
    lla = np.stack([rng.uniform(-80, 80, 100), rng.uniform(-180, 180, 100), rng.uniform(-100, 3000, 100)], -1)
    back = ecef_to_lla(lla_to_ecef(lla[:, 0], lla[:, 1], lla[:, 2]))
    assert np.abs(back[:, :2] - lla[:, :2]).max() < 1e-8  # degrees, ~1 mm
    assert np.abs(back[:, 2] - lla[:, 2]).max() < 1e-3


def test_enu_axes_and_distances():
    enu = LocalENU(40.0, -74.0, 50.0)
    assert np.allclose(enu.to_enu(40.0, -74.0, 50.0), 0, atol=1e-6)
    # one arc-second of latitude is about 30.8 m north at 40 deg; longitude goes east
    north = enu.to_enu(40.0 + 1 / 3600, -74.0, 50.0)
    east = enu.to_enu(40.0, -74.0 + 1 / 3600, 50.0)
    assert 30.7 < north[1] < 30.9 and abs(north[0]) < 1e-6
    assert 23.6 < east[0] < 23.8 and abs(east[1]) < 1e-3
    up = enu.to_enu(40.0, -74.0, 60.0)
    assert np.allclose(up, [0, 0, 10], atol=1e-6)
    pts = np.array([[100.0, -250.0, 3.0], [1500.0, 800.0, -20.0]])
    assert np.allclose(enu.to_enu(*enu.to_lla(pts).T), pts, atol=1e-4)
