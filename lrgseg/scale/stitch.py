"""Stitching tiles into one labelling: an instance that crosses a tile border gets one id.

Why continuity rather than overlap: each tile grows its regions from its own seeds, so a surface
larger than the buffer (a road, a field of ground) is cut into different pieces in two neighbouring
tiles, and no piece of one matches a piece of the other by IoU.  What does carry across is the
growing itself: a segment of tile A that runs over A's border into B's core has grown through
points that B labels too.  The segment is joined to the B segment that holds most of that run-on
(more than ``min_share`` of it), and B's segments that run into A's core are joined the same way,
so a piece of ground that B cut off joins A's ground from B's side.  The joins are the edges of a
graph over (tile, segment) nodes whose connected components are the instances.

Everything here depends on the tiles' labels only, never on the order in which tiles finish: the
final ids are numbered by each instance's first point in file order.
"""

from __future__ import annotations

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

MIN_SHARE = 0.5  #: a segment is joined to the neighbour's segment holding more than this share of its run-on


def continuity_pairs(a: np.ndarray, b: np.ndarray, min_share: float = MIN_SHARE) -> np.ndarray:
    """(k, 2) pairs (label of ``a``, label of ``b``) where the b label holds more than ``min_share``
    of the a label's points.  ``a`` and ``b`` label the same points (all in b's tile core); -1 is
    never paired but counts in a label's total; ties go to the smaller b label."""
    has_a = a >= 0
    a, b = a[has_a], b[has_a]
    if not len(a):
        return np.zeros((0, 2), np.int64)
    ua, ia = np.unique(a, return_inverse=True)
    total = np.bincount(ia)
    both = b >= 0
    ub, ib = np.unique(b[both], return_inverse=True)
    codes, counts = np.unique(ia[both].astype(np.int64) * max(len(ub), 1) + ib, return_counts=True)
    pa, pb = np.divmod(codes, max(len(ub), 1))
    best = np.lexsort((pb, -counts, pa))  # per a: most points first, then the smallest b
    first = best[np.r_[True, pa[best][1:] != pa[best][:-1]]] if len(best) else best
    keep = first[counts[first] > min_share * total[pa[first]]]
    return np.stack([ua[pa[keep]], ub[pb[keep]]], axis=1).astype(np.int64)


class Stitcher:
    """Collects tile results in any order and keeps only what unfinished neighbours still need.

    A result is the tile's core points (file indices, ascending, and labels) and its border band
    (indices ascending, labels, whether each is in the tile's core).  Each core point gets a node
    id (tile-local label + the tile's node offset) in ``nodes``, an int32 array (memory-mapped for
    large inputs) in file order.
    """

    def __init__(self, nodes: np.ndarray, neighbors, min_share: float = MIN_SHARE):
        self.nodes = nodes
        self.neighbors = neighbors  # tile -> the non-empty tiles around it
        self.min_share = min_share
        self.firsts: list[np.ndarray] = []
        self.edges: list[np.ndarray] = [np.zeros((0, 2), np.int64)]
        self.borders: dict[int, tuple[np.ndarray, np.ndarray, np.ndarray]] = {}
        self.done: set[int] = set()
        self.count = 0

    def add(
        self,
        tile: int,
        core_index: np.ndarray,
        core_labels: np.ndarray,
        band_index: np.ndarray,
        band_labels: np.ndarray,
        band_core: np.ndarray,
    ) -> None:
        labels_max = max(int(core_labels.max(initial=-1)), int(band_labels.max(initial=-1)))
        offset, size = self.count, labels_max + 1
        self.count += size
        self.nodes[core_index] = np.where(core_labels >= 0, core_labels + offset, -1)
        first = np.full(size, np.iinfo(np.int64).max)
        ids, at = np.unique(core_labels, return_index=True)  # core_index is ascending
        first[ids[ids >= 0]] = core_index[at[ids >= 0]]
        self.firsts.append(first)
        band_nodes = np.where(band_labels >= 0, band_labels + offset, -1)
        for nb in self.neighbors(tile):
            if nb in self.borders:
                self.edges.append(self._pairs((band_index, band_nodes, band_core), self.borders[nb]))
        self.borders[tile] = (band_index, band_nodes, band_core)
        self.done.add(tile)
        for t in [tile, *self.neighbors(tile)]:
            if t in self.borders and self.done.issuperset(self.neighbors(t)):
                del self.borders[t]

    def _pairs(self, one, other) -> np.ndarray:
        """Joins between two neighbouring tiles' segments, both ways (symmetric in the two tiles)."""
        (i1, n1, c1), (i2, n2, c2) = one, other
        _, k1, k2 = np.intersect1d(i1, i2, assume_unique=True, return_indices=True)
        into_2 = c2[k2]  # shared points in tile 2's core: tile 1's segments running on into it
        into_1 = c1[k1]
        return np.concatenate(
            [
                continuity_pairs(n1[k1][into_2], n2[k2][into_2], self.min_share),
                continuity_pairs(n2[k2][into_1], n1[k1][into_1], self.min_share),
            ]
        )

    def table(self) -> np.ndarray:
        """Node -> final instance id (0..K-1 by first point in file order), with a trailing -1 so that
        ``table[nodes]`` maps node -1 to -1."""
        first = np.concatenate([np.zeros(0, np.int64), *self.firsts])
        pairs = np.concatenate(self.edges)
        n = len(first)
        graph = sparse.coo_matrix((np.ones(len(pairs), bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        component = connected_components(graph, directed=False)[1]
        start = np.full(int(component.max(initial=-1)) + 1, np.iinfo(np.int64).max)
        np.minimum.at(start, component, first)
        rank = np.full(len(start), -1, np.int32)
        present = start < np.iinfo(np.int64).max  # components seen only in buffers own no point
        rank[np.argsort(start, kind="stable")[: int(present.sum())]] = np.arange(int(present.sum()))
        return np.append(rank[component], np.int32(-1))
