"""Worlds where scan matching is weak (issue 11): real places, not adversarial toys.

- ``field``: an open meadow on gently rolling ground with grass-like roughness; a post-and-rail
  fence at its edge, a line of power poles, a few trees in the field and along the fence. The
  ground fixes height, roll and pitch; only the far, sparse objects (30-60 m away, a few rings
  each) fix x, y and yaw, so those are weak.
- ``corridor``: a straight garden path between two long clipped hedges (porous, bulging,
  unevenly trimmed), a few gates cut through them and some trees beyond. Across the path the
  hedges constrain the position tightly; along it only the hedges' bulges, the gates and the
  trees do: translation along the corridor is nearly unobservable.
- ``street``: a long straight street: two rows of building facades with setbacks and recessed
  ground floors (arcades), narrow passages between some buildings, kerbs, parked cars and
  street lights. Across the street the facades fix the position; along it only the recesses,
  car and pole ends and passage walls do.

``corridor`` and ``street`` are built around a straight route along +x (``route="straight"``,
checked by :mod:`.presets`); ``field`` around any route. Helpers (meshes, terrain) are
:mod:`.world`'s.
"""
from __future__ import annotations

import math

import numpy as np
from scipy.spatial import cKDTree

from .presets import SimConfig
from .route import Route
from .world import Terrain, World, _blobs, _boxes, _extent, _frustums, _heightfield, _Parts, _random_terrain

__all__ = ["WEAK_WORLDS", "build_weak_world", "CORRIDOR_HALF_WIDTH", "STREET_KERBS"]

# m from the path centre to the hedges' inner faces (a 3.6 m garden path)
CORRIDOR_HALF_WIDTH = 1.8
# m, lateral (y) positions of the two kerbs: the car drives in the right lane at y = 0, a 3.5 m
# lane each way and a 2.2 m parking lane each side
STREET_KERBS = (-3.95, 7.45)
_SIDEWALK = 3.0  # m, kerb to facade line


def _smooth(rng: np.random.Generator, x: np.ndarray, amplitude: float,
            wavelengths: tuple[float, float], n: int = 4) -> np.ndarray:
    """Smooth random variation along ``x``: a sum of ``n`` sines of random wavelength (m), RMS
    about ``amplitude``."""
    wl = rng.uniform(*wavelengths, n)
    ph = rng.uniform(0.0, 2.0 * math.pi, n)
    amp = amplitude * math.sqrt(2.0 / n) * rng.uniform(0.6, 1.4, n)
    return np.sum(amp * np.sin(2.0 * math.pi * x[..., None] / wl + ph), axis=-1)


def _trees(rng: np.random.Generator, terrain: Terrain, pos: np.ndarray, trunks: _Parts,
           crowns: _Parts, height: tuple[float, float] = (5.0, 12.0)) -> None:
    """Trees at ``pos`` (N, 2): a tapered trunk and an irregular crown each."""
    n = pos.shape[0]
    if n == 0:
        return
    gz = terrain.height(pos[:, 0], pos[:, 1])
    h = rng.uniform(*height, n)
    r = np.clip(rng.lognormal(math.log(0.22), 0.3, n), 0.1, 0.5)
    bottom = np.column_stack([pos, gz - 0.3])
    top = np.column_stack([pos, gz + h])
    v, f = _frustums(bottom, top, r, 0.55 * r)
    trunks.add(v, f, np.clip(rng.normal(0.32, 0.07, n), 0.1, 0.6))
    cr = rng.uniform(1.8, 3.5, n)
    centre = top - np.column_stack([np.zeros((n, 2)), 0.2 * cr])
    centre[:, 2] = np.maximum(centre[:, 2], gz + 2.2 + 0.75 * cr)
    v, f = _blobs(centre, np.column_stack([cr, cr * rng.uniform(0.8, 1.2, n), 0.8 * cr]), rng, 0.12,
                  fine=True)
    crowns.add(v, f, np.clip(rng.normal(0.5, 0.08, n), 0.2, 0.8))


def _ground(terrain: Terrain, lo: np.ndarray, hi: np.ndarray, step: float,
            rng: np.random.Generator, roughness: float) -> tuple[np.ndarray, np.ndarray]:
    gx = np.arange(lo[0], hi[0] + 0.5 * step, step)
    gy = np.arange(lo[1], hi[1] + 0.5 * step, step)
    mx, my = np.meshgrid(gx, gy)
    return _heightfield(gx, gy, terrain.height(mx, my) + roughness * rng.standard_normal(mx.shape))


