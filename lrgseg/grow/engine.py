"""The region-growing engine (paper Algorithm 1), shared by inference, search and training simulation.

Every step costs O(size of the region and its frontier), never O(points in the scan):

* the neighbourhood graph is built once per scan: the 26-voxel adjacency of
  :class:`lrgseg.core.features.Scan`, or with ``reach`` r > 1 every voxel within Chebyshev distance r.
  A reach of 2 bridges the one-voxel gaps that real sensors leave in a surface (occlusion shadows,
  Kinect depth-quantisation stripes, LiDAR scan lines; docs/design.md).  The reference bridges
  them with its box-shaped neighbour set, which also reaches far off the surface;
* a region is a sorted index array; its frontier (neighbours not in the region, not in a finished
  region, not rejected by this region) is maintained incrementally from the points added each step;
* the add decision is taken for **every** frontier point, not only the J sampled ones: the sampled
  sets only form the global feature (:meth:`lrgseg.grow.network.LRGNet.step_logits`).  The reference can
  add at most J points a step, so a large wall takes hundreds of steps; here a region grows by its
  whole frontier ring per step (steps ~ region radius in voxels);
* removal is decided for the points added in the last ``remove_window`` steps (older members have
  already survived that many removal decisions), which keeps a step O(frontier) even for the
  ground of a LiDAR tile.  A removed point is rejected for the rest of that region (no oscillation).

Termination (paper section III-D): the frontier is empty, a step adds nothing, or the region makes
no net progress (it removes at least as much as it adds) for two consecutive steps; plus a
``max_steps`` safety cap.  The paper's third test, "the union box stopped growing", stops convex
objects early: once a box's first faces span its extent, adding the remaining faces never enlarges
the box (measured with the oracle on synthetic boxes: each box split into two regions).  Rejection
of removed points already rules out the add/remove oscillation that test guards against.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from lrgseg.core.features import Scan
from lrgseg.core.voxel import adjacency, cube_offsets


def csr_neighbors(indptr: np.ndarray, indices: np.ndarray, rows: np.ndarray) -> np.ndarray:
    """All column indices of the given CSR rows, concatenated (vectorised, duplicates kept)."""
    starts, ends = indptr[rows], indptr[rows + 1]
    lengths = ends - starts
    total = int(lengths.sum())
    if total == 0:
        return np.zeros(0, dtype=indices.dtype)
    offsets = np.repeat(starts - np.cumsum(lengths) + lengths, lengths)
    return indices[offsets + np.arange(total)]


@dataclass
class Region:
    """One growing region and the book-keeping its termination tests need."""

    members: np.ndarray  #: sorted point indices
    frontier: np.ndarray  #: sorted point indices adjacent to members and still available
    rejected: np.ndarray  #: sorted indices removed from this region (never re-added by it)
    seed: int = -1  #: the point the region grew from
    recent: list = field(default_factory=list)  #: indices added in each of the last steps
    stuck: int = 0
    steps: int = 0
    loglik: float = 0.0
    stop: str = ""  #: why growing stopped ("" while it goes on)

    @property
    def done(self) -> bool:
        return bool(self.stop)


class GrowContext:
    """Per-scan state shared by all regions: adjacency and finished points."""

    def __init__(
        self,
        scan: Scan,
        *,
        reach: int = 1,
        remove_window: int = 2,
        max_steps: int = 2000,
        seedable: np.ndarray | None = None,
    ):
        self.scan = scan
        #: points a region may start from (None: all); a tile's outer rim, whose curvature its
        #: truncated neighbourhood falsifies, is grown into but never seeded (lrgseg.scale)
        self.seedable = seedable
        graph = scan.neighbors if reach == 1 else adjacency(scan.grid.keys, cube_offsets(reach))
        self.indptr = graph.indptr.astype(np.int64)
        self.indices = graph.indices.astype(np.int64)
        self.visited = np.zeros(len(scan), dtype=bool)
        self._slot = np.zeros(len(scan), dtype=np.int64)  # scratch for dropping repeated candidates
        self.remove_window = remove_window
        self.max_steps = max_steps

    def _available(self, candidates: np.ndarray, region: Region) -> np.ndarray:
        cand = candidates[~self.visited[candidates]]
        # each candidate once, sorted: a point's last position wins its slot, and only those positions
        # are sorted (a ring's neighbour list repeats each point many times over, np.unique sorts all)
        positions = np.arange(len(cand))
        self._slot[cand] = positions
        cand = np.sort(cand[self._slot[cand] == positions])
        if len(region.members):
            cand = cand[~_contains(region.members, cand)]
        if len(region.rejected):
            cand = cand[~_contains(region.rejected, cand)]
        return cand

    def start(self, seed: int) -> Region:
        members = np.array([seed], dtype=np.int64)
        region = Region(
            members=members,
            frontier=np.zeros(0, np.int64),
            rejected=np.zeros(0, np.int64),
            seed=int(seed),
            recent=[members],
        )
        region.frontier = self._available(csr_neighbors(self.indptr, self.indices, members), region)
        if len(region.frontier) == 0:
            region.stop = "noneighbor"
        return region

    def removal_candidates(self, region: Region) -> np.ndarray:
        """Members whose removal is decided this step: those added in the last ``remove_window`` steps."""
        return np.concatenate(region.recent) if region.recent else region.members[:0]

    def apply(self, region: Region, add: np.ndarray, remove: np.ndarray, loglik: float = 0.0) -> Region:
        """A new region after adding frontier points ``add`` (sorted, as a masked frontier is) and
        removing members ``remove``.  Sorted arrays are merged by insertion: a step moves O(region)
        memory but sorts only what it adds, never the whole region."""
        remove = np.unique(remove)
        members = region.members
        if len(remove) >= len(members):  # never remove every point (the seed region must survive)
            remove = remove[:0]
        recent = ([add] + region.recent)[: self.remove_window]
        rejected = region.rejected
        if len(remove):
            members = members[~_contains(remove, members)]
            rejected = _merge(rejected, remove)
            recent = [r[~_contains(remove, r)] for r in recent]
        members = _merge(members, add)
        new = Region(
            members=members,
            frontier=region.frontier,
            rejected=rejected,
            seed=region.seed,
            recent=recent,
            stuck=region.stuck,
            steps=region.steps + 1,
            loglik=region.loglik + loglik,
        )
        if len(add) == 0:
            new.stop = "noexpand"
            return new
        # Frontier: old frontier minus what was added, plus the available neighbours of the added points.
        keep = region.frontier[~_contains(add, region.frontier)]
        fresh = self._available(csr_neighbors(self.indptr, self.indices, add), new)
        new.frontier = _merge(keep, fresh[~_contains(keep, fresh)])
        new.stuck = 0 if len(members) > len(region.members) else region.stuck + 1
        if new.stuck >= 2:
            new.stop = "stuck"
        elif len(new.frontier) == 0:
            new.stop = "noneighbor"
        elif new.steps >= self.max_steps:
            new.stop = "maxsteps"
        return new

    def finish(self, region: Region) -> None:
        """Mark a final region's points as taken, whatever its size (as the paper does)."""
        self.visited[region.members] = True

    def seeds(self) -> np.ndarray:
        """The points regions may start from, in :func:`seed_order`."""
        order = seed_order(self.scan)
        return order if self.seedable is None else order[self.seedable[order]]


