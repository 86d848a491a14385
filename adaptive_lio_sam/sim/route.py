"""Planar routes the sensor follows, and the speed along them.

A :class:`Route` is a path sampled every ``ds`` metres of arc length with its heading and
curvature. It is only a guide: the exact trajectory is the smooth spline fitted to it in
:mod:`adaptive_lio_sam.sim.trajectory`, so small numerical roughness here never reaches the
IMU. Routes start at the world origin heading along +x (east).
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from scipy.ndimage import maximum_filter1d

from .presets import SimConfig, SimError

__all__ = ["Route", "StreetGrid", "SpeedProfile", "speed_profile", "build_route"]

_DS = 0.05  # m between route samples


@dataclass
class StreetGrid:
    """Street centre lines at ``x = x0 + i * pitch`` and ``y = y0 + j * pitch``."""

    x0: float
    y0: float
    pitch: float
    i_range: tuple[int, int]  # inclusive street indices along x
    j_range: tuple[int, int]
    road_half_width: float = 5.0
    lane_offset: float = 2.0  # m right of the centre line, where the car drives


@dataclass
class Route:
    """A path to drive, sampled every ``ds`` metres (``lap_length`` is the whole length for
    a zigzag)."""

    xy: np.ndarray          # (N, 2) every ds metres along the path
    heading: np.ndarray     # (N,) rad, unwrapped, direction of travel
    curvature: np.ndarray   # (N,) 1/m, positive to the left
    ds: float
    kind: str               # "loop", "zigzag" or "straight"
    lap_length: float       # m of one lap for a loop (the path continues past its start)
    trail_xy: np.ndarray    # the path the world keeps free (one lap for a loop)
    streets: StreetGrid | None = None
    stop_at_end: bool = True
    info: dict = field(default_factory=dict)

    @property
    def length(self) -> float:
        return self.ds * (self.xy.shape[0] - 1)

    def sample(self, s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Position (..., 2), heading and curvature at arc lengths ``s`` (clamped)."""
        grid = np.arange(self.xy.shape[0]) * self.ds
        s = np.clip(np.asarray(s, dtype=float), 0.0, self.length)
        xy = np.stack([np.interp(s, grid, self.xy[:, 0]), np.interp(s, grid, self.xy[:, 1])], -1)
        return xy, np.interp(s, grid, self.heading), np.interp(s, grid, self.curvature)


@dataclass
class SpeedProfile:
    """Speed along a route under the acceleration, turn-rate and lateral limits."""

    s: np.ndarray       # (N,) m
    v: np.ndarray       # (N,) m/s
    t: np.ndarray       # (N,) s since the motion started
    cruise: float

    @property
    def duration(self) -> float:
        return float(self.t[-1])

    def at(self, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Arc length and speed at times ``t`` since the start of the motion (clamped)."""
        t = np.asarray(t, dtype=float)
        return np.interp(t, self.t, self.s), np.interp(t, self.t, self.v)


def _from_points(points: np.ndarray, ds: float = _DS) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Resample a dense polyline every ``ds`` of arc length; heading and curvature."""
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    keep = np.concatenate([[True], seg > 1e-9])
    points = points[keep]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(points, axis=0), axis=1))])
    s = np.arange(0.0, cum[-1], ds)
    xy = np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], -1)
    d = np.gradient(xy, ds, axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    return xy, heading, np.gradient(heading, ds)


def _filleted(waypoints: np.ndarray, radius: float | np.ndarray, step: float = 0.02) -> np.ndarray:
    """Dense polyline through ``waypoints`` with every corner replaced by a circular arc of
    ``radius`` (one value, or one per interior waypoint), shrunk where segments are short."""
    radii = np.broadcast_to(np.asarray(radius, dtype=float), (max(len(waypoints) - 2, 0),))
    last = len(waypoints) - 3
    pts = [waypoints[0]]
    for k, (a, b, c) in enumerate(zip(waypoints[:-2], waypoints[1:-1], waypoints[2:], strict=True)):
        u, w = b - a, c - b
        lu, lw = np.linalg.norm(u), np.linalg.norm(w)
        u, w = u / lu, w / lw
        turn = math.atan2(u[0] * w[1] - u[1] * w[0], float(np.dot(u, w)))
        if abs(turn) < 1e-6:
            pts.append(b)
            continue
        # a segment between two corners is shared by both arcs; the first and last are not
        avail = min(lu if k == 0 else 0.5 * lu, lw if k == last else 0.5 * lw)
        r = min(radii[k], 0.95 * avail / math.tan(abs(turn) / 2))
        d = r * math.tan(abs(turn) / 2)
        p0 = b - u * d
        left = np.array([-u[1], u[0]]) * np.sign(turn)
        centre = p0 + left * r
        a0 = math.atan2(p0[1] - centre[1], p0[0] - centre[0])
        n = max(2, int(abs(turn) * r / step))
        ang = a0 + np.linspace(0.0, turn, n)
        pts.extend(np.stack([centre[0] + r * np.cos(ang), centre[1] + r * np.sin(ang)], -1))
    pts.append(waypoints[-1])
    return _densify(np.vstack(pts), step)


def _densify(points: np.ndarray, step: float) -> np.ndarray:
    seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, cum[-1], max(2, int(cum[-1] / step) + 1))
    return np.stack([np.interp(s, cum, points[:, 0]), np.interp(s, cum, points[:, 1])], -1)


