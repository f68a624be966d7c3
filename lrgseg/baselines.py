"""Classical segmentation baselines (the paper's Table 1), on a prepared :class:`~lrgseg.core.features.Scan`.

Every method works on the kept voxel points; the edge-based ones on their 26-voxel adjacency
(``scan.neighbors``), as the reference does.  Each returns a raw segmentation; :func:`run_baseline`
then applies the same
clean-up as LRGNet (:func:`fill_unlabelled`: segments of at most 10 points dropped, unassigned
points take the label of the nearest labelled point in feature space).  The reference evaluated
its baselines *without* that fill-in (their unlabelled points formed one extra cluster);
``run_baseline(..., fill=False)`` reproduces that.

Default parameters (spatial ones in voxel units, so they hold at any voxel size):

============  ===============================================================================
normal        edge if ``|n_i . n_j| > threshold`` (0.99, about 8 degrees)
curvature     edge if ``|c_i - c_j| < threshold`` (0.01; c = lambda_min / sum lambda)
color         edge if ``sum (rgb_i - rgb_j)^2 < threshold`` (0.005; rgb in [0, 1]; intensity as grey)
smoothness    PCL ``RegionGrowing`` (Rabbani et al. 2006): ``angle`` 10 degrees, ``curvature`` 0.05,
              normals and growing over the 30 nearest points: the settings of PCL's reference
              figures on the mOSD table-top scans
dbscan        scikit-learn DBSCAN, ``eps`` 2 voxels, ``min_samples`` 5 (noise is filled in)
fpfh          FPFH over a ``radius`` of 3 voxels, edge if the L2-normalised histograms have dot >
              ``threshold`` (0.95); the reference's 2 voxels / 0.985 were for PCL's histograms and
              shatter surfaces with these (see docs/design.md)
feature       normal dot > 0.98 and curvature difference < 0.1 and colour distance < 0.1
============  ===============================================================================

Edge-based methods are connected components (``scipy.sparse.csgraph``) of the adjacency edges
that pass the test.
"""

from __future__ import annotations

import inspect
import math
from collections.abc import Callable

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from lrgseg.core.features import Scan, neighborhood_normals
from lrgseg.errors import LrgsegError
from lrgseg.grow.postprocess import MIN_SEGMENT, drop_small_segments, fill_unlabelled
from lrgseg.optional import optional_import

# ---------------------------------------------------------------------------------------------
# Edge-based methods


def _edges(scan: Scan) -> tuple[np.ndarray, np.ndarray]:
    """Every 26-adjacency edge once (the adjacency is symmetric)."""
    adj = sparse.triu(scan.neighbors, k=1).tocoo()
    return adj.row.astype(np.int64), adj.col.astype(np.int64)