def seed_order(scan: Scan) -> np.ndarray:
    """Every point in the order regions start from it: ascending curvature (flat areas first), ties
    by index (voxel-key order, so the same in a tile as in the whole scan)."""
    return np.lexsort((np.arange(len(scan)), scan.curvature))


def _merge(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The sorted union of two sorted arrays with no value in common."""
    return np.insert(a, np.searchsorted(a, b), b) if len(b) else a


def _contains(sorted_array: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Vectorised membership test of ``values`` in a sorted unique array."""
    if len(sorted_array) == 0:
        return np.zeros(len(values), dtype=bool)
    pos = np.searchsorted(sorted_array, values)
    pos[pos == len(sorted_array)] = 0
    return sorted_array[pos] == values


def sample_positions(n: int, size: int, rng: np.random.Generator) -> np.ndarray:
    """``size`` positions in a pool of ``n``: without replacement when the pool is large enough,
    otherwise every position once (first) and the rest drawn with replacement (max-pooling is blind
    to the duplicates, so only the first ``min(n, size)`` are distinct)."""
    if n >= size:
        return rng.choice(n, size, replace=False)
    return np.concatenate([np.arange(n), rng.integers(0, n, size - n)])


def sample_indices(pool: np.ndarray, size: int, rng: np.random.Generator) -> np.ndarray:
    """``size`` indices from ``pool``, drawn as :func:`sample_positions` draws them."""
    return pool[sample_positions(len(pool), size, rng)]


def centre(features: np.ndarray, members: np.ndarray) -> np.ndarray:
    """The region's per-column median, subtracted from every set that the network sees.

    Exactly what ``np.median(features[members], axis=0)`` gives (the middle value, or the two middle
    ones' sum halved in the features' precision) for finite features, for a fraction of its cost on
    large regions (the ground of a LiDAR tile): one contiguous row per column, partitioned at one
    rank (numpy partitions at two ranks several times slower), the lower middle value being the
    largest of the lower half."""
    values = np.ascontiguousarray(features[members].T)
    half = values.shape[1] // 2
    values.partition(half, axis=1)
    if values.shape[1] % 2:
        return values[:, half]
    return (values[:, :half].max(axis=1) + values[:, half]) / values.dtype.type(2)
