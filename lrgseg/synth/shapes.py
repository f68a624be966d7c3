"""Analytic primitives that the simulated scanners ray-cast, and the scene that holds them.

A scene is a list of objects (one object = one ground-truth instance); an object is a few primitives
(a table is a top and four legs, a tree a trunk and some crown blobs). Surfaces are analytic rather
than pre-sampled so that every sensor sees exactly the surfaces it would see, with its own density,
occlusion and grazing-angle losses, at no cost for surfaces it does not see.

Primitive kinds (all in a local frame ``(p - center) @ rot``, ``rot`` columns = local axes):

- ``box``: solid box, ``size`` = half extents; with ``rounding`` r > 0 its edges and corners are
  rounded with radius r (upholstery, cushions, mattresses: real soft furniture has no sharp edges),
  hit by sphere tracing its signed distance inside the box's slabs.
- ``cylinder``: solid capped cylinder along local z, ``size`` = (radius, radius, half height).
- ``sphere``: ``size[0]`` = radius.
- ``bowl``: open hemispherical shell (the lower half of a sphere), seen from outside and inside.
- ``ellipsoid`` / ``slab`` with ``density > 0``: a volume of foliage or mesh fence that a ray enters
  and stops in after an exponentially distributed distance (Beer-Lambert), so crowns and hedges get
  points inside them and lidar partly sees through them, as real trees do.
- ``terrain``: a smooth height field ``z = h(x, y)`` (see :class:`Terrain`), hit by Newton iterations.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

EPS = 1e-9


def mul(v: np.ndarray, m: np.ndarray) -> np.ndarray:
    """``v @ m`` for many short rows; einsum's plain loop is several times faster than a threaded BLAS
    call on (n, 3) arrays, especially on a busy machine."""
    return np.einsum("ij,j...->i...", v, m)


def dot(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Row-wise dot product of two (n, k) arrays."""
    return np.einsum("ij,ij->i", a, b)


def unit(v: np.ndarray) -> np.ndarray:
    """Rows of ``v`` scaled to unit length."""
    return v / np.sqrt(dot(v, v))[:, None]


def rot_z(yaw: float) -> np.ndarray:
    """Rotation about the world z axis (columns are the rotated x, y, z axes)."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def rot_x(a: float) -> np.ndarray:
    """Rotation about the world x axis."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]])