def _straight_span(route: Route, margin: float) -> tuple[float, float]:
    """x range of a straight route's world: the route and ``margin`` beyond both ends."""
    x = route.trail_xy[:, 0]
    return math.floor(float(x.min()) - margin), math.ceil(float(x.max()) + margin)


# ---------------------------------------------------------------------------- field
def _field(cfg: SimConfig, route: Route, rng: np.random.Generator) -> World:
    lo, hi = _extent(route, cfg.world_margin)
    terrain = _random_terrain(rng, relief=2.0)  # gently rolling (slopes below ~5 deg)
    trail = cKDTree(route.trail_xy)

    # meadow: 0.5 m grid, 4 cm grass-like roughness, patchy reflectivity
    verts, tris = _ground(terrain, lo, hi, 0.5, rng, 0.04)
    cent = verts[0][tris].mean(axis=1)
    patch = 0.04 * np.sin(cent[:, 0] / 11.0 + 0.7) * np.cos(cent[:, 1] / 13.0)
    ground = _Parts()
    ground.add(verts, tris, (0.24 + patch + 0.03 * rng.standard_normal(cent.shape[0]))[None])

    # post-and-rail fence 3 m inside the world's edge: posts every 3 m, two rails per panel
    corners = np.array([[lo[0] + 3, lo[1] + 3], [hi[0] - 3, lo[1] + 3], [hi[0] - 3, hi[1] - 3],
                        [lo[0] + 3, hi[1] - 3], [lo[0] + 3, lo[1] + 3]])
    post_xy, rail_xy, rail_yaw = [], [], []
    for a, b in zip(corners[:-1], corners[1:], strict=True):
        length = float(np.linalg.norm(b - a))
        u = (b - a) / length
        s = np.arange(0.0, length, 3.0)
        post_xy.append(a + s[:, None] * u)
        rail_xy.append(a + (s[:-1, None] + 1.5) * u)
        rail_yaw.append(np.full(s.size - 1, math.atan2(u[1], u[0])))
    post_xy, rail_xy, rail_yaw = np.vstack(post_xy), np.vstack(rail_xy), np.concatenate(rail_yaw)
    fence = _Parts()
    pz = terrain.height(post_xy[:, 0], post_xy[:, 1])
    n_posts = post_xy.shape[0]
    v, f = _boxes(np.column_stack([post_xy, pz + 0.5]), np.tile([0.12, 0.12, 1.4], (n_posts, 1)),
                  rng.uniform(0.0, 0.2, n_posts))
    fence.add(v, f, np.clip(rng.normal(0.35, 0.05, n_posts), 0.2, 0.5))
    rz = terrain.height(rail_xy[:, 0], rail_xy[:, 1])
    for height in (0.5, 1.05):
        v, f = _boxes(np.column_stack([rail_xy, rz + height]),
                      np.tile([3.0, 0.05, 0.12], (rail_xy.shape[0], 1)), rail_yaw)
        fence.add(v, f, np.full(rail_xy.shape[0], 0.35))

    # a power line across the field: wooden poles every 45 m, 15 m inside one edge
    side = rng.integers(2)
    y_line = lo[1] + 15.0 if side == 0 else hi[1] - 15.0
    px = np.arange(lo[0] + rng.uniform(5.0, 40.0), hi[0] - 5.0, 45.0)
    pole_xy = np.column_stack([px, np.full(px.size, y_line)])
    pole_xy = pole_xy[trail.query(pole_xy)[0] > 8.0]
    poles = _Parts()
    if pole_xy.shape[0]:
        gz = terrain.height(pole_xy[:, 0], pole_xy[:, 1])
        n_p = pole_xy.shape[0]
        v, f = _frustums(np.column_stack([pole_xy, gz - 0.3]), np.column_stack([pole_xy, gz + 8.5]),
                         np.full(n_p, 0.15), np.full(n_p, 0.11), sides=8)
        poles.add(v, f, np.full(n_p, 0.3))
        v, f = _boxes(np.column_stack([pole_xy, gz + 8.0]), np.tile([0.12, 1.8, 0.12], (n_p, 1)),
                      np.zeros(n_p))
        poles.add(v, f, np.full(n_p, 0.3))

    # trees: a few alone in the field (>= 25 m from the route), more along the fence
    trunks, crowns = _Parts(), _Parts()
    lone = rng.uniform(lo + 6.0, hi - 6.0, (40, 2))
    lone = lone[trail.query(lone)[0] > 25.0][: int(rng.integers(4, 9))]
    perimeter = 2.0 * float(np.sum(hi - lo))
    n_edge = int(perimeter / 40.0)
    t = rng.uniform(0.0, perimeter, n_edge)
    edge_pts = np.empty((n_edge, 2))
    w, h = hi - lo
    inset = 6.0  # m from the world's edge: 3 m inside the fence, crowns within the world
    for k, tk in enumerate(t):
        if tk < w:
            edge_pts[k] = (lo[0] + tk, lo[1] + inset)
        elif tk < w + h:
            edge_pts[k] = (hi[0] - inset, lo[1] + tk - w)
        elif tk < 2 * w + h:
            edge_pts[k] = (hi[0] - (tk - w - h), hi[1] - inset)
        else:
            edge_pts[k] = (lo[0] + inset, hi[1] - (tk - 2 * w - h))
    edge_pts = np.clip(edge_pts, lo + inset, hi - inset)
    tree_xy = np.vstack([lone, edge_pts])
    _trees(rng, terrain, tree_xy, trunks, crowns)

    surfaces = [s for s in (ground.surface("ground"), fence.surface("fence"), poles.surface("poles"),
                            trunks.surface("trunks"), crowns.surface("crowns", porosity=0.35))
                if s is not None]
    info = {"fence_posts": int(n_posts), "power_poles": int(pole_xy.shape[0]),
            "trees": int(tree_xy.shape[0]), "lone_trees": int(lone.shape[0]),
            "nearest_object_m": round(float(min(cKDTree(np.vstack([post_xy, pole_xy, tree_xy]))
                                                .query(route.trail_xy)[0])), 2)}
    return World("field", surfaces, terrain, (lo[0], hi[0], lo[1], hi[1]), info)


