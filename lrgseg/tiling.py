"""Tiled segmentation with bounded memory, for outdoor merges of hundreds of millions of points.

Why: the untiled path holds the whole thinned cloud, its features and its adjacency at once, so
its memory grows with the cloud.  Here the cloud is cut into square XY tiles that are segmented
independently (in parallel with ``workers``) and stitched back together; the machinery is
:mod:`lrgseg.scale` (binning to disk, tasks, stitching), which also streams LAS/LAZ files that do
not fit in memory.

* **Tiles.** Square XY tiles of edge ``tile_size`` (file units) on a grid anchored at the finite
  points' minimum x and y; a point's *core* tile is the one containing it.  Each tile is segmented
  on its core plus a ``tile_buffer`` band around it (default 20 % of ``tile_size``; below half
  the tile so that only the 8 neighbouring tiles overlap).
* **Same machinery, same grid.** Each tile's points are thinned, featurised and labelled exactly
  as :meth:`lrgseg.pipeline.Segmenter.segment` does the whole cloud, on the whole cloud's voxel grid (its origin
  is kept); the voxel size is fixed once for all tiles (``None``: suggested from the most
  populated tile).
* **Stitch.** Every point takes its label from its core tile.  A segment that runs over its
  tile's border into a neighbour's core is joined to the neighbour's segment holding most of that
  run-on (see :mod:`lrgseg.scale.stitch`), both ways; the joins' connected components are the
  instances, numbered 0..K-1 by first point; non-finite points stay -1.
* **Differences from the untiled result**: unlabelled points filled from a tile's own segments, a
  tile whose points fall into fewer than two voxels (labelled -1), and growing from each tile's own
  seeds: greedy region growing takes seeds in curvature order over the whole scan, so a region
  larger than the buffer can come out in different pieces inside a tile too, not only at its
  border (see docs/scale.md); methods whose segments are connected components
  (smoothness, DBSCAN) come out the same.

Tiling is opt-in here (``tile_size`` None: the whole cloud at once); the command line chooses a
tile size itself for files too big for one pass (:func:`lrgseg.scale.tiled.auto_tile_size`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.pipeline import Segmenter
from lrgseg.scale.stitch import MIN_SHARE
from lrgseg.scale.tiled import segment_cloud


def segment_tiled(
    segmenter: Segmenter,
    cloud: PointCloud,
    *,
    truth_field: str | None = None,
    progress: bool = False,
    workers: int = 1,
    scheduler: str | None = None,
    min_share: float = MIN_SHARE,
    scratch: Path | None = None,
) -> np.ndarray:
    """Instance labels for every point of ``cloud``, segmented tile by tile (see the module docstring)
    with the segmenter's ``tile_size`` and ``tile_buffer``.

    ``workers`` processes label tiles (1: in this process), or ``scheduler`` (``"local"`` or a Dask
    scheduler address) runs them as Dask tasks; ``min_share`` is the stitching threshold; the tile
    store goes to a temporary folder in ``scratch`` (default: the system's, which a cluster's
    workers cannot reach).  Returns (N,) int32: -1 for non-finite points (and points no segment
    took), instances 0..K-1.
    """
    options = segmenter.options
    if not options.tiled:
        raise LrgsegError("segment_tiled needs a tile_size", param="tile_size")
    if workers < 1:
        raise LrgsegError(f"workers {workers}: must be at least 1", param="workers")
    return segment_cloud(
        segmenter,
        cloud,
        truth_field=truth_field,
        workers=workers,
        scheduler=scheduler,
        progress=progress,
        min_share=min_share,
        scratch=scratch,
    )


__all__ = ["segment_tiled"]