def _offset_right(points: np.ndarray, d: float) -> np.ndarray:
    """Waypoints moved ``d`` to the right of the direction of travel (mitred corners)."""
    seg = np.diff(points, axis=0)
    seg /= np.linalg.norm(seg, axis=1, keepdims=True)
    right = np.stack([seg[:, 1], -seg[:, 0]], -1)
    n_prev = np.vstack([right[:1], right])
    n_next = np.vstack([right, right[-1:]])
    bis = n_prev + n_next
    bis /= np.linalg.norm(bis, axis=1, keepdims=True)
    cos_half = np.sum(bis * n_next, axis=1)
    return points + bis * (d / cos_half)[:, None]


# ---------------------------------------------------------------------------- speed
def speed_profile(route: Route, cfg: SimConfig) -> SpeedProfile:
    """Fastest speed along ``route`` that starts from rest, stays below the cruise speed, the
    turn-rate and lateral-acceleration limits, and (for loops) stops at the end."""
    # the largest curvature within +-0.5 m: the speed is already low when a curve begins, so
    # the spline's slight blur of the speed cannot overshoot the turn-rate limit
    window = 2 * int(round(0.5 / route.ds)) + 1
    kappa = np.maximum(maximum_filter1d(np.abs(route.curvature), window, mode="nearest"), 1e-9)
    cap = np.minimum.reduce([
        np.full_like(kappa, cfg.speed),
        math.radians(cfg.max_turn_rate_deg) / kappa,
        np.sqrt(cfg.max_lateral_accel / kappa),
    ])
    w_cap = cap ** 2
    w_cap[0] = 0.0
    n = w_cap.shape[0]
    step = 2.0 * cfg.max_accel * route.ds * np.arange(n)
    # v_i^2 = min(cap_i^2, v_{i-1}^2 + 2 a ds) is a running minimum once the ramp is removed
    w = np.minimum.accumulate(w_cap - step) + step
    if route.stop_at_end:
        w_cap_b = w_cap[::-1].copy()
        w_cap_b[0] = 0.0
        wb = (np.minimum.accumulate(w_cap_b - step) + step)[::-1]
        w = np.minimum(w, wb)
    v = np.sqrt(np.maximum(w, 0.0))
    dt = 2.0 * route.ds / np.maximum(v[1:] + v[:-1], 1e-9)
    t = np.concatenate([[0.0], np.cumsum(dt)])
    return SpeedProfile(s=np.arange(n) * route.ds, v=v, t=t, cruise=cfg.speed)


