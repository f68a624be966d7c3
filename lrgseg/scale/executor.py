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
from lrgseg.errors import LrgsegError
from lrgseg.pipeline import Segmenter
from lrgseg.scale.binning import TileStore


def label_tile(store: TileStore, tile: int, voxel_size: float, segmenter: Segmenter) -> tuple[np.ndarray, ...]:
    """Segment one tile with its buffer.  Returns the core's file indices and labels, and the border
    band's indices, labels and core flags (tile-local labels, -1 none)."""
    # The margin makes the border band a safe superset whatever the floating-point rounding.
    records, border = store.extended(tile, margin=1e-6 * store.grid.size)
    cloud = PointCloud(xyz=store.local_xyz(records), colors=store.colors(records), intensity=store.intensity(records))
    # the tile is voxelised on the whole cloud's origin, so every tile shares the untiled grid
    scan = segmenter.prepare(cloud, voxel_size=voxel_size, origin=np.zeros(3)).scan
    if len(scan) < 2:
        labels = np.full(len(records), -1, np.int32)
    else:
        truth = records["truth"][scan.grid.kept] if "truth" in records.dtype.names else None
        labels = scan.grid.expand(segmenter.segment_scan(scan, truth=truth)).astype(np.int32)
    core = store.grid.tile_of(records["xyz"]) == tile
    index = records["index"]
    return index[core], labels[core], index[border], labels[border], core[border]


def _local(store, tiles, voxel_size, segmenter, workers) -> Iterator[tuple[int, tuple]]:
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


def _dask(store, tiles, voxel_size, segmenter, scheduler: str, workers: int) -> Iterator[tuple[int, tuple]]:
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
) -> Iterator[tuple[int, tuple]]:
    """Yield (tile, :func:`label_tile` result) for every tile, in the order they finish."""
    if scheduler is None:
        return _local(store, tiles, voxel_size, segmenter, workers)
    return _dask(store, tiles, voxel_size, segmenter, scheduler, workers)
