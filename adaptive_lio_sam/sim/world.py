"""Worlds of triangle meshes for the simulated LiDAR, deterministic from a seed.

- ``park``: undulating ground with a few metres of relief, hundreds of tree trunks (tapered
  cylinders, some leaning, many with a crown), rocks, benches and a few lamp posts along a trail.
- ``urban``: a street grid with sidewalk kerbs, buildings of varied footprint and height,
  street lights, parked cars and some street trees.

Each :class:`Surface` groups the triangles of one material (its per-triangle reflectivity feeds
the simulated intensity; ``porosity`` is the share of hits lost in foliage). The world is raycast
with ``open3d.t.geometry.RaycastingScene``; :meth:`World.distance` gives the point-to-mesh
distance used by tests to check that points lie on the true surfaces.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from .presets import SimConfig
from .route import Route

__all__ = ["Terrain", "Surface", "World", "build_world"]


# ---------------------------------------------------------------------------- terrain
@dataclass
class Terrain:
    """Smooth ground height ``z = sum_j a_j sin(k_j . xy + phi_j) - z0`` (zero at the origin)."""

    amplitude: np.ndarray = field(default_factory=lambda: np.zeros(0))   # (J,) m
    wavevector: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))  # (J, 2) rad/m
    phase: np.ndarray = field(default_factory=lambda: np.zeros(0))       # (J,) rad

    def _arg(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        x = np.asarray(x, dtype=float)[..., None]
        y = np.asarray(y, dtype=float)[..., None]
        return x * self.wavevector[:, 0] + y * self.wavevector[:, 1] + self.phase

    def height(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """Ground height (m) of the smooth terrain at ``x, y`` (any shape)."""
        if self.amplitude.size == 0:
            return np.zeros(np.broadcast_shapes(np.shape(x), np.shape(y)))
        z0 = np.sum(self.amplitude * np.sin(self.phase))
        return np.sum(self.amplitude * np.sin(self._arg(x, y)), axis=-1) - z0

    def gradient(self, x: np.ndarray, y: np.ndarray) -> np.ndarray:
        """(..., 2) slope dz/dx, dz/dy."""
        if self.amplitude.size == 0:
            return np.zeros(np.broadcast_shapes(np.shape(x), np.shape(y)) + (2,))
        c = self.amplitude * np.cos(self._arg(x, y))
        return np.stack([np.sum(c * self.wavevector[:, 0], -1), np.sum(c * self.wavevector[:, 1], -1)], -1)


# ---------------------------------------------------------------------------- meshes
@dataclass
class Surface:
    """The triangles of one material."""

    name: str
    vertices: np.ndarray      # (V, 3) float32, world frame
    triangles: np.ndarray     # (F, 3) uint32
    reflectivity: np.ndarray  # (F,) float32 in [0, 1] (Lambertian albedo at 905 nm)
    porosity: float = 0.0     # share of hits that return nothing (foliage)


class _Parts:
    """Collects meshes of one material, then concatenates them once."""

    def __init__(self) -> None:
        self.v: list[np.ndarray] = []
        self.f: list[np.ndarray] = []
        self.r: list[np.ndarray] = []
        self.n_vertices = 0

    def add(self, vertices: np.ndarray, triangles: np.ndarray, reflectivity: np.ndarray) -> None:
        """``vertices`` (N, V, 3), ``triangles`` (F, 3) shared by the N instances, ``reflectivity``
        (N,) or (N, F)."""
        n, nv = vertices.shape[:2]
        if n == 0:
            return
        offs = self.n_vertices + nv * np.arange(n)
        self.v.append(vertices.reshape(-1, 3))
        self.f.append((triangles[None] + offs[:, None, None]).reshape(-1, 3))
        refl = np.asarray(reflectivity, dtype=float)
        refl = np.broadcast_to(refl[:, None] if refl.ndim == 1 else refl, (n, triangles.shape[0]))
        self.r.append(refl.reshape(-1))
        self.n_vertices += n * nv

    def surface(self, name: str, porosity: float = 0.0) -> Surface | None:
        if not self.v:
            return None
        return Surface(name, np.vstack(self.v).astype(np.float32),
                       np.vstack(self.f).astype(np.uint32),
                       np.clip(np.concatenate(self.r), 0.02, 1.0).astype(np.float32), porosity)


def _frustums(bottom: np.ndarray, top: np.ndarray, r_bottom: np.ndarray, r_top: np.ndarray,
              sides: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Tapered cylinders from ``bottom`` to ``top`` (N, 3) with a top cap."""
    a = 2.0 * math.pi * np.arange(sides) / sides
    ring = np.stack([np.cos(a), np.sin(a), np.zeros(sides)], -1)
    # horizontal rings around a possibly leaning axis: fine for leans of a few degrees
    vb = bottom[:, None, :] + r_bottom[:, None, None] * ring[None]
    vt = top[:, None, :] + r_top[:, None, None] * ring[None]
    verts = np.concatenate([vb, vt, top[:, None, :]], axis=1)
    j = np.arange(sides)
    jn = (j + 1) % sides
    tris = np.concatenate([
        np.stack([j, jn, sides + jn], -1),
        np.stack([j, sides + jn, sides + j], -1),
        np.stack([sides + j, sides + jn, np.full(sides, 2 * sides)], -1),
    ])
    return verts, tris


