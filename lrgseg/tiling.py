"""Tiled segmentation with bounded memory, for outdoor merges of hundreds of millions of points.

Why: the untiled path holds the whole thinned cloud, its features and its adjacency at once (and
reads every raw point into per-voxel statistics), so its memory grows with the cloud; a 700 M point
AHN tile does not fit.  Here the cloud is cut into square XY tiles that are segmented one at a
time, and the instances are stitched back together.

Design
------
* **Tiles.** Square XY tiles of edge ``tile_size`` (file units) on a grid anchored at the finite
  points' minimum x and y; a point's *core* tile is the one containing it.  Each tile is segmented
  on its core plus a ``tile_buffer`` band around it (default 10 % of ``tile_size``; it must be
  below half the tile so that only the 8 neighbouring tiles overlap).  The buffer should exceed
  the largest object you want kept whole, measured from a border: an object that reaches less
  than ``tile_buffer`` past a core border is seen whole by both tiles.  Larger objects (terrain,
  long walls) are still stitched when both tiles cut them the same way in the shared band, which
  is the common case for connected surfaces.
* **Same machinery, same grid.** Each tile's points (with colour and intensity) become a
  sub-cloud that is thinned, featurised (:meth:`lrgseg.pipeline.Segmenter.prepare`) and labelled by
  :meth:`lrgseg.pipeline.Segmenter.segment_scan`, exactly as the untiled path does for the
  whole cloud.  The sub-cloud keeps the whole cloud's origin, so every tile is voxelised on the
  untiled grid (its own floored minimum would shift the voxels); the voxel size is fixed once for
  all tiles (``None``: suggested from the most populated tile).
* **Merge.** Every point takes its label from its core tile.  For each pair of neighbouring
  tiles, the contingency of (label in A, label in B) over the points both tiles segmented (the
  shared band, ``2 * tile_buffer`` wide) gives each pair's IoU; pairs with IoU > ``min_iou``
  (0.5) are the same instance.  IoU > 0.5 is a matching (an instance has at most one such
  partner per neighbour), so one tile's over-merged segment cannot glue several of the other's
  together.  The instance graph's connected components
  (``scipy.sparse.csgraph.connected_components``) are the global instances, compacted to 0..K-1;
  non-finite points stay -1.
* **Memory.** Besides the cloud as read, the whole-cloud arrays are a tile id and a sort order
  (int32 each), the instance node and the final label of every point (int32 each): 16 bytes a
  point, and bounds and tile ids are computed a few million points at a time.  One tile's points
  are copied at a time (``workers`` tiles with a process pool, at most twice as many queued); a
  tile keeps the labels of its border band only until all its neighbours are done.
* **Differences from the untiled result** come only from near tile borders: a region or a
  DBSCAN cluster whose connection runs outside the buffer, unlabelled points filled from a tile's
  own segments, a tile whose points fall into fewer than two voxels (labelled -1), and methods
  whose segments depend on the seed order (region growing from each tile's own seeds can cut a
  surface into different fragments in two tiles, which IoU then cannot match).


Tiling is opt-in (``tile_size`` None: the whole cloud at once): a good tile size depends on the
units and the objects, which lrgseg cannot guess; the CLI hints at ``--tile-size`` above
:data:`SUGGEST_TILING_POINTS` points.  Reading a file larger than memory in chunks is not done
here: the cloud is in memory as read.
"""

from __future__ import annotations

import functools
from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context
import numpy as np
from scipy import sparse
from scipy.sparse.csgraph import connected_components

from lrgseg.cloud import PointCloud
from lrgseg.core.voxel import pack_keys, voxel_keys
from lrgseg.errors import InputError, LrgsegError
from lrgseg.pipeline import Segmenter, finite_points, progress_bar
MIN_TILE_VOXELS = 10  #: a tile must be at least this many voxels wide
MIN_IOU = 0.5  #: instances of neighbouring tiles are one when their IoU in the shared band exceeds this
#: the CLI suggests ``--tile-size`` for clouds with more points than this (untiled, at about
#: 200-400 bytes a point, that is a few GB)
SUGGEST_TILING_POINTS = 10_000_000


