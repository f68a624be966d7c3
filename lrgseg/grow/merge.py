"""Region-level clean-up after growing: join touching segments that are one plane in one colour, and
give a large plane back the points the segments beside it took.

Growing decides point by point at a region's frontier, so a large surface whose colour drifts
(a wall lit by one lamp) or whose fused geometry ripples can end in several pure pieces. Seen whole,
two such pieces are one plane: their normals agree, their common border lies on both planes, and
the colours on either side of it match. :func:`merge_coplanar` joins exactly those pairs, so it never joins two
surfaces at an angle (seat and back of a sofa, wall and floor), nor a picture or a door that differs
in colour from its wall or stands a voxel proud of it.

The tolerances were set on development rooms with real scans' faults (doubled, wavy, turned
surfaces: docs/experiments/real-rooms.md, "A development set that reproduces the failure"), where
the pieces of one wall lie up to 0.8 voxels apart and their colours drift by up to 0.2.

Growing also runs on from an object into the wall or floor behind it: :func:`reclaim_plane_points`
gives such points back to the plane they lie on (its settings chosen on the same rooms).
"""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from lrgseg.core.features import Scan


def _plane_fits(points: np.ndarray, labels: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Centre (n, 3), unit normal (n, 3) and rms distance from the plane (n,) of each segment 0..n-1."""
    count = np.maximum(np.bincount(labels, minlength=n), 1).astype(np.float64)
    centre = np.stack([np.bincount(labels, points[:, a], minlength=n) for a in range(3)], axis=1) / count[:, None]
    d = points - centre[labels]
    cov = np.empty((n, 3, 3))
    for a in range(3):
        for b in range(a, 3):
            cov[:, a, b] = cov[:, b, a] = np.bincount(labels, d[:, a] * d[:, b], minlength=n) / count
    values, vectors = np.linalg.eigh(cov)
    return centre, vectors[:, :, 0], np.sqrt(np.maximum(values[:, 0], 0.0))


def _planes(
    scan: Scan, labels: np.ndarray, min_points: int, max_rms: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray] | None:
    """The scan's points in voxel units, and per segment 0..n-1 its centre, unit normal and whether it
    is a plane (``min_points`` voxel points or more within ``max_rms`` voxels rms of it); None where
    no point has a segment."""
    valid = labels >= 0
    if not valid.any():
        return None
    n = int(labels.max()) + 1
    points = scan.points / scan.voxel_size
    centre, normal, rms = _plane_fits(points[valid], labels[valid], n)
    return points, centre, normal, (np.bincount(labels[valid], minlength=n) >= min_points) & (rms <= max_rms)


def merge_coplanar(
    scan: Scan,
    labels: np.ndarray,
    *,
    min_points: int = 30,
    max_angle: float = 10.0,
    max_offset: float = 0.8,
    max_rms: float = 1.0,
    max_colour: float = 0.2,
    max_gap: float = 12.0,
    min_pairs: int = 5,
    per_segment: int = 120,
    seed: int = 0,
) -> np.ndarray:
    """Labels with nearby coplanar, same-coloured segments joined (-1 kept; ids may have gaps).

    Segments of at least ``min_points`` voxel points whose points lie within ``max_rms`` voxels (rms)
    of their plane are candidates; up to ``per_segment`` of each one's points stand for it. Two
    candidates with at least ``min_pairs`` pairs of such points within ``max_gap`` voxels (1.8: touching;
    more bridges the gap an occluding object leaves in a wall) are joined when their normals differ by
    at most ``max_angle`` degrees, those close points lie within ``max_offset`` voxels (mean) of both
    planes, and the mean colours (RGB or intensity in [0, 1]) of the close points on the two sides
    differ by at most ``max_colour`` (Euclidean); scans without colour skip that test.
    """
    labels = np.asarray(labels)
    fits = _planes(scan, labels, min_points, max_rms)
    if fits is None:
        return labels
    points, centre, normal, candidate = fits
    valid, n = labels >= 0, len(candidate)
    lab = labels[valid]
    members = np.flatnonzero(valid & candidate[np.where(valid, labels, 0)])
    members, rank = _shuffled_ranks(members, labels, np.random.default_rng(seed))
    picked = members[rank < per_segment]
    if len(picked) < 2:
        return labels
    close = cKDTree(points[picked]).query_pairs(max_gap, output_type="ndarray")
    p, q = picked[close[:, 0]], picked[close[:, 1]]
    a, b = labels[p], labels[q]
    cross = a != b
    p, q, a, b = p[cross], q[cross], a[cross], b[cross]
    swap = a > b
    p[swap], q[swap], a[swap], b[swap] = q[swap], p[swap], b[swap], a[swap]
    if not len(a):
        return labels
    pair, which, count = np.unique(a.astype(np.int64) * n + b, return_inverse=True, return_counts=True)
    # how far each side's close points lie from the other's plane, on average per pair
    off = np.maximum(
        np.abs(np.einsum("ij,ij->i", normal[a], points[q] - centre[a])),
        np.abs(np.einsum("ij,ij->i", normal[b], points[p] - centre[b])),
    )
    pa, pb = np.divmod(pair, n)
    ok = (count >= min_pairs) & (np.bincount(which, off) / count <= max_offset)
    ok &= np.abs(np.einsum("ij,ij->i", normal[pa], normal[pb])) >= np.cos(np.radians(max_angle))
    if scan.colors is not None:  # the colours on the two sides (a drift across a wall is gradual)
        side_a = np.stack([np.bincount(which, scan.colors[p, c]) for c in range(3)], axis=1)
        side_b = np.stack([np.bincount(which, scan.colors[q, c]) for c in range(3)], axis=1)
        ok &= np.linalg.norm(side_a - side_b, axis=1) / count <= max_colour
    if not ok.any():
        return labels
    graph = coo_matrix((np.ones(int(ok.sum())), (pa[ok], pb[ok])), shape=(n, n))
    _, component = connected_components(graph, directed=False)
    out = labels.copy()
    out[valid] = component[lab]
    return out


def reclaim_plane_points(
    scan: Scan,
    labels: np.ndarray,
    *,
    min_points: int = 100,
    max_rms: float = 0.6,
    max_offset: float = 0.4,
    max_angle: float = 45.0,
    max_share: float = 0.5,
    rounds: int = 3,
    per_segment: int = 120,
    seed: int = 0,
) -> np.ndarray:
    """Labels with the points a large plane lost to the segments beside it given back (-1 kept).

    Growing from a bookcase or a sofa runs on into the wall or floor behind it for a voxel or two,
    and slivers of a wall end up in segments of their own; seen whole, those points lie on the
    wall's plane. Segments of at least ``min_points`` voxel points within ``max_rms`` voxels (rms)
    of their plane take back, ``rounds`` times over, each touching point of another segment that
    lies within ``max_offset`` voxels of the plane with a normal within ``max_angle`` degrees of
    it, unless that segment itself lies on the plane (a ``max_share`` or more of up to
    ``per_segment`` of its points: a picture, a rug, a coplanar piece, which :func:`merge_coplanar`
    judges). A point two planes claim goes to the nearer.
    """
    labels = np.array(labels, copy=True)
    fits = _planes(scan, labels, min_points, max_rms)
    if fits is None or not fits[3].any():
        return labels
    points, centre, normal, plane = fits
    n = len(plane)
    edges = scan.neighbors.tocoo()  # symmetric: every touching pair both ways
    cos = np.cos(np.radians(max_angle))
    rng = np.random.default_rng(seed)
    for _ in range(rounds):
        a, b = labels[edges.row], labels[edges.col]
        near = (a != b) & (a >= 0) & (b >= 0)
        near[near] = plane[a[near]]
        point, a, b = edges.col[near], a[near], b[near]
        offset = np.abs(np.einsum("ij,ij->i", points[point] - centre[a], normal[a]))
        near = (offset <= max_offset) & (np.abs(np.einsum("ij,ij->i", scan.normals[point], normal[a])) >= cos)
        point, a, b, offset = point[near], a[near], b[near], offset[near]
        if not len(point):
            break
        pair, which = np.unique(a.astype(np.int64) * n + b, return_inverse=True)
        pa, pb = np.divmod(pair, n)
        sample = _samples(labels, n, per_segment, rng)[pb]  # (pairs, per_segment), -1 padded
        held = sample >= 0
        off = np.abs(np.einsum("ijk,ik->ij", points[np.maximum(sample, 0)] - centre[pa][:, None], normal[pa]))
        on_plane = ((off <= max_offset) & held).sum(1) >= max_share * held.sum(1)
        keep = ~on_plane[which]
        point, a, offset = point[keep], a[keep], offset[keep]
        if not len(point):
            break
        order = np.lexsort((offset, point))  # per point, its nearest claiming plane first
        first = order[np.r_[True, point[order][1:] != point[order][:-1]]]
        labels[point[first]] = a[first]
    return labels


def _samples(labels: np.ndarray, n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """(n, size) indices of up to ``size`` random points of each segment 0..n-1, padded with -1."""
    members, rank = _shuffled_ranks(np.flatnonzero(labels >= 0), labels, rng)
    kept = rank < size
    table = np.full((n, size), -1, dtype=np.int64)
    table[labels[members[kept]], rank[kept]] = members[kept]
    return table


def _shuffled_ranks(members: np.ndarray, labels: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """``members`` shuffled, and each one's rank among its own segment's shuffled members."""
    members = rng.permutation(members)
    order = np.argsort(labels[members], kind="stable")
    ordered = labels[members][order]
    rank = np.empty(len(members), np.int64)
    rank[order] = np.arange(len(members)) - np.searchsorted(ordered, ordered)
    return members, rank
