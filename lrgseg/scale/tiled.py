"""Tiled segmentation end to end: bin, label tiles (in parallel), stitch, number.

Two front ends share it: :func:`segment_cloud` for a cloud already in memory (``lrgseg.segment``
with ``tile_size``) and :func:`segment_las` for LAS/LAZ files streamed from disk in chunks and
written back the same way (``lrgseg segment`` on big files), so neither the points nor the output
are ever whole in memory.  What stays whole is 4 bytes a point of stitching state (memory-mapped
for files) and, while a tile runs, that tile with its buffer.
"""

from __future__ import annotations

import math
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import contextmanager
from pathlib import Path

import laspy
import numpy as np

from lrgseg.baselines import METHODS
from lrgseg.classes import SILENT_CLASSES, nothing_to_grow, selection, warn_no_ground
from lrgseg.cloud import PointCloud
from lrgseg.core.voxel import pack_keys, voxel_keys
from lrgseg.errors import InputError, LrgsegError
from lrgseg.ground import GroundModel, fits_raster, warn_too_sparse
from lrgseg.io import las
from lrgseg.io.atomic import atomic_output
from lrgseg.io.las import write_exact
from lrgseg.pipeline import Segmenter, finite_points, log_ground
from lrgseg.profiles import ScanProfile, scan_profile
from lrgseg.scale.binning import Chunk, NoPoints, TileGrid, TileStore, bin_chunks, cloud_chunks, finite_bounds
from lrgseg.scale.executor import run_tiles
from lrgseg.scale.stitch import MIN_SHARE, Stitcher
from lrgseg.units import warn_degrees

MIN_TILE_VOXELS = 10  #: a tile must be at least this many voxels wide
CHUNK_POINTS = 1 << 20  #: points read, binned and written at a time
#: untiled peak memory a point (the bundled network at 10^6 points: 1.2 GB; smoothness 1.6 GB at 1.3 10^6)
ONE_PASS_BYTES_PER_POINT = 1600
TILE_POINTS = 250_000  #: core points per automatic tile (with its 20 % buffer about 1.96 times more)


def default_workers() -> int:
    """Every core this process may use."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def memory_budget() -> int:
    """Bytes a segmentation may take: a quarter of the machine's memory (it is shared)."""
    try:
        return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE") // 4
    except (ValueError, OSError, AttributeError):
        return 4 << 30