_BOX_CORNERS = np.array([[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)])
_BOX_TRIS = np.array([
    [0, 2, 1], [1, 2, 3], [4, 5, 6], [5, 7, 6],  # bottom, top
    [0, 1, 4], [1, 5, 4], [2, 6, 3], [3, 6, 7],  # -y, +y
    [0, 4, 2], [2, 4, 6], [1, 3, 5], [3, 7, 5],  # -x, +x
])


def _boxes(centre: np.ndarray, size: np.ndarray, yaw: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Boxes (N, 3) centres and sizes, rotated by ``yaw`` about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    local = _BOX_CORNERS[None] * size[:, None, :]
    x = local[..., 0] * c[:, None] - local[..., 1] * s[:, None]
    y = local[..., 0] * s[:, None] + local[..., 1] * c[:, None]
    verts = np.stack([x, y, local[..., 2]], -1) + centre[:, None, :]
    return verts, _BOX_TRIS


def _icosphere(subdivisions: int) -> tuple[np.ndarray, np.ndarray]:
    t = (1.0 + 5 ** 0.5) / 2.0
    v = np.array([[-1, t, 0], [1, t, 0], [-1, -t, 0], [1, -t, 0], [0, -1, t], [0, 1, t],
                  [0, -1, -t], [0, 1, -t], [t, 0, -1], [t, 0, 1], [-t, 0, -1], [-t, 0, 1]], float)
    f = np.array([[0, 11, 5], [0, 5, 1], [0, 1, 7], [0, 7, 10], [0, 10, 11], [1, 5, 9], [5, 11, 4],
                  [11, 10, 2], [10, 7, 6], [7, 1, 8], [3, 9, 4], [3, 4, 2], [3, 2, 6], [3, 6, 8],
                  [3, 8, 9], [4, 9, 5], [2, 4, 11], [6, 2, 10], [8, 6, 7], [9, 8, 1]])
    for _ in range(subdivisions):
        edges = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), axis=1)
        uniq, inv = np.unique(edges, axis=0, return_inverse=True)
        mid = (v[uniq[:, 0]] + v[uniq[:, 1]]) / 2.0
        m = inv.reshape(3, -1).T + v.shape[0]
        v = np.vstack([v, mid])
        a, b, c = f[:, 0], f[:, 1], f[:, 2]
        ab, bc, ca = m[:, 0], m[:, 1], m[:, 2]
        f = np.concatenate([np.stack([a, ab, ca], -1), np.stack([b, bc, ab], -1),
                            np.stack([c, ca, bc], -1), np.stack([ab, bc, ca], -1)])
    return v / np.linalg.norm(v, axis=1, keepdims=True), f


_ICO1 = _icosphere(1)
_ICO2 = _icosphere(2)