def _components(n: int, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
    graph = sparse.csr_matrix((np.ones(len(rows), dtype=bool), (rows, cols)), shape=(n, n))
    return connected_components(graph, directed=False)[1].astype(np.int64)


def _edge_segments(scan: Scan, keep: Callable[[np.ndarray, np.ndarray], np.ndarray]) -> np.ndarray:
    rows, cols = _edges(scan)
    ok = keep(rows, cols)
    return _components(len(scan), rows[ok], cols[ok])


def _colors(scan: Scan, method: str) -> np.ndarray:
    if scan.colors is None:
        raise LrgsegError(f"the {method!r} baseline needs colour or intensity, and this cloud has neither")
    return scan.colors.astype(np.float64)


def normal_segments(scan: Scan, *, threshold: float = 0.99) -> np.ndarray:
    """Components of edges between points with (unoriented) normals within ``arccos(threshold)``."""
    n = scan.normals.astype(np.float64)
    return _edge_segments(scan, lambda r, c: np.abs(np.einsum("ij,ij->i", n[r], n[c])) > threshold)


def curvature_segments(scan: Scan, *, threshold: float = 0.01) -> np.ndarray:
    """Components of edges between points of curvature differing by less than ``threshold``."""
    curv = scan.curvature.astype(np.float64)
    return _edge_segments(scan, lambda r, c: np.abs(curv[r] - curv[c]) < threshold)


def color_segments(scan: Scan, *, threshold: float = 0.005) -> np.ndarray:
    """Components of edges between points whose squared RGB distance is below ``threshold``."""
    rgb = _colors(scan, "color")
    return _edge_segments(scan, lambda r, c: np.sum((rgb[r] - rgb[c]) ** 2, axis=1) < threshold)


def feature_segments(scan: Scan, *, normal: float = 0.98, curvature: float = 0.1, color: float = 0.1) -> np.ndarray:
    """Components of edges that pass the normal, curvature and (when there is colour) colour tests."""
    n = scan.normals.astype(np.float64)
    curv = scan.curvature.astype(np.float64)
    rgb = None if scan.colors is None else scan.colors.astype(np.float64)

    def keep(r: np.ndarray, c: np.ndarray) -> np.ndarray:
        ok = (np.abs(np.einsum("ij,ij->i", n[r], n[c])) > normal) & (np.abs(curv[r] - curv[c]) < curvature)
        if rgb is not None:
            ok &= np.sum((rgb[r] - rgb[c]) ** 2, axis=1) < color
        return ok

    return _edge_segments(scan, keep)


# ---------------------------------------------------------------------------------------------
# Smoothness-constrained region growing (PCL RegionGrowing)


def _knn(points: np.ndarray, k: int) -> np.ndarray:
    """Indices of every point's ``k`` nearest points, itself first (as PCL's k-search returns)."""
    k = int(min(k, len(points)))
    return cKDTree(points).query(points, k=k)[1].reshape(len(points), k)


def _smooth_pairs(
    normals: np.ndarray, rows: np.ndarray, cols: np.ndarray, cos_angle: float
) -> tuple[np.ndarray, np.ndarray]:
    """The neighbour pairs whose (unoriented) normals are within the angle, tested in blocks."""
    keep = np.empty(len(rows), bool)
    block = 4_000_000
    for start in range(0, len(rows), block):
        r, c = rows[start : start + block], cols[start : start + block]
        keep[start : start + block] = np.abs(np.einsum("ij,ij->i", normals[r], normals[c])) >= cos_angle
    return rows[keep], cols[keep]


def smoothness_segments(
    scan: Scan,
    *,
    angle: float = 10.0,
    curvature: float = 0.05,
    normals_k: int | None = 30,
    neighbors_k: int | None = 30,
) -> np.ndarray:
    """Region growing with a smoothness constraint, with the semantics of ``pcl::RegionGrowing``
    (smooth mode, curvature test on, residual test off).

    PCL takes seeds in ascending curvature; a region grows from each point it has accepted to
    unlabelled neighbours whose normal is within ``angle`` degrees, and an accepted neighbour grows
    further only if its curvature is at most ``curvature``.  That sequential process is computed
    exactly (the tests compare it with a plain queue-based implementation) without a per-point loop:

    1. Call points with curvature <= ``curvature`` growers.  Every grower seed comes before every
       other seed, and a region from a grower seed contains exactly the growers connected to it by
       smooth grower-grower pairs: so the cores are the connected components of those pairs.
    2. A non-grower joins the first core (in seed order) that reaches it by a smooth pair.
    3. Each remaining point, in curvature order, either was taken by an earlier seed among its
       smooth neighbours or becomes a seed that takes its still-free smooth neighbours (who do
       not grow further).  That is decided in rounds: a point is a seed once all its lower-ranked
       smooth neighbours are known not to be seeds, and taken once one of them is a seed.

    Defaults are PCL's and the mOSD reference's: normals and curvature by PCA over the
    ``normals_k`` = 30 nearest kept points (``NormalEstimation::setKSearch(30)``), growing over the
    ``neighbors_k`` = 30 nearest.  ``None`` uses the scan's own voxel-block normals and the
    26-voxel adjacency instead (faster, but a band of high-curvature points two voxels wide, as
    Kinect depth steps make, then cuts a surface apart, where 30 neighbours reach across it).
    """
    n_pts = len(scan)
    k = max(normals_k or 0, neighbors_k or 0)
    idx = _knn(scan.points, k) if k else None  # one search serves normals and growing
    if normals_k is None:
        normals, curv = scan.normals.astype(np.float64), scan.curvature.astype(np.float64)
    else:
        normals, curv = neighborhood_normals(scan.points, idx[:, :normals_k])
    if neighbors_k is None:
        rows, cols = _edges(scan)
    else:
        # Pairs of the k-NN graph, each once or twice; PCL's graph is directed, which would make
        # the result depend on the visiting order, so the pairs are taken both ways.
        nk = idx[:, 1:neighbors_k]  # PCL's k neighbours include the point itself
        rows, cols = np.repeat(np.arange(n_pts), nk.shape[1]), nk.ravel().astype(np.int64)
    rows, cols = _smooth_pairs(normals, rows, cols, math.cos(math.radians(angle)))
    order = np.argsort(curv, kind="stable")  # PCL sorts (curvature, index) pairs
    rank = np.empty(n_pts, np.int64)
    rank[order] = np.arange(n_pts)
    grower = curv <= curvature
    labels = np.full(n_pts, -1, np.int64)

    # 1. Cores: components of smooth grower-grower pairs, each ranked by its first (lowest) seed.
    both = grower[rows] & grower[cols]
    comp = _components(n_pts, rows[both], cols[both])
    labels[grower] = comp[grower]
    core_rank = np.full(n_pts, n_pts, np.int64)
    np.minimum.at(core_rank, comp[grower], rank[grower])

    # 2. Non-growers join the earliest core that reaches them.
    mixed = grower[rows] != grower[cols]
    g = np.where(grower[rows], rows, cols)[mixed]  # the grower end of each mixed pair
    q = np.where(grower[rows], cols, rows)[mixed]
    first_core = np.full(n_pts, n_pts, np.int64)
    np.minimum.at(first_core, q, core_rank[comp[g]])
    joined = first_core < n_pts
    labels[joined] = comp[order[first_core[joined]]]

    # 3. Remaining points: seeds in rank order take their free smooth neighbours.
    free = labels < 0
    e = free[rows] & free[cols]
    lower = rank[rows[e]] > rank[cols[e]]
    hi = np.where(lower, rows[e], cols[e])  # each free pair as (point, its lower-ranked neighbour)
    lo = np.where(lower, cols[e], rows[e])
    state = np.where(free, 0, -2)  # 0 undecided, 1 seed, -1 taken, -2 labelled already
    while (state == 0).any():
        undecided = state == 0
        has_seed = np.zeros(n_pts, bool)
        has_seed[hi[state[lo] == 1]] = True
        pending = np.zeros(n_pts, bool)
        pending[hi[state[lo] == 0]] = True
        state[undecided & has_seed] = -1
        state[undecided & ~has_seed & ~pending] = 1
    seeds = state == 1
    labels[seeds] = n_pts + np.flatnonzero(seeds)  # ids beyond the core component ids
    owner = np.full(n_pts, n_pts, np.int64)
    to_seed = seeds[lo]
    np.minimum.at(owner, hi[to_seed], rank[lo[to_seed]])
    taken = state == -1
    labels[taken] = n_pts + order[owner[taken]]
    return labels


# ---------------------------------------------------------------------------------------------
# Density clustering and FPFH


def dbscan_segments(scan: Scan, *, eps: float = 2.0, min_samples: int = 5) -> np.ndarray:
    """scikit-learn DBSCAN on the kept points, ``eps`` in voxel units; noise is ``-1``."""
    cluster = optional_import("sklearn.cluster", "baselines", "method 'dbscan'")
    return cluster.DBSCAN(eps=eps, min_samples=min_samples).fit_predict(scan.points / scan.voxel_size).astype(np.int64)


def fpfh_features(points: np.ndarray, normals: np.ndarray, radius: float, bins: int = 11) -> np.ndarray:
    """L2-normalised Fast Point Feature Histograms (Rusu et al. 2009), vectorised.

    For every pair within ``radius`` the Darboux-frame angles of ``pcl::computePairFeatures`` are
    binned (``bins`` per angle, 3 x ``bins`` values).  PCA normals are unoriented, so each pair's
    normals are first signed canonically (``n1 . d >= 0``, ``n1 . n2 >= 0``): the histogram then
    does not depend on normal signs, at the price of not telling convex from concave edges.
    ``SPFH`` counts are divided by the neighbour count; ``FPFH(p) = SPFH(p) + mean_q SPFH(q) / d_pq``
    with ``d`` (in the points' units, voxels here) clamped at 0.5 so that near-duplicate points do
    not dominate.
    No Open3D or PCL needed.
    """
    points = np.asarray(points, np.float64)
    normals = np.asarray(normals, np.float64)
    m = len(points)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    i, j = pairs[:, 0], pairs[:, 1]
    d = points[j] - points[i]
    dist = np.linalg.norm(d, axis=1)
    d /= np.maximum(dist, 1e-12)[:, None]
    n1, n2 = normals[i], normals[j]
    a1, a2 = np.einsum("ij,ij->i", n1, d), np.einsum("ij,ij->i", n2, d)
    # pcl::computePairFeatures takes as source the point whose normal is closer to the connecting line.
    swap = np.abs(a1) < np.abs(a2)
    src = np.where(swap[:, None], n2, n1)
    dst = np.where(swap[:, None], n1, n2)
    line = np.where(swap[:, None], -d, d)
    src *= np.where(np.einsum("ij,ij->i", src, line) < 0, -1.0, 1.0)[:, None]
    dst *= np.where(np.einsum("ij,ij->i", src, dst) < 0, -1.0, 1.0)[:, None]
    v = np.cross(line, src)
    v /= np.maximum(np.linalg.norm(v, axis=1), 1e-12)[:, None]
    w = np.cross(src, v)
    f_alpha = np.einsum("ij,ij->i", v, dst)  # in [-1, 1]
    f_phi = np.einsum("ij,ij->i", src, line)  # in [0, 1] after the signing
    f_theta = np.arctan2(np.einsum("ij,ij->i", w, dst), np.einsum("ij,ij->i", src, dst))  # in [-pi/2, pi/2]
    binned = [
        np.clip((bins * x).astype(np.int64), 0, bins - 1)
        for x in ((f_theta + np.pi / 2) / np.pi, (f_alpha + 1) / 2, f_phi)
    ]
    ends = np.concatenate([i, j])
    spfh = np.zeros((m, 3 * bins))
    for k, b in enumerate(binned):
        spfh[:, k * bins : (k + 1) * bins] = np.bincount(ends * bins + np.tile(b, 2), minlength=m * bins).reshape(
            m, bins
        )
    count = np.bincount(ends, minlength=m).astype(np.float64)
    spfh /= np.maximum(count, 1)[:, None]
    weight = 1.0 / np.maximum(np.tile(dist, 2), 0.5)
    mix = sparse.csr_matrix((weight, (ends, np.concatenate([j, i]))), shape=(m, m))
    fpfh = spfh + (mix @ spfh) / np.maximum(count, 1)[:, None]
    return fpfh / np.maximum(np.linalg.norm(fpfh, axis=1), 1e-12)[:, None]


def fpfh_segments(scan: Scan, *, radius: float = 3.0, threshold: float = 0.95) -> np.ndarray:
    """Components of adjacency edges whose FPFH descriptors (``radius`` in voxel units) have dot
    product above ``threshold``, as the reference's ``fpfh`` mode."""
    desc = fpfh_features(scan.points / scan.voxel_size, scan.normals, radius)
    return _edge_segments(scan, lambda r, c: np.einsum("ij,ij->i", desc[r], desc[c]) > threshold)


# ---------------------------------------------------------------------------------------------
# Registry


#: Baseline name -> function ``f(scan, **params) -> raw labels per kept point`` (-1 none).
METHODS: dict[str, Callable[..., np.ndarray]] = {
    "normal": normal_segments,
    "curvature": curvature_segments,
    "color": color_segments,
    "smoothness": smoothness_segments,
    "dbscan": dbscan_segments,
    "fpfh": fpfh_segments,
    "feature": feature_segments,
}


def default_params(name: str) -> dict[str, object]:
    """The documented default parameters of baseline ``name``."""
    sig = inspect.signature(METHODS[name])
    return {k: p.default for k, p in sig.parameters.items() if p.kind is inspect.Parameter.KEYWORD_ONLY}


def run_baseline(
    name: str, scan: Scan, *, fill: bool = True, min_size: int = MIN_SEGMENT, **params: object
) -> np.ndarray:
    """Labels (int32 per kept point) of baseline ``name`` after the LRGNet clean-up.

    ``fill=False`` only drops segments of at most ``min_size`` points and leaves them ``-1``, as the
    reference's own baseline evaluation did.
    """
    if name not in METHODS:
        raise LrgsegError(f"unknown baseline {name!r}; choose from {', '.join(METHODS)}")
    unknown = sorted(set(params) - set(default_params(name)))
    if unknown:
        raise LrgsegError(
            f"baseline {name!r} has no parameter {', '.join(unknown)}; "
            f"its parameters: {', '.join(f'{k}={v}' for k, v in default_params(name).items())}"
        )
    raw = METHODS[name](scan, **params)
    if fill:
        return fill_unlabelled(scan, raw, min_size)
    return drop_small_segments(raw, min_size)


__all__ = [
    "METHODS",
    "MIN_SEGMENT",
    "color_segments",
    "curvature_segments",
    "dbscan_segments",
    "default_params",
    "drop_small_segments",
    "feature_segments",
    "fill_unlabelled",
    "fpfh_features",
    "fpfh_segments",
    "normal_segments",
    "run_baseline",
    "smoothness_segments",
]