def auto_tile_size(points: int, area: float, workers: int, budget: int | None = None) -> float | None:
    """A tile edge (file units) for ``points`` over ``area`` (square file units), or None for one pass.

    One pass whenever it fits the memory budget: greedy growing is not local, so tiles change the
    network's labels inside tiles too, and a user's default must not depend on the core count.
    Otherwise tiles of about :data:`TILE_POINTS` points (fewer when ``workers`` such tiles would not
    fit the budget), their edge from the mean density, rounded to two significant figures."""
    budget = memory_budget() if budget is None else budget
    if fits_beside(points, 1, budget) or area <= 0:
        return None
    per_tile = min(TILE_POINTS, budget // (workers * ONE_PASS_BYTES_PER_POINT * 2))
    edge = math.sqrt(area * per_tile / points)
    return float(f"{edge:.2g}")


def fits_beside(points: int, workers: int, budget: int | None = None) -> bool:
    """Whether ``workers`` clouds of ``points`` points each fit the memory budget in one pass at once
    (the batch of small files that ``lrgseg segment`` segments side by side)."""
    return points * ONE_PASS_BYTES_PER_POINT * workers <= (memory_budget() if budget is None else budget)


def check_grid(name: str, store: TileStore, voxel_size: float) -> None:
    """Refuse tiles too small for the voxel size and voxel keys out of range, before any tile runs."""
    if store.grid.size < MIN_TILE_VOXELS * voxel_size:
        raise LrgsegError(
            f"tile size {store.grid.size:g} is under {MIN_TILE_VOXELS} voxels of {voxel_size:g}; use a larger tile size"
        )
    try:
        pack_keys(voxel_keys(store.bounds - store.origin, voxel_size))
    except ValueError as exc:
        raise InputError(f"{name}: {exc}") from None


@contextmanager
def _progress(enabled: bool, store: TileStore):
    """A bar over tiles with points/s and ETA on stderr; yields the per-tile callback."""
    from rich.console import Console

    console = Console(stderr=True)
    if not enabled or not console.is_terminal:  # a log file would get an empty line of it
        yield lambda tile: None
        return
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeRemainingColumn

    bar = Progress(
        TextColumn("{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TextColumn("{task.fields[rate]}"),
        TimeRemainingColumn(),
        transient=True,
        console=console,
    )
    task = bar.add_task("tiles", total=len(store.tiles), rate="")
    start, points = time.perf_counter(), 0

    def advance(tile: int) -> None:
        nonlocal points
        points += store.count(tile)
        rate = points / max(time.perf_counter() - start, 1e-9)
        bar.update(task, advance=1, rate=f"{rate:,.0f} points/s")

    bar.start()
    try:
        yield advance
    finally:
        bar.stop()


def label_store(
    store: TileStore,
    nodes: np.ndarray,
    voxel_size: float,
    segmenter: Segmenter,
    *,
    workers: int,
    scheduler: str | None,
    progress: bool,
    min_share: float,
) -> np.ndarray:
    """Segment every tile into ``nodes`` (a per-point array, -1 filled); returns the node -> id table."""

    def neighbors(tile: int) -> list[int]:
        return [nb for nb in store.grid.around(tile) if nb in store.spans]

    ordered = segmenter.options.method not in METHODS  # the network's growing, not a classical rule's
    stitcher = Stitcher(nodes, store.grid, neighbors, min_share, ordered=ordered)
    with _progress(progress, store) as advance:
        for tile, result in run_tiles(store, store.tiles, voxel_size, segmenter, workers=workers, scheduler=scheduler):
            stitcher.add(tile, result)
            advance(tile)
    return stitcher.table()


def _voxel_size(name: str, store: TileStore, segmenter: Segmenter) -> float:
    voxel_size = segmenter.voxel_size_for(name, lambda: store.local_xyz(store.core(store.densest())))
    check_grid(name, store, voxel_size)
    return voxel_size


def _grid(segmenter: Segmenter, lo: np.ndarray, hi: np.ndarray) -> TileGrid:
    return TileGrid.over(lo, hi, segmenter.options.tile_size, segmenter.options.tile_buffer)


def segment_cloud(
    segmenter: Segmenter,
    cloud: PointCloud,
    *,
    truth_field: str | None = None,
    workers: int = 1,
    scheduler: str | None = None,
    progress: bool = False,
    min_share: float = MIN_SHARE,
    scratch: Path | None = None,
) -> np.ndarray:
    """Labels (N,) int32 of a cloud in memory, in the segmenter's tiles: -1 for non-finite points.  The
    tile store goes to a temporary folder in ``scratch`` (default: the system's; a Dask cluster's
    workers must reach it)."""
    name, _ = finite_points(cloud)
    truth = None if truth_field is None else cloud.require_field(truth_field)
    lo, hi = finite_bounds(cloud.xyz)
    with tempfile.TemporaryDirectory(prefix=".lrgseg-tiles-", dir=scratch and Path(scratch).resolve()) as folder:
        store = bin_chunks(cloud_chunks(cloud, truth), _grid(segmenter, lo, hi), folder)
        voxel = _voxel_size(name, store, segmenter)
        nodes = np.full(len(cloud), -1, np.int32)
        table = label_store(
            store, nodes, voxel, segmenter, workers=workers, scheduler=scheduler, progress=progress, min_share=min_share
        )
    return table[nodes]


# --- LAS/LAZ streamed from disk -------------------------------------------------------------------


def _taking_part(
    points, segmenter: Segmenter, ground_model: GroundModel | None = None
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(points that take part, ground points given one instance) of a chunk, as
    :func:`lrgseg.classes.selection` decides them for a whole cloud, or with the ground that
    ``ground_model`` finds where the merge has no classification (as ``Segmenter.segment`` estimates it)."""
    names = set(points.point_format.dimension_names)
    fields = {n: np.asarray(points[n]) for n in ("classification", "withheld") if n in names}
    options = segmenter.options
    keep, ground = selection(
        PointCloud(np.zeros((len(points), 3)), fields=fields), options.ignored_classes, options.ground_instance
    )
    if ground_model is not None:
        ground = ground_model.is_ground(_xyz(points))
        if keep is not None:
            ground &= keep
        keep = ~ground if keep is None else keep & ~ground
    return keep, ground


def _xyz(points) -> np.ndarray:
    return np.stack([np.asarray(points.x), np.asarray(points.y), np.asarray(points.z)], axis=1)


def las_chunks(
    paths: Sequence[Path],
    segmenter: Segmenter,
    ground: list[int] | None = None,
    ground_model: GroundModel | None = None,
) -> Iterator[Chunk]:
    """The points of ``paths`` one after another as chunks, raw colour and intensity as stored; points
    of ignored classes (and withheld ones, and the ground given one instance) get NaN coordinates, so
    that no tile takes them.  ``ground``: a list that gains each chunk's count of such ground points."""
    start = 0
    for path in paths:
        with laspy.open(path, laz_backend=las.LAZ_BACKEND) as reader:
            colour = {"red", "green", "blue"} <= set(reader.header.point_format.dimension_names)
            expected, first = reader.header.point_count, start
            try:
                for points in reader.chunk_iterator(CHUNK_POINTS):
                    xyz = _xyz(points)
                    keep, on_ground = _taking_part(points, segmenter, ground_model)
                    if keep is not None:
                        xyz[~keep] = np.nan
                    if ground is not None and on_ground is not None and on_ground.any():
                        ground.append(int(on_ground.sum()))
                    rgb = np.stack([points.red, points.green, points.blue], axis=1) if colour else None
                    yield Chunk(start, xyz, rgb, np.asarray(points.intensity))
                    start += len(xyz)
            except LrgsegError:
                raise
            except Exception as exc:  # laspy and lazrs raise many types for corrupt data
                raise InputError(f"{path}: cannot read as LAS (corrupt or truncated?): {exc}") from None
        if start - first != expected:
            raise InputError(
                f"{path}: LAS file is truncated: its header says {expected:,} points, it holds {start - first:,}"
            )


def fit_ground(paths: Sequence[Path], headers: Sequence[laspy.LasHeader], segmenter: Segmenter) -> GroundModel | None:
    """The ground model of a merge whose classification says nothing of its ground (classes 0, 1 and
    noise only), where a one-pass run would estimate its ground (:meth:`lrgseg.pipeline.Segmenter.segment`),
    from a first read of its points; None elsewhere (it stops at the first chunk with another class)."""
    lo, hi = header_extent(headers)
    unit = las.linear_unit(headers[0])
    if not segmenter.estimates_ground(lo, hi, unit):
        return None
    model = None
    for path in paths:
        for points in _raw_chunks(path):
            if not np.isin(np.asarray(points.classification), SILENT_CLASSES).all():
                return None
            if model is None:  # only now: a classified merge never pays for the raster
                if not fits_raster(lo, hi, unit, sum(int(h.point_count) for h in headers)):
                    warn_too_sparse(str(paths[0]))
                    return None
                model = GroundModel(lo, hi, unit)
            keep = _taking_part(points, segmenter)[0]
            xyz = _xyz(points)
            model.add(xyz if keep is None else xyz[keep])
    return None if model is None else model.fit()


def _raw_chunks(path: Path) -> Iterator:
    with laspy.open(path, laz_backend=las.LAZ_BACKEND) as reader:
        yield from reader.chunk_iterator(CHUNK_POINTS)


def header_profile(headers: Sequence[laspy.LasHeader]) -> ScanProfile:
    """The ``model="auto"`` profile of one file or a catalog from the headers alone (extent and unit)."""
    return scan_profile(*header_extent(headers), unit=las.linear_unit(headers[0]))


def header_extent(headers: Sequence[laspy.LasHeader]) -> tuple[np.ndarray, np.ndarray]:
    """The union of the headers' bounds."""
    return (np.min([h.mins for h in headers], axis=0), np.max([h.maxs for h in headers], axis=0))


def segment_las(
    inputs: Sequence[Path],
    outputs: Sequence[Path],
    headers: Sequence[laspy.LasHeader],
    segmenter: Segmenter,
    *,
    field: str,
    workers: int,
    scheduler: str | None,
    progress: bool,
    provenance: Callable[[float], dict] | None = None,
    min_share: float = MIN_SHARE,
    replace: bool = True,
) -> list[tuple[int, int]]:
    """Segment LAS/LAZ ``inputs`` as one merge in the segmenter's tiles and write each to its output
    with the label field (and ``provenance(voxel size)``).

    Instance ids are unique over all inputs (the ground given one instance is the last id).  The
    tile store and the stitching state live in a hidden folder beside the first output (the place a
    Dask cluster's workers must reach: shared storage), removed at the end.  Returns (instances,
    unlabelled points) of each output.  ``replace=False`` refuses an output that appeared meanwhile
    (:func:`lrgseg.io.atomic.atomic_output`)."""
    warn_degrees(str(inputs[0]), las.linear_unit(headers[0]))
    counts = [int(h.point_count) for h in headers]
    lo, hi = header_extent(headers)
    scratch = Path(
        tempfile.mkdtemp(prefix=f".{outputs[0].name}.", suffix=".lrgseg-tiles", dir=outputs[0].parent.resolve())
    )
    try:
        ground_counts: list[int] = []
        ground_model = fit_ground(inputs, headers, segmenter)
        nodes = np.lib.format.open_memmap(scratch / "nodes.npy", "w+", np.int32, (sum(counts),))
        nodes[:] = -1
        try:
            chunks = las_chunks(inputs, segmenter, ground_counts, ground_model)
            store = bin_chunks(chunks, _grid(segmenter, lo, hi), scratch, raw=True)
        except NoPoints:
            if not ground_counts:
                raise nothing_to_grow(str(inputs[0])) from None
            voxel, table = segmenter.options.voxel_size, np.full(1, -1, np.int32)  # ground alone: nothing to grow
        else:
            voxel = _voxel_size(str(inputs[0]), store, segmenter)
            table = label_store(
                store,
                nodes,
                voxel,
                segmenter,
                workers=workers,
                scheduler=scheduler,
                progress=progress,
                min_share=min_share,
            )
        if ground_counts:
            log_ground(str(inputs[0]), sum(ground_counts), ground_model is not None)
        elif segmenter.options.ground_instance:
            warn_no_ground(str(inputs[0]))
        ground_id = int(table.max(initial=-1)) + 1
        label_range = np.array([0, ground_id if ground_counts else ground_id - 1])
        summary = []
        start = 0
        for src, dst, header, count in zip(inputs, outputs, headers, counts):
            seen = np.zeros(ground_id + 2, np.int64)  # points per id + 1 (slot 0: unlabelled)

            def labelled(src=src, at=start, seen=seen):
                for points in _raw_chunks(src):
                    labels = table[nodes[at : at + len(points)]]
                    ground = _taking_part(points, segmenter, ground_model)[1]
                    if ground is not None:
                        labels[ground] = ground_id
                    seen += np.bincount(labels + 1, minlength=len(seen))
                    at += len(points)
                    yield points.array, labels

            with atomic_output(dst, replace=replace) as stream:
                write_exact(
                    stream,
                    header,
                    src,
                    labelled(),
                    label_range,
                    field,
                    dst.suffix.lower() == ".laz",
                    None if provenance is None else provenance(voxel),
                )
            summary.append((int((seen[1:] > 0).sum()), int(seen[0])))
            start += count
        return summary
    finally:
        shutil.rmtree(scratch, ignore_errors=True)


def choose_tiling(
    segmenter: Segmenter,
    points: int,
    lo: np.ndarray,
    hi: np.ndarray,
    workers: int,
    *,
    auto: bool = True,
    tiled: bool = False,
) -> Segmenter:
    """The segmenter to run with: the given one when it has a tile size or ``auto`` is off, else with
    :func:`auto_tile_size`'s tiles; when that is one pass but ``tiled`` (a catalog, a Dask scheduler)
    one tile spanning everything (no border to stitch)."""
    if segmenter.options.tiled or not (auto or tiled):
        return segmenter
    extent = np.asarray(hi[:2], float) - np.asarray(lo[:2], float)
    size = auto_tile_size(points, float(np.prod(extent)), workers) if auto else None
    if size is None and tiled:
        size = float(max(extent.max(), 1.0)) * 1.01
    return segmenter if size is None else segmenter.replace(tile_size=size, tile_buffer=None)


def las_headers(paths: Sequence[Path], field: str, replace_field: bool) -> list[laspy.LasHeader]:
    """The headers of LAS/LAZ inputs, refusing a label field the inputs already have (unless
    ``replace_field``) before any point is read."""
    from lrgseg.io import check_label_field, las_header

    headers = []
    for path in paths:
        header, fields = las_header(path)
        check_label_field(
            PointCloud(np.zeros((0, 3)), fields=fields, format="las", path=path), field, replace_field=replace_field
        )
        headers.append(header)
    return headers