def _label_tile(
    xyz: np.ndarray,
    colors: np.ndarray | None,
    intensity: np.ndarray | None,
    truth: np.ndarray | None,
    voxel_size: float,
    segmenter: Segmenter,
) -> np.ndarray:
    """Labels (tile-local ids, -1 none) of one tile's points; runs in a worker process too.

    ``xyz`` is relative to the whole cloud's origin, and the tile is voxelised on that origin, so
    every tile shares the untiled cloud's grid."""
    tile = PointCloud(xyz=xyz, colors=colors, intensity=intensity)
    scan = segmenter.prepare(tile, voxel_size=voxel_size, origin=np.zeros(3)).scan
    if len(scan) < 2:
        return np.full(len(xyz), -1, np.int32)
    kept_truth = None if truth is None else truth[scan.grid.kept]
    voxel_labels = segmenter.segment_scan(scan, truth=kept_truth)
    return scan.grid.expand(voxel_labels).astype(np.int32)


def overlap_pairs(a: np.ndarray, b: np.ndarray, min_iou: float = MIN_IOU) -> np.ndarray:
    """(k, 2) pairs of labels (``a`` from one tile, ``b`` from the other, on the same points) whose
    IoU over these points exceeds ``min_iou``; -1 is never paired."""
    ua, ia = np.unique(a, return_inverse=True)
    ub, ib = np.unique(b, return_inverse=True)
    both = (a >= 0) & (b >= 0)
    codes, inter = np.unique(ia[both].astype(np.int64) * len(ub) + ib[both], return_counts=True)
    pa, pb = np.divmod(codes, len(ub))
    iou = inter / (np.bincount(ia)[pa] + np.bincount(ib)[pb] - inter)
    keep = iou > min_iou
    return np.stack([ua[pa[keep]], ub[pb[keep]]], axis=1)


def _finite_bounds(xyz: np.ndarray, finite: np.ndarray, chunk: int = 1 << 22) -> np.ndarray:
    """(2, 3) minimum and maximum of the finite points, a chunk at a time (no whole-cloud copy)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for start in range(0, len(xyz), chunk):
        part = xyz[start : start + chunk][finite[start : start + chunk]]
        if len(part):
            lo, hi = np.minimum(lo, part.min(axis=0)), np.maximum(hi, part.max(axis=0))
    return np.stack([lo, hi])


class _Grid:
    """The tile grid over a cloud: each point's core tile, and the points sorted by tile.

    Coordinates are read from the cloud's own array (minus its origin) a chunk or a tile at a
    time; what is kept for the whole cloud is a tile id and the sort order (int32 each, for fewer
    than 2**31 points or tiles).
    """

    def __init__(
        self,
        xyz: np.ndarray,
        origin: np.ndarray,
        finite: np.ndarray,
        bounds: np.ndarray,
        tile_size: float,
        buffer: float,
        margin: float,
        chunk: int = 1 << 22,
    ):
        self.xyz, self.origin = xyz, origin
        self.size, self.buffer, self.margin = tile_size, buffer, margin
        self.lo = bounds[0, :2] - origin[:2]
        nx, self.ny = (np.floor((bounds[1, :2] - bounds[0, :2]) / tile_size).astype(np.int64) + 1).tolist()
        self.tile_of = np.empty(len(xyz), np.int32 if nx * self.ny < 2**31 - 1 else np.int64)
        for start in range(0, len(xyz), chunk):
            part = slice(start, start + chunk)
            with np.errstate(invalid="ignore"):
                cell = np.floor((xyz[part, :2] - origin[:2] - self.lo) / tile_size)
            ix = np.clip(np.nan_to_num(cell[:, 0]), 0, nx - 1).astype(np.int64)
            iy = np.clip(np.nan_to_num(cell[:, 1]), 0, self.ny - 1).astype(np.int64)
            self.tile_of[part] = np.where(finite[part], ix * self.ny + iy, -1)
        index_type = np.int32 if len(xyz) < 2**31 else np.int64
        self.order = np.argsort(self.tile_of, kind="stable").astype(index_type)  # within a tile: file order
        sorted_ids = self.tile_of[self.order]
        starts = np.flatnonzero(np.r_[True, sorted_ids[1:] != sorted_ids[:-1]])
        ends = np.r_[starts[1:], len(sorted_ids)]
        self.spans = {int(t): (int(s), int(e)) for t, s, e in zip(sorted_ids[starts], starts, ends) if t >= 0}

    def local(self, idx: np.ndarray) -> np.ndarray:
        """Coordinates of points ``idx`` relative to the cloud's origin (a copy)."""
        return self.xyz[idx] - self.origin

    def neighbours(self, tile: int) -> list[int]:
        """The non-empty tiles among the 8 around ``tile``."""
        ix, iy = divmod(tile, self.ny)
        out = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                jx, jy = ix + dx, iy + dy
                if (dx or dy) and jx >= 0 and 0 <= jy < self.ny and jx * self.ny + jy in self.spans:
                    out.append(jx * self.ny + jy)
        return out

    def core(self, tile: int) -> np.ndarray:
        start, end = self.spans[tile]
        return self.order[start:end]

    def _inside(self, idx: np.ndarray, lo: np.ndarray, hi: np.ndarray, strict: bool) -> np.ndarray:
        x = self.xyz[idx, 0] - self.origin[0]
        y = self.xyz[idx, 1] - self.origin[1]
        if strict:
            return (x > lo[0]) & (x < hi[0]) & (y > lo[1]) & (y < hi[1])
        return (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1])

    def extended(self, tile: int) -> tuple[np.ndarray, np.ndarray]:
        """The tile's core and buffer points (sorted indices) and which of them lie near its
        border, where a neighbour's extended tile may reach (a superset, by ``margin``)."""
        ix, iy = divmod(tile, self.ny)
        lo = self.lo + np.array([ix, iy]) * self.size
        hi = lo + self.size
        parts = [self.core(tile)]
        for nb in self.neighbours(tile):
            idx = self.core(nb)
            parts.append(idx[self._inside(idx, lo - self.buffer, hi + self.buffer, strict=False)])
        ext = np.sort(np.concatenate(parts))
        inner = self.buffer + self.margin
        return ext, ~self._inside(ext, lo + inner, hi - inner, strict=True)