# ---------------------------------------------------------------------------- corridor
def _extrude(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A closed tube through cross-sections: ``y``, ``z`` (nx, P) at each ``x`` (nx,), the
    profile running from one ground point over the top to the other; both ends capped."""
    nx, p = y.shape
    verts = np.stack([np.broadcast_to(x[:, None], y.shape), y, z], -1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(nx - 1), np.arange(p - 1), indexing="ij")
    a = (i * p + j).ravel()
    side = np.concatenate([np.stack([a, a + p, a + 1], -1), np.stack([a + 1, a + p, a + p + 1], -1)])
    # end caps: fans from each end's first profile point (the profile is convex enough)
    k = np.arange(1, p - 1)
    caps = [np.stack([np.full(p - 2, base), base + k, base + k + 1], -1) for base in (0, (nx - 1) * p)]
    return verts[None], np.concatenate([side, *caps])


def _corridor(cfg: SimConfig, route: Route, rng: np.random.Generator) -> World:
    x0, x1 = _straight_span(route, cfg.world_margin)
    y_out = CORRIDOR_HALF_WIDTH + 25.0
    lo, hi = np.array([x0, -y_out]), np.array([x1, y_out])
    terrain = _random_terrain(rng, relief=1.0)

    # ground: gravel path between the hedges, lawn beyond; 0.5 m grid, 2 cm roughness
    verts, tris = _ground(terrain, lo, hi, 0.5, rng, 0.02)
    cent = verts[0][tris].mean(axis=1)
    on_path = np.abs(cent[:, 1]) < CORRIDOR_HALF_WIDTH
    ground = _Parts()
    ground.add(verts, tris, (np.where(on_path, 0.40, 0.23) + 0.03 * rng.standard_normal(cent.shape[0]))[None])

    # two clipped hedges: 0.9-1.3 m thick, ~2.2 m tall with a slowly varying trim line, faces
    # bulging +-8 cm over 1.5-6 m, 3 cm leaf jitter; gates (1.2-2 m gaps) every 45-90 m
    hedges = _Parts()
    n_gates = 0
    step = 0.5
    for sign in (-1.0, 1.0):
        xs = np.arange(x0, x1 + 0.5 * step, step)
        thick = rng.uniform(0.9, 1.3)
        height = rng.uniform(2.0, 2.4) + _smooth(rng, xs, 0.08, (5.0, 15.0))
        # profile points: (inner offset, height fraction) from the inner foot over the top
        frac = np.array([-0.05, 0.35, 0.75, 1.0, 1.0, 0.6, -0.05])
        depth = np.array([0.0, 0.0, 0.02, 0.15, 0.85, 1.0, 1.0])
        bulge = np.stack([_smooth(rng, xs, 0.08, (1.5, 6.0)) for _ in frac], -1)
        lateral = CORRIDOR_HALF_WIDTH + depth * thick + bulge + 0.03 * rng.standard_normal(bulge.shape)
        y = sign * lateral
        z = terrain.height(xs[:, None], y) + np.where(frac[None] > 0, frac[None] * height[:, None], -0.1)
        # gates: cut the hedge into segments
        cuts = [x0]
        g = x0 + rng.uniform(15.0, 60.0)
        while g < x1 - 10.0:
            width = rng.uniform(1.2, 2.0)
            cuts += [g, g + width]
            g += width + rng.uniform(45.0, 90.0)
        cuts.append(x1)
        n_gates += (len(cuts) - 2) // 2
        for a, b in zip(cuts[0::2], cuts[1::2], strict=True):
            keep = (xs >= a) & (xs <= b)
            if keep.sum() >= 2:
                v, f = _extrude(xs[keep], y[keep], z[keep])
                hedges.add(v, f, np.clip(0.45 + 0.06 * rng.standard_normal((1, f.shape[0])), 0.2, 0.7))

    # a few trees beyond the hedges (their crowns show above them): one per 25-70 m per side
    tree_xy = []
    for sign in (-1.0, 1.0):
        t = x0 + 5.0 + rng.uniform(0.0, 30.0)
        while t < x1 - 5.0:
            tree_xy.append((t, sign * (CORRIDOR_HALF_WIDTH + rng.uniform(4.0, 20.0))))
            t += rng.uniform(25.0, 70.0)
    tree_xy = np.array(tree_xy).reshape(-1, 2)
    trunks, crowns = _Parts(), _Parts()
    _trees(rng, terrain, tree_xy, trunks, crowns)

    surfaces = [s for s in (ground.surface("ground"), hedges.surface("hedges", porosity=0.3),
                            trunks.surface("trunks"), crowns.surface("crowns", porosity=0.35))
                if s is not None]
    info = {"corridor_length_m": round(x1 - x0, 1), "path_width_m": 2 * CORRIDOR_HALF_WIDTH,
            "gates": int(n_gates), "trees": int(tree_xy.shape[0]), "axis": [1.0, 0.0]}
    return World("corridor", surfaces, terrain, (lo[0], hi[0], lo[1], hi[1]), info)


# ---------------------------------------------------------------------------- street
def _street(cfg: SimConfig, route: Route, rng: np.random.Generator) -> World:
    x0, x1 = _straight_span(route, cfg.world_margin)
    right_kerb, left_kerb = STREET_KERBS
    depth = 12.0  # m of building behind each facade line
    lo = np.array([x0, right_kerb - _SIDEWALK - 1.5 - depth - 1.0])
    hi = np.array([x1, left_kerb + _SIDEWALK + 1.5 + depth + 1.0])
    terrain = Terrain()  # flat: the road at z = 0

    road = _Parts()
    verts, tris = _ground(terrain, lo, hi, 2.0, rng, 0.0)
    road.add(verts, tris, (0.10 + 0.02 * rng.standard_normal(tris.shape[0]))[None])
    kerb = _Parts()
    for y_a, y_b in ((lo[1], right_kerb), (left_kerb, hi[1])):  # 15 cm slabs to the edges
        v, f = _boxes(np.array([[(x0 + x1) / 2, (y_a + y_b) / 2, -0.35]]),
                      np.array([[x1 - x0, y_b - y_a, 1.0]]), np.zeros(1))
        kerb.add(v, f, np.array([0.35]))

    # facades: buildings 6-20 m wide, setbacks of 0-1.2 m, a recessed ground floor (arcade or
    # shop fronts 0.6-1.8 m deep) on a third of them, 2-4 m passages between some
    bld_c, bld_s, bld_r = [], [], []
    n_buildings = n_recessed = n_passages = 0
    for y_kerb, sgn in ((right_kerb, -1.0), (left_kerb, 1.0)):
        front0 = y_kerb + sgn * _SIDEWALK
        x = float(x0)
        while x < x1 - 3.0:
            width = min(rng.uniform(6.0, 20.0), x1 - x)
            setback = 0.0 if rng.random() < 0.5 else rng.uniform(0.2, 1.2)
            height = rng.uniform(7.0, 24.0)
            refl = float(np.clip(rng.normal(0.45, 0.15), 0.1, 0.85))
            front = front0 + sgn * setback
            ground_floor = 3.5
            recess = rng.uniform(0.6, 1.8) if rng.random() < 0.33 else 0.0
            xc = x + width / 2
            # upper part from the facade line back; ground floor behind the recess
            bld_c.append((xc, front + sgn * depth / 2, ground_floor + (height - ground_floor) / 2))
            bld_s.append((width, depth, height - ground_floor))
            bld_c.append((xc, front + sgn * (recess + depth) / 2, ground_floor / 2 - 0.25))
            bld_s.append((width, depth - recess, ground_floor + 0.5))
            bld_r += [refl, refl * 0.8]
            n_buildings += 1
            n_recessed += recess > 0
            x += width
            if rng.random() < 0.15:
                x += rng.uniform(2.0, 4.0)
                n_passages += 1
    buildings = _Parts()
    v, f = _boxes(np.array(bld_c), np.array(bld_s), np.zeros(len(bld_c)))
    buildings.add(v, f, np.array(bld_r))

    # street lights every 25-30 m, staggered; parked cars in the parking lanes (about half full)
    poles, cars = _Parts(), _Parts()
    pole_xy, car_xy = [], []
    for y_kerb, sgn, start in ((right_kerb, -1.0, 0.0), (left_kerb, 1.0, 13.0)):
        a = x0 + start + rng.uniform(0.0, 5.0)
        while a < x1:
            pole_xy.append((a, y_kerb + sgn * 0.6))
            a += rng.uniform(25.0, 30.0)
        a = x0 + 2.5 + rng.uniform(0.0, 6.0)  # a whole car inside the world
        while a < x1 - 3.0:
            if rng.random() < 0.5:
                car_xy.append((a, y_kerb - sgn * 1.1))
            a += rng.uniform(5.5, 8.0)
    pole_xy, car_xy = np.array(pole_xy), np.array(car_xy).reshape(-1, 2)
    pole_xy = pole_xy[pole_xy[:, 0] < x1 - 0.5]  # the lamp head stays inside the world
    n_p = pole_xy.shape[0]
    v, f = _frustums(np.column_stack([pole_xy, np.full(n_p, -0.2)]),
                     np.column_stack([pole_xy, np.full(n_p, 7.0)]), np.full(n_p, 0.12),
                     np.full(n_p, 0.08), sides=8)
    poles.add(v, f, np.full(n_p, 0.55))
    v, f = _boxes(np.column_stack([pole_xy, np.full(n_p, 7.1)]), np.tile([0.5, 0.3, 0.25], (n_p, 1)),
                  np.zeros(n_p))
    poles.add(v, f, np.full(n_p, 0.75))
    n_cars = car_xy.shape[0]
    if n_cars:
        length = rng.uniform(3.9, 4.9, n_cars)
        refl = np.clip(rng.normal(0.45, 0.2, n_cars), 0.08, 0.9)
        v, f = _boxes(np.column_stack([car_xy, np.full(n_cars, 0.7)]),
                      np.column_stack([length, np.full(n_cars, 1.8), np.full(n_cars, 0.9)]),
                      np.zeros(n_cars))
        cars.add(v, f, refl)
        v, f = _boxes(np.column_stack([car_xy, np.full(n_cars, 1.42)]),
                      np.column_stack([0.55 * length, np.full(n_cars, 1.6), np.full(n_cars, 0.55)]),
                      np.zeros(n_cars))
        cars.add(v, f, 0.6 * refl)

    surfaces = [s for s in (road.surface("road"), kerb.surface("sidewalks"),
                            buildings.surface("buildings"), poles.surface("poles"),
                            cars.surface("cars")) if s is not None]
    info = {"street_length_m": round(x1 - x0, 1), "buildings": int(n_buildings),
            "recessed_ground_floors": int(n_recessed), "passages": int(n_passages),
            "poles": int(n_p), "cars": int(n_cars), "kerbs_y_m": list(STREET_KERBS),
            "axis": [1.0, 0.0]}
    return World("street", surfaces, terrain, (lo[0], hi[0], lo[1], hi[1]), info)


WEAK_WORLDS = {"field": _field, "corridor": _corridor, "street": _street}


def build_weak_world(cfg: SimConfig, route: Route, rng: np.random.Generator) -> World:
    """The weak-geometry world ``cfg.world`` (one of :data:`WEAK_WORLDS`) around ``route``."""
    return WEAK_WORLDS[cfg.world](cfg, route, rng)