def rot_y(a: float) -> np.ndarray:
    """Rotation about the world y axis."""
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass
class Terrain:
    """Height field ``h = a x + b y + c + sum_i A_i exp(-|xy - m_i|^2 / (2 s_i^2))`` with its gradient.

    A plane plus Gaussian hills is smooth, cheap to evaluate and has an analytic gradient, which is
    what the Newton ray intersection and the normals need.
    """

    slope: np.ndarray  # (2,)
    offset: float
    amp: np.ndarray  # (H,)
    mean: np.ndarray  # (H, 2)
    sigma: np.ndarray  # (H,)
    ref: float = 0.0  # typical height over the area of interest: the first guess for rays from high up

    def height(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Height (n,) and gradient (n, 2) at the points ``xy`` (n, 2)."""
        h = mul(xy, self.slope) + self.offset
        grad = np.broadcast_to(self.slope, xy.shape).copy()
        for a, m, s in zip(self.amp, self.mean, self.sigma):
            dx = xy - m
            g = a * np.exp(-dot(dx, dx) / (2 * s * s))
            h += g
            grad -= dx * (g / (s * s))[:, None]
        return h, grad


@dataclass
class Prim:
    """One analytic surface or volume; see the module docstring for the kinds."""

    kind: str
    center: np.ndarray
    rot: np.ndarray
    size: np.ndarray
    density: float = 0.0
    terrain: Terrain | None = None
    palette: np.ndarray | None = None  # overrides the object's palette (a trunk in a tree, books on a shelf)
    rounding: float = 0.0  # a box's edge radius (see the module docstring)

    @property
    def radius(self) -> float:
        """Radius of a bounding sphere around ``center`` (inf for terrain)."""
        if self.kind == "terrain":
            return np.inf
        if self.kind in ("sphere", "bowl"):
            return float(self.size[0])
        if self.kind == "ellipsoid":
            return float(self.size.max())
        if self.kind == "cylinder":
            return float(np.hypot(self.size[0], self.size[2]))
        return float(np.linalg.norm(self.size))

    def intersect(self, o: np.ndarray, d: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """First hit distance along each ray (inf = miss); ``o`` is (3,) or (n, 3), ``d`` (n, 3) unit."""
        if self.kind == "terrain":
            return _hit_terrain(self.terrain, o, d)
        ol = (o - self.center) @ self.rot if o.ndim == 1 else mul(o - self.center, self.rot)
        dl = mul(d, self.rot)
        ol = np.broadcast_to(ol, dl.shape)
        if self.density > 0:
            return _hit_volume(ol, dl, self.size, self.kind, self.density, rng)
        if self.kind == "box":
            return (
                _hit_rounded_box(ol, dl, self.size, self.rounding) if self.rounding > 0 else _hit_box(ol, dl, self.size)
            )
        if self.kind == "cylinder":
            return _hit_cylinder(ol, dl, self.size[0], self.size[2])
        if self.kind in ("sphere", "bowl"):
            return _hit_sphere(ol, dl, self.size[0], bowl=self.kind == "bowl")
        raise ValueError(f"unknown primitive kind {self.kind!r}")

    def normal(self, p: np.ndarray, d: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """Unit world normals at hit points ``p`` (n, 3) of rays ``d``; computed once per final hit only."""
        if self.kind == "terrain":
            _, g = self.terrain.height(p[:, :2])
            n = np.column_stack([-g, np.ones(len(g))])
        elif self.density > 0:
            # foliage has no coherent surface: a random normal, biased towards the sensor
            n = rng.normal(size=p.shape) - d
        else:
            pl = mul(p - self.center, self.rot)
            if self.kind == "box":
                q = np.abs(pl) / self.size
                axis = np.where(q[:, 0] >= q[:, 1], 0, 1)
                axis = np.where(q[:, 2] > q[np.arange(len(q)), axis], 2, axis)
                nl = np.zeros_like(pl)
                rows = np.arange(len(pl))
                nl[rows, axis] = np.sign(pl[rows, axis])
                if self.rounding > 0:  # the rounded box's distance gradient: away from its inner box
                    off = np.sign(pl) * np.maximum(np.abs(pl) - (self.size - self.rounding), 0)
                    nl = np.where(off.any(axis=1)[:, None], off, nl)
            elif self.kind == "cylinder":
                r, hh = self.size[0], self.size[2]
                side = np.hypot(pl[:, 0], pl[:, 1]) / r > np.abs(pl[:, 2]) / hh
                nl = np.where(side[:, None], pl * [1.0, 1.0, 0.0], pl * [0.0, 0.0, 1.0])
            else:
                nl = pl
            n = mul(nl, self.rot.T)
        return n / np.maximum(np.sqrt(dot(n, n)), EPS)[:, None]


def _slabs(o: np.ndarray, d: np.ndarray, h: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Entry and exit distances of rays through an axis-aligned box of half extents ``h``.

    Column by column: numpy reduces over a length-3 axis far slower than it combines three columns.
    """
    t_in = np.full(len(d), -np.inf)
    t_out = np.full(len(d), np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        for a in range(3):
            da = d[:, a]
            inv = 1.0 / np.where(np.abs(da) < EPS, EPS, da)
            t1 = (-h[a] - o[:, a]) * inv
            t2 = (h[a] - o[:, a]) * inv
            t_in = np.maximum(t_in, np.minimum(t1, t2))
            t_out = np.minimum(t_out, np.maximum(t1, t2))
    return t_in, t_out


def _hit_box(o: np.ndarray, d: np.ndarray, h: np.ndarray) -> np.ndarray:
    """Slab test: entry distance (rays starting inside a box miss it)."""
    t0, tf = _slabs(o, d, h)
    return np.where((tf >= t0) & (t0 > 1e-6), t0, np.inf)


def _hit_rounded_box(o: np.ndarray, d: np.ndarray, h: np.ndarray, r: float) -> np.ndarray:
    """Sphere tracing of a box of half extents ``h`` with edges rounded to radius ``r``, from where
    the ray enters the box's slabs (which hold it) until it leaves them; rays starting inside miss."""
    t, t_out = _slabs(o, d, h)
    out = np.full(len(d), np.inf)
    idx = np.flatnonzero((t_out >= t) & (t > 1e-6))
    t = t[idx]
    inner = h - min(r, float(h.min()))
    for _ in range(64):
        q = np.abs(o[idx] + t[:, None] * d[idx]) - inner
        outside = np.maximum(q, 0)
        dist = np.sqrt(dot(outside, outside)) + np.minimum(q.max(axis=1), 0) - r
        hit = dist < 1e-5
        out[idx[hit]] = t[hit]
        t = t + dist
        go = ~hit & (t <= t_out[idx])
        idx, t = idx[go], t[go]
        if not len(idx):
            break
    return out


def _hit_cylinder(o: np.ndarray, d: np.ndarray, r: float, hh: float) -> np.ndarray:
    a = d[:, 0] ** 2 + d[:, 1] ** 2
    b = o[:, 0] * d[:, 0] + o[:, 1] * d[:, 1]
    c = o[:, 0] ** 2 + o[:, 1] ** 2 - r * r
    disc = b * b - a * c
    with np.errstate(divide="ignore", invalid="ignore"):
        ts = np.where((disc >= 0) & (a > EPS), (-b - np.sqrt(np.maximum(disc, 0))) / a, np.inf)
        zs = o[:, 2] + ts * d[:, 2]
        ts = np.where((np.abs(zs) <= hh) & (ts > 1e-6), ts, np.inf)
        zc = np.where(d[:, 2] < 0, hh, -hh)  # the cap a ray can enter through
        tc = (zc - o[:, 2]) / np.where(np.abs(d[:, 2]) < EPS, EPS, d[:, 2])
    pc = o[:, :2] + tc[:, None] * d[:, :2]
    tc = np.where((dot(pc, pc) <= r * r) & (tc > 1e-6), tc, np.inf)
    return np.minimum(ts, tc)


def _hit_sphere(o: np.ndarray, d: np.ndarray, r: float, bowl: bool) -> np.ndarray:
    b = dot(o, d)
    c = dot(o, o) - r * r
    disc = b * b - c
    sq = np.sqrt(np.maximum(disc, 0))
    t0, t1 = -b - sq, -b + sq
    ok = disc >= 0
    if not bowl:
        return np.where(ok & (t0 > 1e-6), t0, np.inf)
    # keep only the lower half: first the outside, else the inside seen through the rim
    low0 = o[:, 2] + t0 * d[:, 2] <= 0
    low1 = o[:, 2] + t1 * d[:, 2] <= 0
    return np.where(ok & low0 & (t0 > 1e-6), t0, np.where(ok & low1 & (t1 > 1e-6), t1, np.inf))


def _hit_volume(
    o: np.ndarray, d: np.ndarray, size: np.ndarray, kind: str, density: float, rng: np.random.Generator
) -> np.ndarray:
    """Stochastic hit inside a foliage/mesh volume: stop after Exp(1/density) metres inside it."""
    if kind == "ellipsoid":
        os, ds = o / size, d / size
        a = dot(ds, ds)
        b = dot(os, ds)
        c = dot(os, os) - 1
        disc = b * b - a * c
        sq = np.sqrt(np.maximum(disc, 0))
        t_in, t_out = (-b - sq) / a, (-b + sq) / a
        t_out = np.where(disc >= 0, t_out, -np.inf)
    else:
        t_in, t_out = _slabs(o, d, size)
    t_in = np.maximum(t_in, 0)
    t = t_in + rng.exponential(1.0 / density, len(o))
    return np.where((t < t_out) & (t_out > t_in), t, np.inf)


def _hit_terrain(ter: Terrain, o: np.ndarray, d: np.ndarray) -> np.ndarray:
    """Newton on ``g(t) = z(t) - h(xy(t))`` from the tangent plane under each ray's origin
    (from the plane at ``ref`` for origins more than 50 m up).

    Terrain here is gentle, so the root Newton lands on is the first hit for practically every ray;
    rays that do not converge (skyward, grazing the horizon) are misses. Only rays still moving are
    iterated, so skyward rays cost one evaluation.
    """
    o = np.broadcast_to(o, d.shape)
    h0, g0 = ter.height(o[:, :2])
    with np.errstate(divide="ignore", invalid="ignore"):
        t0 = (o[:, 2] - h0) / (dot(g0, d[:, :2]) - d[:, 2])
        high = o[:, 2] - h0 > 50  # airborne: the plane at the typical height is a far better start
        t0 = np.where(high, (o[:, 2] - ter.ref) / -d[:, 2], t0)
    out = np.full(len(d), np.inf)
    idx = np.flatnonzero(np.isfinite(t0) & (t0 > 0))
    t = t0[idx]
    for _ in range(10):
        p = o[idx] + t[:, None] * d[idx]
        h, g = ter.height(p[:, :2])
        gt = p[:, 2] - h
        dg = d[idx, 2] - dot(g, d[idx, :2])
        done = np.abs(gt) < 1e-4
        out[idx[done & (t > 1e-3)]] = t[done & (t > 1e-3)]
        move = ~done & (dg < -1e-3)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (t - np.clip(gt / dg, -50, 50))[move]
        idx = idx[move]
        if not len(idx):
            break
    return out


@dataclass
class Obj:
    """One ground-truth instance: its primitives and how it looks to the sensors.

    ``palette`` (k, 3) colours are assigned per texture cell of edge ``texture`` metres (a hash of
    the cell), so a box gets printed patches, a wall faint blotches; ``smooth`` blends neighbouring
    cells instead (paint, grass); ``mix`` blends the palette with the first colour (0 = full pattern).
    ``reflectance`` drives lidar intensity, ``returns`` is the
    chance a ray that hits it gives a point at all (glass, black plastic).
    """

    semantic: int
    palette: np.ndarray
    texture: float = 0.05
    mix: float = 0.0
    smooth: bool = False
    reflectance: float = 0.5
    returns: float = 1.0
    prims: list[Prim] = field(default_factory=list)
    key: int = 0


@dataclass
class Scene:
    """Objects to scan; ``add`` returns the new object so callers can append primitives to it."""

    objects: list[Obj] = field(default_factory=list)

    def add(self, semantic: int, palette: np.ndarray, rng: np.random.Generator, **kw) -> Obj:
        obj = Obj(semantic, np.atleast_2d(np.asarray(palette, dtype=float)), key=int(rng.integers(1 << 30)), **kw)
        self.objects.append(obj)
        return obj


def box(center, half, yaw: float = 0.0, rot: np.ndarray | None = None, rounding: float = 0.0) -> Prim:
    """An oriented box from its centre and half extents (rotated by ``yaw`` about z, or by ``rot``),
    its edges rounded to radius ``rounding`` (at most its smallest half extent)."""
    half = np.asarray(half, float)
    rot = rot_z(yaw) if rot is None else rot
    return Prim("box", np.asarray(center, float), rot, half, rounding=min(float(rounding), float(half.min())))


def cylinder(center, radius: float, half_height: float, rot: np.ndarray | None = None) -> Prim:
    """A capped cylinder, axis along z unless ``rot`` turns it."""
    r = np.eye(3) if rot is None else rot
    return Prim("cylinder", np.asarray(center, float), r, np.array([radius, radius, half_height]))


def sphere(center, radius: float, bowl: bool = False) -> Prim:
    return Prim("bowl" if bowl else "sphere", np.asarray(center, float), np.eye(3), np.array([radius] * 3))


def foliage(center, radii, density: float, yaw: float = 0.0, shape: str = "ellipsoid") -> Prim:
    """A volume of leaves/mesh: ``shape`` "ellipsoid" (crowns, bushes) or "box" (hedges, fences)."""
    return Prim(shape, np.asarray(center, float), rot_z(yaw), np.asarray(radii, float), density=density)


def footprint(center_xy, half_xy, yaw: float) -> np.ndarray:
    """The four corners (4, 2) of an oriented rectangle, for overlap tests while placing objects."""
    c, s = np.cos(yaw), np.sin(yaw)
    u, v = np.array([c, s]) * half_xy[0], np.array([-s, c]) * half_xy[1]
    return np.asarray(center_xy, float) + np.array([u + v, u - v, -u - v, -u + v])


def overlaps(a: np.ndarray, b: np.ndarray, margin: float = 0.0) -> bool:
    """Separating-axis test of two convex polygons given as (k, 2) corners, with a safety ``margin``."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        for nrm in np.column_stack([-edges[:, 1], edges[:, 0]]):
            nrm = nrm / (np.linalg.norm(nrm) + EPS)
            pa, pb = a @ nrm, b @ nrm
            if pa.max() + margin <= pb.min() or pb.max() + margin <= pa.min():
                return False
    return True


def random_color(rng: np.random.Generator, sat=(0.2, 0.9), val=(0.25, 0.95), hue=None) -> np.ndarray:
    """A random RGB colour from HSV ranges (hue in [0, 1), optionally fixed)."""
    h = rng.random() if hue is None else hue % 1.0
    s, v = rng.uniform(*sat), rng.uniform(*val)
    k = (np.array([5.0, 3.0, 1.0]) + h * 6) % 6
    return v - v * s * np.clip(np.minimum(k, 4 - k), 0, 1)


def palette(rng: np.random.Generator, base: np.ndarray, n: int, spread: float) -> np.ndarray:
    """``n`` colours around ``base`` (the first is ``base``) with per-channel spread ``spread``."""
    cols = base + rng.normal(0, spread, (n, 3))
    cols[0] = base
    return np.clip(cols, 0, 1)