# ---------------------------------------------------------------------------- routes
def _park_loop(lap: float, rng: np.random.Generator, overlap: float) -> Route:
    # a winding trail: corners around a rough ellipse, rounded with 2.5-7 m radii
    n = 11
    ang = 2.0 * math.pi * (np.arange(n) + rng.uniform(-0.3, 0.3, n)) / n
    aspect = rng.uniform(1.1, 1.4)
    rad = rng.uniform(0.75, 1.15, n)
    unit = np.stack([aspect * rad * np.cos(ang), rad * np.sin(ang) / aspect], -1)
    ring = np.vstack([unit, unit[:1]])
    perimeter = float(np.sum(np.linalg.norm(np.diff(ring, axis=0), axis=1)))
    corners = unit * (lap / perimeter)
    radii = rng.uniform(2.5, 7.0, n)
    # start halfway along the last edge so that the start is on a straight, heading east
    mid = 0.5 * (corners[-1] + corners[0])
    two_laps = np.vstack([mid, corners, mid, corners, mid])
    dense = _filleted(two_laps, np.concatenate([radii, [0.0], radii]))
    d0 = dense[1] - dense[0]
    a = -math.atan2(d0[1], d0[0])
    rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
    dense = (dense - dense[0]) @ rot.T
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(dense, axis=0), axis=1))])
    lap_len = float(cum[-1] / 2.0)
    xy, heading, curvature = _from_points(dense[cum <= lap_len + overlap])
    return Route(xy=xy, heading=heading, curvature=curvature, ds=_DS, kind="loop",
                 lap_length=lap_len, trail_xy=dense[cum <= lap_len + 0.5], stop_at_end=True)


def _zigzag_radius(cfg: SimConfig) -> float:
    # the tightest corner the limits allow at cruise speed: turns reach max_turn_rate
    omega = math.radians(cfg.max_turn_rate_deg)
    return max(cfg.speed / omega, cfg.speed ** 2 / cfg.max_lateral_accel, 1.0)


def _park_zigzag(cfg: SimConfig, rng: np.random.Generator) -> Route:
    r = _zigzag_radius(cfg)
    # first straight just long enough to reach cruise speed, so the first fast turn comes early
    # corners of up to 105 deg need r * tan(52.5 deg) = 1.3 r of straight before the arc: the
    # first turn begins right after reaching cruise speed
    first = cfg.speed ** 2 / (2 * cfg.max_accel) + 0.2 + 1.4 * r
    seg = max(2.8 * r + 1.0, 2.0 * cfg.speed)
    total = cfg.speed * cfg.duration * 1.3 + 20.0
    pts, heading, sign = [np.zeros(2)], 0.0, 1.0
    pts.append(np.array([first, 0.0]))
    length = first
    while length < total:
        heading += sign * math.radians(rng.uniform(75.0, 105.0))
        sign = -sign
        pts.append(pts[-1] + seg * np.array([math.cos(heading), math.sin(heading)]))
        length += seg
    dense = _filleted(np.array(pts), r)
    xy, hd, kappa = _from_points(dense)
    return Route(xy=xy, heading=hd, curvature=kappa, ds=_DS, kind="zigzag", lap_length=xy.shape[0] * _DS,
                 trail_xy=dense, stop_at_end=False, info={"turn_radius": r})


_URBAN_CORNER_RADIUS = 9.0


def _urban_blocks(lap: float) -> tuple[int, int, float]:
    # pick the block count whose pitch is closest to a typical 60 m city block
    best = None
    for nx, ny in ((1, 1), (2, 1), (3, 2), (4, 3), (6, 4), (8, 6)):
        pitch = lap / (2.0 * (nx + ny))
        score = abs(math.log(pitch / 60.0))
        if best is None or score < best[0]:
            best = (score, nx, ny, pitch)
    _, nx, ny, pitch = best
    return nx, ny, max(pitch, 25.0)


def _urban_loop(lap: float, overlap: float) -> Route:
    nx, ny, p = _urban_blocks(lap)
    lane = 2.0
    corners = np.array([[0, 0], [nx * p, 0], [nx * p, ny * p], [0, ny * p]], dtype=float)
    # counter-clockwise, driving on the right: start in the middle of the south street
    start = np.array([nx * p / 2.0, 0.0])
    centre = np.vstack([start, corners[1], corners[2], corners[3], corners[0], start])
    way = _offset_right(centre, lane)
    # continue past the start by `overlap`
    way = np.vstack([way, way[-1] + np.array([overlap, 0.0])])
    dense = _filleted(way, _URBAN_CORNER_RADIUS)
    origin = dense[0].copy()
    dense -= origin
    xy, hd, kappa = _from_points(dense)
    lap_pts = _filleted(_offset_right(centre, lane), _URBAN_CORNER_RADIUS) - origin
    grid = StreetGrid(x0=-origin[0], y0=-origin[1], pitch=p, i_range=(-1, nx + 1),
                      j_range=(-1, ny + 1), lane_offset=lane)
    return Route(xy=xy, heading=hd, curvature=kappa, ds=_DS, kind="loop", lap_length=lap,
                 trail_xy=lap_pts, streets=grid, stop_at_end=True, info={"blocks": [nx, ny]})


