"""What happens to the labels after growing: joining split surfaces, filling in small segments,
and the one renumbering (0..K-1 by first point) every output goes through."""

from __future__ import annotations

import numpy as np
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from scipy.spatial import cKDTree

from lrgseg.core.features import Scan
from lrgseg.grow.engine import GrowContext, Region, csr_neighbors

MIN_SEGMENT = 10  #: segments with at most this many points are dropped and filled in


def renumber_by_first_point(labels: np.ndarray, keep: np.ndarray | None = None) -> np.ndarray:
    """Renumber labels 0..K-1 in order of each one's first point; -1 (and labels where ``keep`` of
    the label's 0..K index is False) become -1.  The one renumbering every output goes through."""
    labels = np.asarray(labels)
    out = np.full(labels.shape, -1, dtype=np.int32)
    valid = labels >= 0
    if not valid.any():
        return out
    _, first, inverse = np.unique(labels[valid], return_index=True, return_inverse=True)
    if keep is None:
        keep = np.ones(len(first), dtype=bool)
    order = np.argsort(np.where(keep, first, np.iinfo(np.int64).max), kind="stable")
    new_id = np.full(len(first), -1, dtype=np.int32)
    new_id[order[: int(keep.sum())]] = np.arange(int(keep.sum()), dtype=np.int32)
    out[valid] = new_id[inverse.ravel()]
    return out


def drop_small_segments(labels: np.ndarray, min_size: int = MIN_SEGMENT) -> np.ndarray:
    """Segments of at most ``min_size`` points become ``-1``; the rest are renumbered 0..K-1 in
    order of their first point."""
    labels = np.asarray(labels)
    valid = labels >= 0
    if not valid.any():
        return np.full(labels.shape, -1, dtype=np.int32)
    _, counts = np.unique(labels[valid], return_counts=True)
    return renumber_by_first_point(labels, keep=counts > min_size)


def fill_unlabelled(scan: Scan, labels: np.ndarray, min_size: int = MIN_SEGMENT) -> np.ndarray:
    """Drop segments of at most ``min_size`` points, then give every unlabelled point the label of
    its nearest labelled point in feature space (``scan.features``: position in voxel units,
    colour, normal, curvature), as the reference does for LRGNet.

    Returns int32 labels 0..K-1.  When no segment is bigger than ``min_size`` (a scan of scattered
    points) the segments are kept as they are rather than leaving the whole scan without instances.
    """
    out = drop_small_segments(labels, min_size)
    if not (out >= 0).any():
        out = drop_small_segments(labels, 0)
    missing = out < 0
    if missing.any() and not missing.all():
        tree = cKDTree(scan.features[~missing])
        _, nearest = tree.query(scan.features[missing], k=1)
        out[missing] = out[~missing][nearest]
    return out.astype(np.int32)


def join_split_regions(
    ctx: GrowContext,
    policy,
    labels: np.ndarray,
    min_points: int,
    *,
    rng: np.random.Generator,
    min_border: int = 10,
    batch: int = 64,
) -> np.ndarray:
    """Join touching segments of at least ``min_points`` points that the policy would grow into
    each other, both ways; returns the new labels (same numbering scheme, -1 kept).

    Greedy growing sometimes ends one large surface in two parts (a region seeded on a flat
    object flows onto the table under it and stops there; the rest of the table grows later).
    For each pair of such segments that touch along at least ``min_border`` points (in the growing
    graph), the policy is shown one segment as the region and the other's border points as its
    frontier, as if the first had been grown with the second still free; the pair is joined when
    the mean add probability exceeds 0.5 in both directions.  Only large segments are tested:
    on small ones the test is unreliable (``docs/design.md``).
    """
    labels = np.asarray(labels)
    valid = labels >= 0
    if not valid.any() or min_points <= 0:
        return labels
    sizes = np.bincount(labels[valid])
    big = np.zeros(len(labels), dtype=bool)
    big[valid] = sizes[labels[valid]] >= min_points
    borders = _touching_borders(ctx, labels, big, min_border)
    if not borders:
        return labels
    order = np.argsort(labels, kind="stable")  # stable: each segment's points stay sorted, as Region wants
    starts = np.searchsorted(labels[order], np.arange(len(sizes) + 1))
    pairs = list(borders)
    means = {}
    for i in range(0, len(pairs), batch):
        chunk = pairs[i : i + batch]
        regions = []
        for a, b in chunk:
            members = order[starts[a] : starts[a + 1]]
            regions.append(Region(members=members, frontier=borders[(a, b)], rejected=members[:0], recent=[]))
        for pair, decision in zip(chunk, policy(ctx, regions, rng)):
            means[pair] = float(decision.p_add.mean())
    joined = np.array([(a, b) for (a, b) in pairs if a < b and min(means[(a, b)], means.get((b, a), 0.0)) > 0.5])
    if len(joined) == 0:
        return labels
    graph = coo_matrix((np.ones(len(joined)), (joined[:, 0], joined[:, 1])), shape=(len(sizes), len(sizes)))
    _, component = connected_components(graph, directed=False)
    out = labels.copy()
    out[valid] = component[labels[valid]]
    return out


def _touching_borders(
    ctx: GrowContext, labels: np.ndarray, big: np.ndarray, min_border: int, chunk: int = 1 << 16
) -> dict[tuple[int, int], np.ndarray]:
    """For each ordered pair (a, b) of touching large segments: the sorted points of b adjacent to
    a, when there are at least ``min_border`` of them.  Edges are visited in chunks of points, so
    memory stays bounded on scans of millions of points."""
    n_labels = int(labels.max()) + 1
    found = [np.zeros((0, 2), dtype=np.int64)]
    points = np.nonzero(big)[0]
    for lo in range(0, len(points), chunk):
        rows = points[lo : lo + chunk]
        degree = ctx.indptr[rows + 1] - ctx.indptr[rows]
        cols = csr_neighbors(ctx.indptr, ctx.indices, rows)
        la, lb = np.repeat(labels[rows], degree), labels[cols]
        cross = big[cols] & (la != lb)
        found.append(np.stack([la[cross].astype(np.int64) * n_labels + lb[cross], cols[cross]], axis=1))
    edges = np.unique(np.concatenate(found), axis=0)  # sorted by pair, then point
    pair_keys, first = np.unique(edges[:, 0], return_index=True)
    return {
        divmod(int(key), n_labels): border
        for key, border in zip(pair_keys, np.split(edges[:, 1], first[1:]))
        if len(border) >= min_border
    }
