"""Sensor simulation: ray patterns, first-hit ray casting against a :class:`Scene`, and sensor effects.

Every sensor is a set of rays (one origin for a camera or a terrestrial scanner, one origin per ray
for mobile and airborne lidar). A ray gives at most one point: the nearest surface it hits, so
occlusion, shadows behind objects and range-dependent density come out of the geometry itself. On
top of that come the effects that matter for segmentation: depth noise, depth quantisation, losses
at grazing incidence and on dark or glassy materials, colour texture and shading, lidar intensity.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from lrgseg.cloud import PointCloud

from .shapes import Scene, dot, mul, unit


@dataclass
class Hits:
    """What the rays hit: distance, unit normal, object and primitive index (-1 = nothing)."""

    t: np.ndarray
    normal: np.ndarray
    obj: np.ndarray
    prim: np.ndarray
    volume: np.ndarray

    def select(self, sel: np.ndarray) -> Hits:
        """The hits of the rays picked by an index array or boolean mask."""
        return Hits(self.t[sel], self.normal[sel], self.obj[sel], self.prim[sel], self.volume[sel])


def pinhole_rays(width: int, height: int, fov_h_deg: float) -> np.ndarray:
    """Unit ray directions (height*width, 3) of a pinhole camera in its own frame (x right, y down, z ahead)."""
    f = (width / 2) / np.tan(np.radians(fov_h_deg) / 2)
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    return unit(np.column_stack([u.ravel() / f, v.ravel() / f, np.ones(u.size)]))


def spherical_rays(n_az: int, n_el: int, el_range: tuple[float, float], rng: np.random.Generator) -> np.ndarray:
    """Unit directions of a terrestrial scanner sweeping ``n_az`` columns of ``n_el`` elevations (degrees).

    A small random phase per column and jitter per ray keep the pattern from being a perfect lattice,
    as the mirror and turret encoders of a real scanner do.
    """
    az = (np.arange(n_az) + rng.random()) * (2 * np.pi / n_az)
    el = np.radians(np.linspace(el_range[0], el_range[1], n_el))
    step = el[1] - el[0] if n_el > 1 else 0.0
    az_g, el_g = np.meshgrid(az, el, indexing="ij")
    el_g = el_g + rng.uniform(-0.15, 0.15, el_g.shape) * step
    az_g = az_g + rng.uniform(-0.15, 0.15, az_g.shape) * (2 * np.pi / n_az)
    ce = np.cos(el_g)
    return np.column_stack([(ce * np.cos(az_g)).ravel(), (ce * np.sin(az_g)).ravel(), np.sin(el_g).ravel()])


CHUNK = 64


def _chunks(origins: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, ...]:
    """Bounds of each run of CHUNK consecutive rays: origin centre and spread, axis and cos of half-angle.

    The ray patterns here are generated in coherent order (image rows, scan columns and lines), so a
    run of consecutive rays is a narrow cone from a small origin region.
    """
    n = len(dirs)
    starts = np.arange(0, n, CHUNK)
    counts = np.diff(np.append(starts, n))
    axis = np.add.reduceat(dirs, starts, axis=0)
    axis /= np.maximum(np.linalg.norm(axis, axis=1, keepdims=True), 1e-12)
    cos_half = np.minimum.reduceat(dot(dirs, np.repeat(axis, counts, axis=0)), starts)
    if origins.ndim == 1:
        return starts, counts, np.broadcast_to(origins, axis.shape), np.zeros(len(starts)), axis, cos_half
    oc = np.add.reduceat(origins, starts, axis=0) / counts[:, None]
    off = origins - np.repeat(oc, counts, axis=0)
    spread = np.sqrt(np.maximum.reduceat(dot(off, off), starts))
    return starts, counts, oc, spread, axis, cos_half


def _chunk_candidates(chunks: tuple[np.ndarray, ...], c: np.ndarray, r: float) -> np.ndarray:
    """Indices of the rays in chunks whose cone can reach the sphere (c, r)."""
    starts, counts, oc, spread, axis, cos_half = chunks
    w = c - oc
    dist = np.sqrt(dot(w, w))
    reach = r + spread
    cos_w = dot(w, axis) / np.maximum(dist, 1e-12)
    half = np.arccos(np.clip(cos_half, -1, 1)) + np.arcsin(np.clip(reach / np.maximum(dist, 1e-12), 0, 1))
    hit = (dist <= reach) | (cos_w >= np.cos(np.minimum(half, np.pi)))
    sel = np.flatnonzero(hit)
    if not len(sel):
        return np.zeros(0, dtype=np.int64)
    cnt = counts[sel]
    return np.repeat(starts[sel] - np.cumsum(cnt) + cnt, cnt) + np.arange(cnt.sum())


def _cull(c: np.ndarray, r: float, o: np.ndarray, d: np.ndarray, t_best: np.ndarray) -> np.ndarray:
    """Indices of rays that pass within ``r`` of ``c`` ahead of their origin and before their current hit."""
    w = c - o
    tca = mul(d, w) if w.ndim == 1 else dot(d, w)
    ww = w @ w if w.ndim == 1 else dot(w, w)
    d2 = ww - tca * tca
    return np.flatnonzero((d2 <= r * r) & (tca + r > 0) & (tca - r < t_best))


def cast(scene: Scene, origins: np.ndarray, dirs: np.ndarray, rng: np.random.Generator) -> Hits:
    """First hit of every ray; ``origins`` is one (3,) origin or one per ray (n, 3).

    Rays are culled per object by chunk cones, then per primitive against bounding spheres, so a
    primitive costs in proportion to the rays that can reach it. Normals are computed once, at the
    final hits.
    """
    n = len(dirs)
    single = origins.ndim == 1
    chunks = _chunks(origins, dirs)
    t_best = np.full(n, np.inf)
    prim_id = np.full(n, -1, dtype=np.int64)
    prims = _prims(scene)
    k = 0
    for obj in scene.objects:
        radii = np.array([p.radius for p in obj.prims])
        if np.isfinite(radii).all():
            centers = np.array([p.center for p in obj.prims])
            oc = (centers.min(axis=0) + centers.max(axis=0)) / 2
            cand = _chunk_candidates(chunks, oc, float((np.linalg.norm(centers - oc, axis=1) + radii).max()))
        else:
            cand = np.arange(n)
        if len(obj.prims) > 1 and len(cand):  # gather once for all of the object's primitives
            d_cand, o_cand = dirs[cand], (origins if single else origins[cand])
        for prim in obj.prims:
            if len(cand):
                if np.isfinite(prim.radius):
                    if len(obj.prims) == 1:
                        d_cand, o_cand = dirs[cand], (origins if single else origins[cand])
                    sub = cand[_cull(prim.center, prim.radius, o_cand, d_cand, t_best[cand])]
                else:
                    sub = cand
                if len(sub):
                    t = prim.intersect(origins if single else origins[sub], dirs[sub], rng)
                    closer = t < t_best[sub]
                    idx = sub[closer]
                    t_best[idx] = t[closer]
                    prim_id[idx] = k
            k += 1
    prim_obj = np.array([i for i, o in enumerate(scene.objects) for _ in o.prims] + [-1])
    normal = np.zeros((n, 3))
    volume = np.zeros(n, dtype=bool)
    for pk, idx in _groups(prim_id):
        if pk >= 0:
            p = prims[pk][1]
            o = origins if single else origins[idx]
            normal[idx] = p.normal(o + t_best[idx, None] * dirs[idx], dirs[idx], rng)
            volume[idx] = p.density > 0
    return Hits(t_best, normal, prim_obj[prim_id], prim_id, volume)


def keep_mask(
    scene: Scene,
    hits: Hits,
    dirs: np.ndarray,
    rng: np.random.Generator,
    max_range: float,
    graze_deg: tuple[float, float],
    min_range: float = 0.0,
) -> np.ndarray:
    """Which rays return a point: in range, not lost at grazing incidence, not lost on dark/glassy objects.

    The chance of a return falls linearly from 1 at ``graze_deg[0]`` incidence to 0 at ``graze_deg[1]``
    (foliage volumes are exempt: their returns do not depend on a surface angle).
    """
    ok = (hits.obj >= 0) & (hits.t < max_range) & (hits.t > min_range)
    cosi = np.abs(dot(hits.normal, dirs))
    c0, c1 = np.cos(np.radians(graze_deg[0])), np.cos(np.radians(graze_deg[1]))
    p = np.where(hits.volume, 1.0, np.clip((cosi - c1) / (c0 - c1), 0, 1))
    returns = np.array([o.returns for o in scene.objects] + [0.0])
    p = p * returns[hits.obj]
    return ok & (rng.random(len(ok)) < p)


def _prims(scene: Scene) -> list:
    return [(obj, p) for obj in scene.objects for p in obj.prims]


def _groups(ids: np.ndarray):
    """(id, indices) for each distinct id, via one sort instead of one mask per id."""
    order = np.argsort(ids, kind="stable")
    uniq, start = np.unique(ids[order], return_index=True)
    return zip(uniq, np.split(order, start[1:]))


def _cell_hash(cell: np.ndarray, salt: int) -> np.ndarray:
    h = (cell[:, 0] * 73856093) ^ (cell[:, 1] * 19349663) ^ (cell[:, 2] * 83492791) ^ salt
    return (h ^ (h >> 13)) & 0x7FFFFFFF


def texture_colors(scene: Scene, xyz: np.ndarray, prim: np.ndarray) -> np.ndarray:
    """Base colour of each point: its object's palette, chosen per texture cell in the primitive's frame.

    Blocky cells look like printed packaging and books; ``smooth`` objects blend the palette colours
    of the 8 surrounding lattice points (value noise), which looks like paint, grass and bark.
    """
    prims = _prims(scene)
    out = np.empty((len(xyz), 3))
    for k, idx in _groups(prim):
        obj, p = prims[k]
        colors = obj.palette if p.palette is None else np.atleast_2d(p.palette)
        local = mul(xyz[idx] - p.center, p.rot) / obj.texture
        salt = obj.key + 7919 * int(k)
        if obj.smooth:
            base = np.floor(local).astype(np.int64)
            f = local - base
            f = f * f * (3 - 2 * f)
            pal = np.zeros((len(idx), 3))
            for corner in np.ndindex(2, 2, 2):
                w = np.ones(len(idx))
                for a in range(3):
                    w = w * (f[:, a] if corner[a] else 1 - f[:, a])
                pal += w[:, None] * colors[_cell_hash(base + corner, salt) % len(colors)]
        else:
            pal = colors[_cell_hash(np.floor(local).astype(np.int64), salt) % len(colors)]
        out[idx] = pal * (1 - obj.mix) + colors[0] * obj.mix
    return out


def shade(base: np.ndarray, normal: np.ndarray, dirs: np.ndarray, light: np.ndarray, ambient: float) -> np.ndarray:
    """Lambertian shading with the normal turned towards the sensor (what a camera sees of a surface)."""
    n = np.where((dot(normal, dirs) > 0)[:, None], -normal, normal)
    lam = np.clip(mul(n, light), 0, 1)
    return base * (ambient + (1 - ambient) * lam)[:, None]


def lidar_intensity(scene: Scene, hits: Hits, dirs: np.ndarray, rng: np.random.Generator, noise: float) -> np.ndarray:
    """Intensity in [0, 1]: reflectance times cosine of incidence, plus speckle.

    No range term: scanners' exported intensities are usually range-corrected already.
    """
    refl = np.array([o.reflectance for o in scene.objects])[hits.obj]
    cosi = np.where(hits.volume, 0.6, np.abs(dot(hits.normal, dirs)))
    val = refl * (0.35 + 0.65 * cosi)
    val = val * (1 + rng.normal(0, 0.08 * noise, len(val)))
    return np.clip(val, 0, 1).astype(np.float32)


def to_cloud(
    scene: Scene, xyz: np.ndarray, obj: np.ndarray, colors: np.ndarray | None, intensity: np.ndarray | None
) -> PointCloud:
    """The output contract: contiguous instance ids 0..K-1 over the objects that got points, and semantics."""
    uniq, inst = np.unique(obj, return_inverse=True)
    sem = np.array([scene.objects[i].semantic for i in uniq], dtype=np.int32)[inst]
    return PointCloud.from_arrays(
        xyz.astype(np.float64),
        colors=None if colors is None else np.clip(colors, 0, 1).astype(np.float32),
        intensity=intensity,
        instance=inst.astype(np.int32),
        semantic=sem,
    )


def voxel_first(xyz: np.ndarray, size: float) -> np.ndarray:
    """Sorted indices of the first point of each ``size`` voxel (how the mOSD scans were thinned)."""
    key = np.floor((xyz - xyz.min(axis=0)) / size).astype(np.int64)
    span = key.max(axis=0) + 1
    flat = (key[:, 0] * span[1] + key[:, 1]) * span[2] + key[:, 2]
    return np.sort(np.unique(flat, return_index=True)[1])