def _urban_zigzag(cfg: SimConfig) -> Route:
    p = 50.0
    lane = 2.0
    total = cfg.speed * cfg.duration * 1.3 + 2 * p
    n = int(total / p) + 2
    centre = [np.array([0.5 * p, 0.0]), np.array([p, 0.0])]
    for k in range(n):
        step = np.array([0.0, p]) if k % 2 == 0 else np.array([p, 0.0])
        centre.append(centre[-1] + step)
    centre = np.array(centre)
    way = _offset_right(centre, lane)
    dense = _filleted(way, _zigzag_radius(cfg))
    origin = dense[0].copy()
    dense -= origin
    xy, hd, kappa = _from_points(dense)
    i_max = int(centre[:, 0].max() / p) + 1
    j_max = int(centre[:, 1].max() / p) + 1
    grid = StreetGrid(x0=-origin[0], y0=-origin[1], pitch=p, i_range=(-1, i_max),
                      j_range=(-1, j_max), lane_offset=lane)
    return Route(xy=xy, heading=hd, curvature=kappa, ds=_DS, kind="zigzag",
                 lap_length=xy.shape[0] * _DS, trail_xy=dense, streets=grid, stop_at_end=False)


def _straight(cfg: SimConfig) -> Route:
    # a straight line east from the origin, longer than the bag drives (it ends while moving):
    # the corridor and street worlds are built along it
    total = cfg.speed * cfg.duration * 1.1 + 10.0
    dense = _densify(np.array([[0.0, 0.0], [total, 0.0]]), 0.02)
    xy, hd, kappa = _from_points(dense)
    return Route(xy=xy, heading=hd, curvature=kappa, ds=_DS, kind="straight",
                 lap_length=xy.shape[0] * _DS, trail_xy=dense, stop_at_end=False)


def build_route(cfg: SimConfig, rng: np.random.Generator, motion_time: float) -> tuple[Route, SpeedProfile]:
    """The route of ``cfg`` and its speed profile. A loop is scaled so that driving one lap
    plus a short overlap past the start, then stopping, takes at most ``motion_time``
    (less the time ``cfg.stops`` full stops cost)."""
    if cfg.stops:
        from .trajectory import STOP_TIME_LOST

        motion_time = motion_time - cfg.stops * STOP_TIME_LOST
    if cfg.route == "straight":
        route = _straight(cfg)
        return route, speed_profile(route, cfg)
    if cfg.route == "zigzag":  # every world but urban's street grid takes the park's shapes
        route = _urban_zigzag(cfg) if cfg.world == "urban" else _park_zigzag(cfg, rng)
        return route, speed_profile(route, cfg)
    shape_rng_state = rng.bit_generator.state

    def make(lap: float) -> Route:
        rng.bit_generator.state = shape_rng_state  # the same shape at every scale
        overlap = min(0.1 * lap, 30.0)
        return _urban_loop(lap, overlap) if cfg.world == "urban" else _park_loop(lap, rng, overlap)

    # time lost accelerating and stopping, then a few secant-like rescales: curves slow down
    lap = max(cfg.speed * (motion_time - cfg.speed / cfg.max_accel), 5.0) / 1.1
    best = None
    for _ in range(8):
        route = make(lap)
        prof = speed_profile(route, cfg)
        if prof.duration <= motion_time and (best is None or prof.duration > best[1].duration):
            best = (route, prof)
        if abs(prof.duration - motion_time) < 0.01 * motion_time and prof.duration <= motion_time:
            break
        lap *= (0.995 * motion_time / prof.duration)
    if best is None:
        raise SimError(f"duration = {cfg.duration} s is too short for a {cfg.world} loop at "
                       f"{cfg.speed} m/s: use a longer duration or route='zigzag'")
    route, prof = best
    if route.lap_length < 20.0:
        raise SimError(f"duration = {cfg.duration} s gives a {route.lap_length:.0f} m loop, too "
                       "small for a world around it: use a longer duration, a higher speed, or "
                       "route='zigzag'")
    return route, prof