def _blobs(centre: np.ndarray, radii: np.ndarray, rng: np.random.Generator, roughness: float,
           fine: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Irregular ellipsoids (rocks, crowns): icospheres with per-vertex radial noise."""
    unit, tris = _ICO2 if fine else _ICO1
    n = centre.shape[0]
    bump = 1.0 + roughness * rng.standard_normal((n, unit.shape[0]))
    yaw = rng.uniform(0.0, 2.0 * math.pi, n)
    local = unit[None] * radii[:, None, :] * bump[..., None]
    c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
    x = local[..., 0] * c - local[..., 1] * s
    y = local[..., 0] * s + local[..., 1] * c
    return np.stack([x, y, local[..., 2]], -1) + centre[:, None, :], tris


def _heightfield(x: np.ndarray, y: np.ndarray, z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Grid mesh of heights ``z`` (ny, nx) over axes ``x`` (nx,) and ``y`` (ny,)."""
    ny, nx = z.shape
    gx, gy = np.meshgrid(x, y)
    verts = np.stack([gx.ravel(), gy.ravel(), z.ravel()], -1)
    r, c = np.divmod(np.arange((ny - 1) * (nx - 1)), nx - 1)
    a = r * nx + c
    tris = np.concatenate([np.stack([a, a + 1, a + nx], -1), np.stack([a + 1, a + nx + 1, a + nx], -1)])
    return verts[None], tris


def _poisson_points(rng: np.random.Generator, lo: np.ndarray, hi: np.ndarray, density: float,
                    min_dist: float) -> np.ndarray:
    """Random points with a minimum spacing (greedy thinning of uniform candidates)."""
    area = float(np.prod(hi - lo))
    cand = rng.uniform(lo, hi, (int(area * density * 1.6) + 1, 2))
    tree = cKDTree(cand)
    keep = np.ones(cand.shape[0], bool)
    for i, nbrs in enumerate(tree.query_ball_point(cand, min_dist)):
        if keep[i]:
            for j in nbrs:
                if j > i:
                    keep[j] = False
    pts = cand[keep]
    return pts[: int(area * density)]


# ---------------------------------------------------------------------------- world
class World:
    """Triangle-mesh world in the ENU frame (x east, y north, z up), raycast on the CPU."""

    def __init__(self, name: str, surfaces: list[Surface], terrain: Terrain,
                 extent: tuple[float, float, float, float], info: dict | None = None) -> None:
        self.name = name
        self.surfaces = surfaces
        self.terrain = terrain
        self.extent = extent  # x_min, x_max, y_min, y_max
        self.info = dict(info or {})
        self._scene = None
        counts = np.array([s.triangles.shape[0] for s in surfaces])
        self._tri_offset = np.concatenate([[0], np.cumsum(counts)])[:-1]
        self._reflectivity = np.concatenate([s.reflectivity for s in surfaces]) if surfaces else np.zeros(0)
        self._porosity = np.array([s.porosity for s in surfaces], dtype=float)

    @property
    def n_triangles(self) -> int:
        return int(sum(s.triangles.shape[0] for s in self.surfaces))

    @property
    def scene(self):
        """The raycasting scene (built on first use); geometry id i is ``surfaces[i]``."""
        if self._scene is None:
            import open3d as o3d

            scene = o3d.t.geometry.RaycastingScene()
            for s in self.surfaces:
                scene.add_triangles(o3d.core.Tensor(s.vertices), o3d.core.Tensor(s.triangles))
            self._scene = scene
        return self._scene

    def cast(self, origins: np.ndarray, directions: np.ndarray) -> dict[str, np.ndarray]:
        """First hits of rays (N, 3) with unit ``directions``: ``range`` (inf on a miss),
        ``surface`` index (-1 on a miss), ``reflectivity``, ``cos_incidence``, ``porosity``."""
        import open3d as o3d

        rays = np.concatenate([origins, directions], axis=1).astype(np.float32)
        hit = self.scene.cast_rays(o3d.core.Tensor(rays))
        rng = hit["t_hit"].numpy().astype(np.float64)
        gid = hit["geometry_ids"].numpy().astype(np.int64)
        prim = hit["primitive_ids"].numpy().astype(np.int64)
        ok = np.isfinite(rng) & (gid < len(self.surfaces))
        surface = np.where(ok, gid, -1)
        safe_g = np.where(ok, gid, 0)
        refl = np.where(ok, self._reflectivity[np.where(ok, self._tri_offset[safe_g] + prim, 0)], 0.0)
        normals = hit["primitive_normals"].numpy().astype(np.float64)
        cos_inc = np.abs(np.sum(normals * directions, axis=1))
        return {"range": np.where(ok, rng, np.inf), "surface": surface, "reflectivity": refl,
                "cos_incidence": np.where(ok, cos_inc, 0.0),
                "porosity": np.where(ok, self._porosity[safe_g], 0.0)}

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Unsigned distance (m) from world points (N, 3) to the nearest triangle."""
        import open3d as o3d

        pts = np.ascontiguousarray(np.asarray(points, dtype=np.float32).reshape(-1, 3))
        return self.scene.compute_distance(o3d.core.Tensor(pts)).numpy().astype(np.float64)

    def surface_names(self) -> list[str]:
        return [s.name for s in self.surfaces]

    def to_open3d(self):
        import open3d as o3d

        mesh = o3d.geometry.TriangleMesh()
        for s in self.surfaces:
            part = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(s.vertices.astype(float)),
                                             o3d.utility.Vector3iVector(s.triangles.astype(np.int32)))
            mesh += part
        return mesh

    # ------------------------------------------------------------------------ files
    def save(self, path: str | Path) -> None:
        arrays = {"extent": np.array(self.extent), "terrain_amplitude": self.terrain.amplitude,
                  "terrain_wavevector": self.terrain.wavevector, "terrain_phase": self.terrain.phase,
                  "names": np.array(self.surface_names()), "world": np.array(self.name),
                  "porosity": self._porosity}
        for i, s in enumerate(self.surfaces):
            arrays[f"v{i}"], arrays[f"f{i}"], arrays[f"r{i}"] = s.vertices, s.triangles, s.reflectivity
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> World:
        with np.load(path) as z:
            names = [str(n) for n in z["names"]]
            surfaces = [Surface(n, z[f"v{i}"], z[f"f{i}"], z[f"r{i}"], float(z["porosity"][i]))
                        for i, n in enumerate(names)]
            terrain = Terrain(z["terrain_amplitude"], z["terrain_wavevector"], z["terrain_phase"])
            return cls(str(z["world"]), surfaces, terrain, tuple(float(v) for v in z["extent"]))


def _extent(route: Route, margin: float) -> tuple[np.ndarray, np.ndarray]:
    lo = route.trail_xy.min(axis=0) - margin
    hi = route.trail_xy.max(axis=0) + margin
    return np.floor(lo), np.ceil(hi)


def _random_terrain(rng: np.random.Generator, relief: float) -> Terrain:
    # gentle hills: wavelengths of 40-160 m, amplitudes summing to about `relief` / 2
    n = 5
    wavelength = rng.uniform(40.0, 160.0, n)
    direction = rng.uniform(0.0, 2.0 * math.pi, n)
    k = (2.0 * math.pi / wavelength)[:, None] * np.stack([np.cos(direction), np.sin(direction)], -1)
    amp = rng.dirichlet(np.ones(n)) * relief / 2.0
    # limit the steepest slope to about 12 degrees: a trail a robot can drive
    max_slope = float(np.sum(amp * 2.0 * math.pi / wavelength))
    amp *= min(1.0, 0.2 / max(max_slope, 1e-9))
    return Terrain(amp, k, rng.uniform(0.0, 2.0 * math.pi, n))


# ---------------------------------------------------------------------------- park
def _park(cfg: SimConfig, route: Route, rng: np.random.Generator) -> World:
    lo, hi = _extent(route, cfg.world_margin)
    terrain = _random_terrain(rng, relief=5.0)
    trail = cKDTree(route.trail_xy)

    # ground: 1 m grid with 2 cm roughness; the trail is brighter gravel
    gx = np.arange(lo[0], hi[0] + 0.5, 1.0)
    gy = np.arange(lo[1], hi[1] + 0.5, 1.0)
    mx, my = np.meshgrid(gx, gy)
    z = terrain.height(mx, my) + 0.02 * rng.standard_normal(mx.shape)
    verts, tris = _heightfield(gx, gy, z)
    cent = verts[0][tris].mean(axis=1)
    d_trail, _ = trail.query(cent[:, :2])
    patch = 0.05 * np.sin(cent[:, 0] / 7.0 + 1.3) * np.cos(cent[:, 1] / 9.0)  # grass patches
    refl = np.where(d_trail < 1.0, 0.42, 0.22 + patch) + 0.03 * rng.standard_normal(cent.shape[0])
    ground = _Parts()
    ground.add(verts, tris, refl[None])

    # trees: 1 per ~55 m^2, clear of the trail
    pos = _poisson_points(rng, lo, hi, 1.0 / 55.0, 2.2)
    d, _ = trail.query(pos)
    n0 = pos.shape[0]
    radius = np.clip(rng.lognormal(math.log(0.18), 0.35, n0), 0.07, 0.5)
    pos, radius = pos[d > 2.0 + radius], radius[d > 2.0 + radius]
    n = pos.shape[0]
    ground_z = terrain.height(pos[:, 0], pos[:, 1])
    height = rng.uniform(4.0, 13.0, n)
    lean = np.radians(rng.uniform(0.0, 6.0, n)) * (rng.random(n) < 0.4)
    lean_dir = rng.uniform(0.0, 2.0 * math.pi, n)
    bottom = np.column_stack([pos, ground_z - 0.3])
    top = bottom + np.column_stack([np.sin(lean) * np.cos(lean_dir) * height,
                                    np.sin(lean) * np.sin(lean_dir) * height, np.cos(lean) * height])
    trunks = _Parts()
    v, f = _frustums(bottom, top, radius, radius * rng.uniform(0.45, 0.8, n))
    trunks.add(v, f, np.clip(rng.normal(0.32, 0.07, n), 0.1, 0.6))

    # crowns on ~60 % of the trees, above head height
    has_crown = rng.random(n) < 0.6
    crown_r = rng.uniform(1.2, 3.0, has_crown.sum())
    crown_c = top[has_crown] - np.column_stack([np.zeros((crown_r.size, 2)), 0.3 * crown_r])
    crown_c[:, 2] = np.maximum(crown_c[:, 2], ground_z[has_crown] + 2.4 + 0.7 * crown_r)
    crowns = _Parts()
    v, f = _blobs(crown_c, np.column_stack([crown_r, crown_r * rng.uniform(0.8, 1.2, crown_r.size),
                                            0.75 * crown_r]), rng, 0.12, fine=True)
    crowns.add(v, f, np.clip(rng.normal(0.5, 0.08, crown_r.size), 0.2, 0.8))

    # rocks: 1 per ~600 m^2, half sunk into the ground
    rp = _poisson_points(rng, lo, hi, 1.0 / 600.0, 4.0)
    dr, _ = trail.query(rp)
    rp = rp[dr > 2.5]
    rr = rng.uniform(0.25, 0.9, rp.shape[0])
    rocks = _Parts()
    v, f = _blobs(np.column_stack([rp, terrain.height(rp[:, 0], rp[:, 1])]),
                  np.column_stack([rr, rr * rng.uniform(0.6, 1.0, rr.size), rr * 0.6]), rng, 0.15)
    rocks.add(v, f, np.clip(rng.normal(0.38, 0.08, rr.size), 0.15, 0.7))

    # benches and lamp posts beside the trail, facing it
    furniture = _Parts()
    n_trail = route.trail_xy.shape[0]
    cum = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(route.trail_xy, axis=0), axis=1))])
    spots = np.arange(12.0, cum[-1] - 5.0, 22.0)
    spots = spots + rng.uniform(-4.0, 4.0, spots.size)
    benches, lamps = [], []
    for k, s in enumerate(spots):
        i = int(np.clip(np.searchsorted(cum, s), 1, n_trail - 1))
        tangent = route.trail_xy[i] - route.trail_xy[i - 1]
        tangent /= max(np.linalg.norm(tangent), 1e-9)
        side = 1.0 if k % 2 == 0 else -1.0
        normal = side * np.array([-tangent[1], tangent[0]])
        (benches if k % 3 != 2 else lamps).append((route.trail_xy[i] + normal * 2.2, tangent, normal))
    # keep furniture off any part of the path (the zigzag route comes back near itself)
    benches = [b for b in benches if trail.query(b[0])[0] > 1.6]
    lamps = [b for b in lamps if trail.query(b[0])[0] > 1.6]
    if benches:
        c = np.array([b[0] for b in benches])
        t = np.array([b[1] for b in benches])
        nrm = np.array([b[2] for b in benches])
        yaw = np.arctan2(t[:, 1], t[:, 0])
        gz = terrain.height(c[:, 0], c[:, 1])
        parts = [  # (offset along normal away from the trail, z, size along tangent, depth, height)
            (0.0, 0.45, 1.7, 0.42, 0.05), (0.22, 0.78, 1.7, 0.05, 0.40),
            (0.0, 0.22, 0.06, 0.42, 0.45), (0.0, 0.22, 0.06, 0.42, 0.45)]
        for j, (off, zc, sx, sy, sz) in enumerate(parts):
            along = 0.0 if j < 2 else (-0.75 if j == 2 else 0.75)
            centre = np.column_stack([c + nrm * off + t * along, gz + zc])
            v, f = _boxes(centre, np.tile([sx, sy, sz], (len(c), 1)), yaw)
            furniture.add(v, f, np.full(len(c), 0.45))
    if lamps:
        c = np.array([b[0] for b in lamps])
        gz = terrain.height(c[:, 0], c[:, 1])
        v, f = _frustums(np.column_stack([c, gz - 0.2]), np.column_stack([c, gz + 4.0]),
                         np.full(len(c), 0.08), np.full(len(c), 0.06), sides=8)
        furniture.add(v, f, np.full(len(c), 0.55))
        v, f = _boxes(np.column_stack([c, gz + 4.15]), np.tile([0.35, 0.35, 0.3], (len(c), 1)),
                      np.zeros(len(c)))
        furniture.add(v, f, np.full(len(c), 0.75))

    surfaces = [s for s in (ground.surface("ground"), trunks.surface("trunks"),
                            crowns.surface("crowns", porosity=0.35), rocks.surface("rocks"),
                            furniture.surface("furniture")) if s is not None]
    info = {"trees": int(n), "crowns": int(has_crown.sum()), "rocks": int(rr.size),
            "benches": len(benches), "lamp_posts": len(lamps)}
    return World("park", surfaces, terrain, (lo[0], hi[0], lo[1], hi[1]), info)


# ---------------------------------------------------------------------------- urban
def _urban(cfg: SimConfig, route: Route, rng: np.random.Generator) -> World:
    g = route.streets
    assert g is not None, "an urban route carries its street grid"
    p, half = g.pitch, g.road_half_width
    xs = g.x0 + p * np.arange(g.i_range[0], g.i_range[1] + 1)
    ys = g.y0 + p * np.arange(g.j_range[0], g.j_range[1] + 1)
    lo = np.array([xs[0] - p / 2, ys[0] - p / 2])
    hi = np.array([xs[-1] + p / 2, ys[-1] + p / 2])
    lo = np.minimum(lo, route.trail_xy.min(0) - cfg.world_margin)
    hi = np.maximum(hi, route.trail_xy.max(0) + cfg.world_margin)
    lo, hi = np.floor(lo), np.ceil(hi)
    terrain = Terrain()  # flat: kerbs and buildings sit on z = 0

    road = _Parts()
    gx = np.arange(lo[0], hi[0] + 1.0, 2.0)
    gy = np.arange(lo[1], hi[1] + 1.0, 2.0)
    verts, tris = _heightfield(gx, gy, np.zeros((gy.size, gx.size)))
    road.add(verts, tris, (0.10 + 0.02 * rng.standard_normal(tris.shape[0]))[None])

    # blocks between the streets (plus the half blocks at the edges): a 15 cm kerb slab each
    bx = np.concatenate([[lo[0] - half], xs, [hi[0] + half]])
    by = np.concatenate([[lo[1] - half], ys, [hi[1] + half]])
    blocks = [(x0 + half, x1 - half, y0 + half, y1 - half)
              for x0, x1 in zip(bx[:-1], bx[1:], strict=True)
              for y0, y1 in zip(by[:-1], by[1:], strict=True)
              if x1 - x0 > 2 * half + 4 and y1 - y0 > 2 * half + 4]
    kerb = _Parts()
    b = np.array(blocks)
    centre = np.column_stack([(b[:, 0] + b[:, 1]) / 2, (b[:, 2] + b[:, 3]) / 2, np.full(len(b), -0.35)])
    size = np.column_stack([b[:, 1] - b[:, 0], b[:, 3] - b[:, 2], np.full(len(b), 1.0)])
    v, f = _boxes(centre, size, np.zeros(len(b)))
    kerb.add(v, f, np.clip(rng.normal(0.35, 0.05, len(b)), 0.2, 0.5))

    # buildings along each block's edges, 3 m behind the kerb, in rows of varied size
    bld_c, bld_s, bld_r = [], [], []
    for x0, x1, y0, y1 in blocks:
        inner = (x0 + 3.0, x1 - 3.0, y0 + 3.0, y1 - 3.0)
        if inner[1] - inner[0] < 6 or inner[3] - inner[2] < 6:
            continue
        for side in range(4):
            horizontal = side in (0, 2)
            a0, a1 = (inner[0], inner[1]) if horizontal else (inner[2], inner[3])
            depth_max = 0.5 * ((inner[3] - inner[2]) if horizontal else (inner[1] - inner[0]))
            pos = a0 + rng.uniform(0.0, 3.0)
            while pos < a1 - 4.0:
                width = min(rng.uniform(8.0, 26.0), a1 - pos)
                depth = min(rng.uniform(8.0, 20.0), depth_max)
                height = rng.uniform(5.0, 32.0) if rng.random() < 0.85 else rng.uniform(32.0, 60.0)
                mid = pos + width / 2
                if side == 0:
                    c = (mid, inner[2] + depth / 2)
                elif side == 2:
                    c = (mid, inner[3] - depth / 2)
                elif side == 1:
                    c = (inner[1] - depth / 2, mid)
                else:
                    c = (inner[0] + depth / 2, mid)
                sx, sy = (width, depth) if horizontal else (depth, width)
                bld_c.append((c[0], c[1], height / 2 - 0.5))
                bld_s.append((sx, sy, height + 1.0))
                bld_r.append(float(np.clip(rng.normal(0.45, 0.15), 0.1, 0.85)))
                pos += width + (0.0 if rng.random() < 0.4 else rng.uniform(1.0, 6.0))
    buildings = _Parts()
    if bld_c:
        c, s = np.array(bld_c), np.array(bld_s)
        v, f = _boxes(c, s, np.zeros(len(c)))
        buildings.add(v, f, np.array(bld_r))
        # a recessed upper storey on some buildings: more edges and planes at height
        tier = rng.random(len(c)) < 0.3
        ct, st = c[tier].copy(), s[tier].copy()
        st[:, :2] *= 0.6
        st[:, 2] = rng.uniform(3.0, 8.0, tier.sum())
        ct[:, 2] = c[tier, 2] + s[tier, 2] / 2 + st[:, 2] / 2 - 0.1
        v, f = _boxes(ct, st, np.zeros(len(ct)))
        buildings.add(v, f, np.array(bld_r)[tier])

    # street lights, parked cars and street trees along every street, away from junctions
    poles, cars = _Parts(), _Parts()
    trees_t, trees_c = _Parts(), _Parts()
    pole_pts, car_c, car_yaw, tree_pts = [], [], [], []
    n_poles = n_cars = n_trees = 0
    ego = cKDTree(route.trail_xy)
    for horizontal, lines, cross, span in ((True, ys, xs, (lo[0], hi[0])), (False, xs, ys, (lo[1], hi[1]))):
        for line in lines:
            for side in (-1.0, 1.0):
                for a in np.arange(span[0] + rng.uniform(0, 25), span[1], 25.0):
                    if np.min(np.abs(cross - a)) > half + 2.0:
                        off = line + side * (half + 0.6)
                        pole_pts.append((a, off) if horizontal else (off, a))
                a = span[0] + rng.uniform(0.0, 8.0)
                while a < span[1]:
                    if np.min(np.abs(cross - a)) > half + 4.0 and rng.random() < 0.45:
                        off = line + side * (half - 1.0)
                        xy = (a, off) if horizontal else (off, a)
                        car_c.append(xy)
                        car_yaw.append(0.0 if horizontal else math.pi / 2)
                    a += rng.uniform(5.5, 9.0)
                for a in np.arange(span[0] + rng.uniform(5, 40), span[1], 40.0):
                    if np.min(np.abs(cross - a)) > half + 3.0 and rng.random() < 0.5:
                        off = line + side * (half + 1.8)
                        tree_pts.append((a, off) if horizontal else (off, a))
    if pole_pts:
        c = np.array(pole_pts)
        c = c[ego.query(c)[0] > 2.5]
        n_poles = len(c)
        height = rng.uniform(6.0, 8.0, len(c))
        v, f = _frustums(np.column_stack([c, np.full(len(c), -0.2)]), np.column_stack([c, height]),
                         np.full(len(c), 0.13), np.full(len(c), 0.08), sides=8)
        poles.add(v, f, np.full(len(c), 0.55))
    if car_c:
        c = np.array(car_c)
        yaw = np.array(car_yaw)
        keep = ego.query(c)[0] > 2.2
        c, yaw = c[keep], yaw[keep]
        n_cars = len(c)
        length = rng.uniform(3.9, 4.9, len(c))
        refl = np.clip(rng.normal(0.45, 0.2, len(c)), 0.08, 0.9)
        v, f = _boxes(np.column_stack([c, np.full(len(c), 0.7)]),
                      np.column_stack([length, np.full(len(c), 1.8), np.full(len(c), 0.9)]), yaw)
        cars.add(v, f, refl)
        v, f = _boxes(np.column_stack([c, np.full(len(c), 1.42)]),
                      np.column_stack([0.55 * length, np.full(len(c), 1.6), np.full(len(c), 0.55)]), yaw)
        cars.add(v, f, 0.6 * refl)
    if tree_pts:
        c = np.array(tree_pts)
        c = c[ego.query(c)[0] > 3.0]
        n_trees = len(c)
        h = rng.uniform(4.0, 8.0, len(c))
        r = rng.uniform(0.12, 0.25, len(c))
        v, f = _frustums(np.column_stack([c, np.full(len(c), -0.2)]), np.column_stack([c, h]), r, 0.6 * r)
        trees_t.add(v, f, np.clip(rng.normal(0.32, 0.06, len(c)), 0.1, 0.6))
        cr = rng.uniform(1.5, 2.5, len(c))
        v, f = _blobs(np.column_stack([c, h]), np.column_stack([cr, cr, 0.8 * cr]), rng, 0.12, fine=True)
        trees_c.add(v, f, np.clip(rng.normal(0.5, 0.08, len(c)), 0.2, 0.8))

    surfaces = [s for s in (road.surface("road"), kerb.surface("sidewalks"),
                            buildings.surface("buildings"), poles.surface("poles"),
                            cars.surface("cars"), trees_t.surface("trunks"),
                            trees_c.surface("crowns", porosity=0.35)) if s is not None]
    info = {"blocks": len(blocks), "buildings": len(bld_c), "poles": n_poles, "cars": n_cars,
            "street_trees": n_trees, "block_pitch_m": round(float(p), 3)}
    return World("urban", surfaces, terrain, (lo[0], hi[0], lo[1], hi[1]), info)


def build_world(cfg: SimConfig, route: Route, rng: np.random.Generator) -> World:
    """The world of ``cfg.world`` built around ``route`` (which stays free of obstacles)."""
    if cfg.world == "park":
        return _park(cfg, route, rng)
    if cfg.world == "urban":
        return _urban(cfg, route, rng)
    from .weak_worlds import build_weak_world  # it builds on this module's meshes

    return build_weak_world(cfg, route, rng)
