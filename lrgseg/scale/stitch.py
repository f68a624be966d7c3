"""Stitching tiles into one labelling that reproduces the untiled run's.

Greedy growing takes seeds in one global order (ascending curvature) and each region takes what
earlier regions left (lrgseg.grow).  With per-region random streams (lrgseg.grow.search) a region
depends only on the regions grown before it nearby, so away from its border a tile grows exactly the
untiled scan's regions.  Near a border it misses the regions seeded in the neighbour beyond its
buffer, and those are the ones the stitch restores, from the neighbour that saw them:

* **Who owns a shared point.**  Every point starts with its own (core) tile's label.  A neighbour's
  label takes it over when that label's seed comes earlier in the global order and lies where the
  core tile cannot see it (beyond its buffer): in the untiled run that region was grown first and
  took the point.
* **Which segments are one.**  A segment of tile A that runs over A's border into B's core is
  joined to the B segment holding more than ``min_share`` of that run-on when both grew from the same
  seed, or when A's seed comes first and either B could see it (B grew that seed's region too) or
  A's segment reaches the outer edge of A's buffer there (the buffer cut it off, and in the untiled
  run it would have grown on over B's segment).  A later-seeded segment that runs into an earlier
  one stopped there in the untiled run: no join.

The classical baselines grow each region as far as a fixed rule allows, whatever came before, so for
them (``ordered=False``) every continuity run-on is a join and each point keeps its core tile's label.

The joins are the edges of a graph over (tile, segment) nodes whose connected components are the
instances.  Everything depends on the tiles' results only, never on the order in which tiles finish:
ownership goes to the earliest seed, whichever pair is compared first, and the final ids are numbered
by each instance's first point in file order.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

MIN_SHARE = 0.5  #: a segment is joined to the neighbour's segment holding more than this share of its run-on
#: a label's seed: its curvature and voxel key (the global growing order) and absolute x, y
SEED = np.dtype([("curvature", np.float64), ("key", np.int64), ("xy", np.float64, (2,))])
_NONE = np.iinfo(np.int64).max


@dataclass
class TileLabels:
    """One tile's result: small arrays, in file-index order."""

    core_index: np.ndarray  #: file indices of the tile's own points, ascending
    core_labels: np.ndarray  #: their tile-local labels (-1 none)
    band_index: np.ndarray  #: file indices of the border band (core and buffer points near the border)
    band_labels: np.ndarray
    band_core: np.ndarray  #: whether each band point is in this tile's core
    band_edge: np.ndarray  #: whether each band point lies at the outer edge of this tile's buffer
    seeds: np.ndarray  #: (labels,) :data:`SEED` of each tile-local label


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


class _Table:
    """A per-node array that grows as tiles arrive."""

    def __init__(self, dtype, fill):
        self.data, self.size, self.fill = np.full(1024, fill, dtype), 0, fill

    def extend(self, values: np.ndarray) -> None:
        need = self.size + len(values)
        if need > len(self.data):
            grown = np.full(max(need, 2 * len(self.data)), self.fill, self.data.dtype)
            grown[: self.size] = self.data[: self.size]
            self.data = grown
        self.data[self.size : need] = values
        self.size = need

    @property
    def view(self) -> np.ndarray:
        return self.data[: self.size]