def _run_tiles(tiles: list[int], job, workers: int) -> Iterator[tuple[int, tuple, np.ndarray]]:
    """Yield (tile, what ``job`` kept of it, labels) for every tile, in process or in a pool with
    at most ``2 * workers`` tiles queued."""
    if workers <= 1:
        for tile in tiles:
            keep, args = job(tile)
            yield tile, keep, _label_tile(*args)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        queue = iter(tiles)
        pending: dict = {}

        def submit() -> None:
            tile = next(queue, None)
            if tile is not None:
                keep, args = job(tile)
                pending[pool.submit(_label_tile, *args)] = (tile, keep)

        for _ in range(2 * workers):
            submit()
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in done:
                tile, keep = pending.pop(future)
                yield tile, keep, future.result()
                submit()


def segment_tiled(
    segmenter: Segmenter,
    cloud: PointCloud,
    *,
    truth_field: str | None = None,
    progress: bool = False,
    workers: int = 1,
    min_iou: float = MIN_IOU,
) -> np.ndarray:
    """Instance labels for every point of ``cloud``, segmented tile by tile (see the module docstring)
    with the segmenter's ``tile_size`` and ``tile_buffer``.

    ``workers`` processes label tiles (1: in this process); ``min_iou`` is the stitching threshold.
    Returns (N,) int32: -1 for non-finite points (and points no segment took), instances 0..K-1.
    """
    options = segmenter.options
    if not options.tiled:
        raise LrgsegError("segment_tiled needs a tile_size", param="tile_size")
    tile_size, buffer = options.tile_size, options.tile_buffer
    if workers < 1:
        raise LrgsegError(f"workers {workers}: must be at least 1", param="workers")
    name, finite = finite_points(cloud)
    truth = None if truth_field is None else cloud.require_field(truth_field)
    bounds = _finite_bounds(cloud.xyz, finite)
    origin = np.floor(bounds[0])  # = cloud.origin, without its copy of every finite point
    # The margin makes the border band a safe superset whatever the floating-point rounding.
    grid = _Grid(cloud.xyz, origin, finite, bounds, tile_size, buffer, margin=1e-6 * tile_size)
    del finite
    voxel_size = segmenter.voxel_size_for(name, functools.partial(_densest_tile_xyz, grid))
    if tile_size < MIN_TILE_VOXELS * voxel_size:
        raise LrgsegError(
            f"tile size {tile_size:g} is under {MIN_TILE_VOXELS} voxels of {voxel_size:g}; "
            "use a larger tile size",
            param="tile_size",
        )
    try:  # the whole cloud's key range, checked once instead of failing on some tile
        pack_keys(voxel_keys(bounds - origin, voxel_size))
    except ValueError as exc:
        raise InputError(f"{name}: {exc}") from None

    nodes, first, pairs = _label_tiles(grid, cloud, truth, voxel_size, segmenter, workers, progress, min_iou)
    del grid  # the tile ids and sort order are no longer needed
    return _merge(nodes, first, pairs)


