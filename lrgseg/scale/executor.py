"""Tiles as independent tasks: in this process, on a local process pool, or on a Dask cluster.

A task names the tile store (a folder) and the tile, and returns the tile's labels for its core
and its border band; it reads its points from the store itself, so only small arrays travel.  The
:class:`~lrgseg.pipeline.Segmenter` travels as its options and each worker process loads the network once (the
checkpoint cache of :func:`lrgseg.grow.models.load_model`).
"""

from __future__ import annotations

from collections.abc import Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from multiprocessing import get_context

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.core.voxel import pack_keys
from lrgseg.errors import LrgsegError
from lrgseg.grow.engine import seed_order
from lrgseg.pipeline import Segmenter
from lrgseg.scale.binning import TileStore
from lrgseg.scale.stitch import SEED, TileLabels

RIM_VOXELS = 3  #: read beyond the buffer for features: the widest normal block (reach 2) plus one
EDGE_VOXELS = 2  #: band points this close to the buffer's outer edge mark a region the buffer cut off


def label_tile(store: TileStore, tile: int, voxel_size: float, segmenter: Segmenter) -> TileLabels:
    """Segment one tile with its buffer: the core's and the border band's labels (tile-local, -1 none)
    and each label's seed, for :class:`~lrgseg.scale.stitch.Stitcher`."""
    # The margin makes the border band a safe superset whatever the floating-point rounding.  The
    # rim beyond the buffer gives the buffer's own points their whole neighbourhood for normals
    # and curvature; the rim itself is grown into but seeds no region (its curvature is truncated).
    records, border = store.extended(tile, margin=1e-6 * store.grid.size, rim=RIM_VOXELS * voxel_size)
    cloud = PointCloud(xyz=store.local_xyz(records), colors=store.colors(records), intensity=store.intensity(records))
    # the tile is voxelised on the whole cloud's origin, so every tile shares the untiled grid
    scan = segmenter.prepare(cloud, voxel_size=voxel_size, origin=np.zeros(3)).scan
    inside = store.grid.sees(tile, records["xyz"])  # not in the rim
    if len(scan) < 2:
        voxel_labels = np.full(len(scan), -1, np.int32)
    else:
        truth = records["truth"][scan.grid.kept] if "truth" in records.dtype.names else None
        seedable = inside[scan.grid.kept]
        voxel_labels = segmenter.segment_scan(scan, truth=truth, seedable=seedable).astype(np.int32)
    labels = scan.grid.expand(voxel_labels)
    core = store.grid.tile_of(records["xyz"]) == tile
    index = records["index"]
    band = border & inside
    return TileLabels(
        core_index=index[core],
        core_labels=labels[core],
        band_index=index[band],
        band_labels=labels[band],
        band_core=core[band],
        band_edge=~store.grid.sees(tile, records["xyz"][band], inset=EDGE_VOXELS * voxel_size),
        seeds=label_seeds(scan, voxel_labels, records["xyz"][scan.grid.kept, :2]),
    )


def label_seeds(scan, voxel_labels: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Each label's seed: its first voxel in the growing engine's :func:`~lrgseg.grow.engine.seed_order`,
    as :data:`~lrgseg.scale.stitch.SEED` records."""
    count = int(voxel_labels.max(initial=-1)) + 1
    seeds = np.zeros(count, SEED)
    if not count:
        return seeds
    order = seed_order(scan)
    labelled = order[voxel_labels[order] >= 0]
    first = labelled[np.unique(voxel_labels[labelled], return_index=True)[1]]
    seeds["curvature"] = scan.curvature[first]
    seeds["key"] = pack_keys(scan.grid.keys[first])
    seeds["xy"] = xy[first]
    return seeds


def _local(store, tiles, voxel_size, segmenter, workers) -> Iterator[tuple[int, TileLabels]]:
    if workers <= 1:
        for tile in tiles:
            yield tile, label_tile(store, tile, voxel_size, segmenter)
        return
    with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
        queue = iter(tiles)
        pending: dict = {}

        def submit() -> None:
            tile = next(queue, None)
            if tile is not None:
                pending[pool.submit(label_tile, store, tile, voxel_size, segmenter)] = tile

        for _ in range(2 * workers):  # at most twice as many queued as running
            submit()
        while pending:
            done, _ = wait(pending, return_when=FIRST_COMPLETED)
            for future in sorted(done, key=pending.get):
                tile = pending.pop(future)
                yield tile, future.result()
                submit()


def _dask(store, tiles, voxel_size, segmenter, scheduler: str, workers: int) -> Iterator[tuple[int, TileLabels]]:
    try:
        from dask.distributed import Client, LocalCluster, as_completed
    except ImportError:
        raise LrgsegError("--scheduler needs dask.distributed: pip install 'lrgseg[dask]'") from None
    if scheduler == "local":
        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None)
    else:
        cluster = None
    try:
        try:
            client = Client(cluster if cluster is not None else scheduler, timeout="30s")
        except (OSError, TimeoutError) as exc:
            raise LrgsegError(f"--scheduler {scheduler}: cannot connect ({exc})") from None
        with client:
            futures = {
                client.submit(label_tile, store, tile, voxel_size, segmenter, pure=False): tile for tile in tiles
            }
            for future in as_completed(list(futures)):
                result = future.result()
                future.release()  # the worker may drop the result now
                yield futures.pop(future), result
    finally:
        if cluster is not None:
            cluster.close()


def run_tiles(
    store: TileStore,
    tiles: list[int],
    voxel_size: float,
    segmenter: Segmenter,
    *,
    workers: int = 1,
    scheduler: str | None = None,
) -> Iterator[tuple[int, TileLabels]]:
    """Yield (tile, :func:`label_tile` result) for every tile, in the order they finish."""
    if scheduler is None:
        return _local(store, tiles, voxel_size, segmenter, workers)
    return _dask(store, tiles, voxel_size, segmenter, scheduler, workers)