class Stitcher:
    """Collects :class:`TileLabels` in any order and keeps only what unfinished neighbours still need.

    Each core point gets a node id (tile-local label + the tile's node offset) in ``nodes``, an int32
    array (memory-mapped for large inputs) in file order; a neighbour's node may take a point over.
    """

    def __init__(self, nodes: np.ndarray, grid, neighbors, min_share: float = MIN_SHARE, *, ordered: bool = True):
        self.nodes = nodes
        self.ordered = ordered  #: the tiles grew in the global seed order (the network): see the module
        self.grid = grid  # lrgseg.scale.binning.TileGrid
        self.neighbors = neighbors  # tile -> the non-empty tiles around it
        self.min_share = min_share
        self.seeds = _Table(SEED, np.zeros((), SEED))
        self.first = _Table(np.int64, _NONE)  #: each node's first point (file index)
        self.points = _Table(np.int64, 0)  #: each node's point count
        self.stale: set[int] = set()  #: nodes that lost their first point to a neighbour
        self.edges: list[np.ndarray] = [np.zeros((0, 2), np.int64)]
        self.borders: dict[int, tuple[np.ndarray, ...]] = {}
        self.done: set[int] = set()

    def add(self, tile: int, result: TileLabels) -> None:
        offset, size = self.seeds.size, len(result.seeds)  # one seed for every label the tile gives
        self.seeds.extend(result.seeds)
        labels = result.core_labels
        self.nodes[result.core_index] = np.where(labels >= 0, labels + offset, -1)
        first = np.full(size, _NONE)
        ids, at = np.unique(labels, return_index=True)  # core_index is ascending
        first[ids[ids >= 0]] = result.core_index[at[ids >= 0]]
        self.first.extend(first)
        self.points.extend(np.bincount(labels[labels >= 0], minlength=size))
        band = (
            tile,
            result.band_index,
            np.where(result.band_labels >= 0, result.band_labels + offset, -1),
            result.band_core,
            result.band_edge,
        )
        for nb in self.neighbors(tile):
            if nb in self.borders:
                self._stitch(band, self.borders[nb])
                self._stitch(self.borders[nb], band)
        self.borders[tile] = band
        self.done.add(tile)
        for t in [tile, *self.neighbors(tile)]:
            if t in self.borders and self.done.issuperset(self.neighbors(t)):
                del self.borders[t]

    def _earlier(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """Whether node a's seed comes strictly before node b's in the growing order."""
        seeds = self.seeds.view
        ca, cb = seeds["curvature"][a], seeds["curvature"][b]
        return (ca < cb) | ((ca == cb) & (seeds["key"][a] < seeds["key"][b]))

    def _stitch(self, runner, owner) -> None:
        """The runner tile's segments where they run into the owner tile's core: joins and takeovers."""
        _, index_r, nodes_r, _, edge_r = runner
        owner_tile, index_o, nodes_o, core_o, _ = owner
        shared, kr, ko = np.intersect1d(index_r, index_o, assume_unique=True, return_indices=True)
        into = core_o[ko]
        points, a, b = shared[into], nodes_r[kr][into], nodes_o[ko][into]
        pairs = continuity_pairs(a, b, self.min_share)
        if not self.ordered:
            self.edges.append(pairs)
            return
        seeds = self.seeds.view
        x, y = pairs[:, 0], pairs[:, 1]
        same = seeds["key"][x] == seeds["key"][y]
        cut_off = np.isin(x, a[edge_r[kr][into] & (a >= 0)])
        seen = self.grid.sees(owner_tile, seeds["xy"][x])
        self.edges.append(pairs[same | (self._earlier(x, y) & (seen | cut_off))])
        current = self.nodes[points].astype(np.int64)
        takes = (a >= 0) & (current >= 0)
        takes[takes] = ~self.grid.sees(owner_tile, seeds["xy"][a[takes]]) & self._earlier(a[takes], current[takes])
        if takes.any():
            self._move(points[takes], current[takes], a[takes])

    def _move(self, points: np.ndarray, old: np.ndarray, new: np.ndarray) -> None:
        """Points ``points`` (ascending) pass from nodes ``old`` to nodes ``new``."""
        self.nodes[points] = new
        np.subtract.at(self.points.data, old, 1)
        np.add.at(self.points.data, new, 1)
        np.minimum.at(self.first.data, new, points)
        self.stale.update(np.unique(old[self.first.data[old] == points]).tolist())

    def table(self) -> np.ndarray:
        """Node -> final instance id (0..K-1 by first point in file order), with a trailing -1 so that
        ``table[nodes]`` maps node -1 to -1."""
        n = self.seeds.size
        first, present = self.first.view.copy(), self.points.view > 0
        if self.stale:
            self._refresh_first(first)
        pairs = np.concatenate(self.edges)
        graph = sparse.coo_matrix((np.ones(len(pairs), bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        component = connected_components(graph, directed=False)[1]
        start = np.full(int(component.max(initial=-1)) + 1, _NONE)
        np.minimum.at(start, component[present], first[present])  # nodes seen only in buffers own no point
        owned = start < _NONE
        rank = np.full(len(start), -1, np.int32)
        rank[np.argsort(start, kind="stable")[: int(owned.sum())]] = np.arange(int(owned.sum()))
        return np.append(rank[component], np.int32(-1))

    def _refresh_first(self, first: np.ndarray, chunk: int = 1 << 22) -> None:
        """The first points of nodes that lost theirs, by one pass over ``nodes``."""
        stale = np.zeros(len(first), bool)
        stale[list(self.stale)] = True
        first[stale] = _NONE
        for lo in range(0, len(self.nodes), chunk):
            part = np.asarray(self.nodes[lo : lo + chunk])
            hit = np.flatnonzero((part >= 0) & stale[np.maximum(part, 0)])
            if len(hit):
                ids, at = np.unique(part[hit], return_index=True)
                first[ids] = np.minimum(first[ids], lo + hit[at])