def _densest_tile_xyz(grid: _Grid) -> np.ndarray:
    """Local coordinates of the core of the tile with the most points (to suggest a voxel size)."""
    densest = max(grid.spans.items(), key=lambda span: span[1][1] - span[1][0])[0]
    return grid.local(grid.core(densest))


def _label_tiles(
    grid: _Grid,
    cloud: PointCloud,
    truth: np.ndarray | None,
    voxel_size: float,
    segmenter: Segmenter,
    workers: int,
    progress: bool,
    min_iou: float,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Segment every tile; returns each point's instance node (from its core tile), each node's
    first point (int64 max for nodes only seen in a buffer) and the (k, 2) node pairs to unite."""

    def job(tile: int) -> tuple[tuple, tuple]:
        ext, border = grid.extended(tile)
        args = (
            grid.local(ext),
            None if cloud.colors is None else cloud.colors[ext],
            None if cloud.intensity is None else cloud.intensity[ext],
            None if truth is None else truth[ext],
            voxel_size,
            segmenter,
        )
        return (ext, border), args

    nodes = np.full(len(grid.tile_of), -1, np.int32)
    firsts: list[np.ndarray] = []
    edges = [np.zeros((0, 2), np.int64)]
    borders: dict[int, tuple[np.ndarray, np.ndarray]] = {}  # tile -> (border point indices, their nodes)
    done: set[int] = set()
    n_nodes = 0
    tiles = sorted(grid.spans)
    with progress_bar(len(tiles), f"{len(tiles)} tiles", enabled=progress) as report:
        for k, (tile, (ext, border), labels) in enumerate(_run_tiles(tiles, job, workers)):
            count = int(labels.max()) + 1 if len(labels) else 0
            node = np.where(labels >= 0, labels + n_nodes, -1).astype(np.int32)
            core = grid.tile_of[ext] == tile
            core_idx, core_node = ext[core], node[core]
            nodes[core_idx] = core_node
            first = np.full(count, np.iinfo(np.int64).max)
            ids, at = np.unique(core_node, return_index=True)  # core_idx is ascending
            first[ids[ids >= 0] - n_nodes] = core_idx[at[ids >= 0]]
            firsts.append(first)
            n_nodes += count
            for nb in grid.neighbours(tile):
                if nb in borders:
                    nb_idx, nb_node = borders[nb]
                    _, ia, ib = np.intersect1d(nb_idx, ext, assume_unique=True, return_indices=True)
                    edges.append(overlap_pairs(nb_node[ia], node[ib], min_iou))
            borders[tile] = (ext[border], node[border])
            done.add(tile)
            for t in [tile, *grid.neighbours(tile)]:
                if t in borders and done.issuperset(grid.neighbours(t)):
                    del borders[t]
            if report is not None:
                report(k + 1)
    return nodes, np.concatenate([np.zeros(0, np.int64), *firsts]), np.concatenate(edges)


def _merge(nodes: np.ndarray, first: np.ndarray, pairs: np.ndarray) -> np.ndarray:
    """Final labels: connected components of the node graph, numbered 0..K-1 by first point (as
    :func:`lrgseg.grow.postprocess.renumber_by_first_point` numbers points), computed per node rather than per point."""
    n = len(first)
    graph = sparse.coo_matrix((np.ones(len(pairs), bool), (pairs[:, 0], pairs[:, 1])), shape=(n, n))
    component = connected_components(graph, directed=False)[1]
    start = np.full(int(component.max(initial=-1)) + 1, np.iinfo(np.int64).max)
    np.minimum.at(start, component, first)
    rank = np.empty(len(start), np.int32)
    rank[np.argsort(start, kind="stable")] = np.arange(len(start))
    table = np.append(rank[component], np.int32(-1))  # nodes of -1 read the trailing -1
    return table[nodes]


__all__ = [
    "MIN_IOU",
    "SUGGEST_TILING_POINTS",
    "overlap_pairs",
    "segment_tiled",
]
