"""``lrgseg segment``: label every point of each input with an instance id and write a copy with that field."""

from __future__ import annotations

import logging
import time
from pathlib import Path
from typing import Annotated

import typer

from lrgseg import io as lio
from lrgseg.cli.common import (
    ColumnsOption,
    QuietOption,
    app,
    check_inputs,
    check_point_outputs,
    for_each,
    guarded,
    plain_stem,
    plan_outputs,
    plan_previews,
    stderr,
    with_segment_options,
)
from lrgseg.errors import LrgsegError
from lrgseg.io.outputs import check_outputs
from lrgseg.pipeline import VOXEL_LOG, Segmenter, SegmentOptions
from lrgseg.provenance import record, sidecar_for
from lrgseg.scale import tiled as scale
from lrgseg.scale.binning import finite_bounds


@app.command()
@guarded
@with_segment_options()
def segment(
    inputs: Annotated[
        list[Path], typer.Argument(help="Point files to segment (processed in one run, network loaded once).")
    ],
    output: Annotated[
        Path | None,
        typer.Option(
            "--output",
            "-o",
            help="Output file (one input) or folder (outputs keep the input names). Default: NAME.lrgseg.EXT beside "
            "each input.",
        ),
    ] = None,
    field: Annotated[
        str, typer.Option("--field", help="Name of the label field (e.g. ClusterID for PDAL).")
    ] = "instance",
    force: Annotated[
        bool,
        typer.Option("--force", "-f", help="Replace existing outputs, and replace an input field named like --field."),
    ] = False,
    preview: Annotated[
        Path | None,
        typer.Option(
            "--preview",
            help="Also draw each result (top and oblique view, axes in file units, a scale bar): a "
            ".png file for one input, a folder (NAME.png each) for several.",
        ),
    ] = None,
    workers: Annotated[
        int | None, typer.Option("--workers", min=1, help="Processes segmenting tiles at once (default: every core).")
    ] = None,
    scheduler: Annotated[
        str | None,
        typer.Option(
            "--scheduler",
            help="Run the tiles as Dask tasks: 'local' (a LocalCluster of --workers processes) or a "
            "scheduler address, e.g. tcp://HOST:8786 (the folder of the output must be on storage "
            "every worker can read).",
        ),
    ] = None,
    catalog: Annotated[
        bool,
        typer.Option(
            "--catalog",
            help="Treat the LAS/LAZ inputs as adjacent tiles of one merge: buffers reach into "
            "neighbouring files and instance ids are unique across all of them.",
        ),
    ] = False,
    quiet: QuietOption = False,
    columns: ColumnsOption = None,
    *,
    options: SegmentOptions,
) -> None:
    """Label every point with an instance id (int32, -1 = none) and write a copy of each input with that field.

    Withheld points and noise (classes 7, 18) take no part and are labelled -1 (see --ignore-classes).
    The output records how it was made (version, network, search, seed, voxel size; see lrgseg info).
    Every input field is kept bit for bit. Inputs are never overwritten; existing outputs, and inputs that
    already have the label field, are refused without --force. A bad input prints one line and the others
    still run. Files too big for one pass are tiled (LAS/LAZ streamed in chunks) without --tile-size.
    Exit status: 0 done, 2 bad usage or input, 1 unexpected error.
    """
    lio.check_field_name(field)
    if scheduler is not None and scheduler != "local" and "://" not in scheduler:
        raise LrgsegError(f"--scheduler {scheduler!r}: use 'local' or a Dask scheduler address like tcp://HOST:8786")
    if catalog and any(lio.format_of(src) != "las" for src in inputs):
        raise LrgsegError("--catalog takes LAS/LAZ files only")
    workers = workers or scale.default_workers()
    auto = options.tile_size != 0
    if columns is not None:
        lio.parse_columns(columns)
    check_inputs(inputs)
    outputs, folder = plan_outputs(inputs, output)
    new_folder = folder if folder is not None and not folder.exists() else None
    check_point_outputs(inputs, outputs, force, new_folder)
    # the provenance sidecars are outputs too: the same check (a dangling link, a read-only folder, ...)
    check_outputs(inputs, [s for s in map(sidecar_for, outputs) if s is not None], force=force, new_folder=new_folder)
    previews, preview_folder = plan_previews(preview, [plain_stem(dst) for dst in outputs])
    if previews is not None:
        check_outputs(inputs, previews, force=force, new_folder=preview_folder)
    for made in (new_folder, preview_folder):
        if made is not None:
            made.mkdir()
    segmenter = Segmenter(options)

    def report(k: int, dst: Path, count: int, unlabelled: int, start: float) -> None:
        if not quiet:
            stderr.print(
                f"lrgseg: [{k + 1}/{len(inputs)}] {dst}: {count} instances, "
                f"{unlabelled:,} unlabelled points, {time.perf_counter() - start:.1f} s"
            )

    def streamed(indices: list[int], tiles: Segmenter, headers: list) -> None:
        start = time.perf_counter()
        unit = lio.las.linear_unit(headers[0])
        if not quiet:
            points = sum(int(h.point_count) for h in headers)
            stderr.print(
                f"lrgseg: {', '.join(str(inputs[k]) for k in indices)}: {points:,} points in tiles of "
                f"{_tiles(tiles.options, unit)}, {workers} worker(s)"
                f"{f', Dask {scheduler}' if scheduler else ''}"
            )
        with _VoxelReport(unit, quiet):
            summary = scale.segment_las(
                [inputs[k] for k in indices],
                [outputs[k] for k in indices],
                headers,
                tiles,
                field=field,
                workers=workers,
                scheduler=scheduler,
                progress=not quiet,
                provenance=lambda voxel: record(tiles.options, voxel_size=voxel, unit=unit, field=field),
                replace=force,
            )
        for k, (count, unlabelled) in zip(indices, summary):
            report(k, outputs[k], count, unlabelled, start)

    def announce(picked: Segmenter) -> Segmenter:
        if picked.profile is not None and not quiet:
            stderr.print(f"lrgseg: model auto: {picked.profile.reason}")
        return picked

    if catalog:
        headers = scale.las_headers(inputs, field, force)
        lo, hi = scale.header_extent(headers)
        picked = announce(segmenter.picked(scale.header_profile(headers)))
        tiles = scale.choose_tiling(
            picked, sum(int(h.point_count) for h in headers), lo, hi, workers, auto=auto, tiled=True
        )
        streamed(list(range(len(inputs))), tiles, headers)
        return

    def one(k: int, src: Path) -> None:
        dst = outputs[k]
        start = time.perf_counter()
        if lio.format_of(src) == "las" and previews is None:  # streamed when tiled: the header says how big
            header = scale.las_headers([src], field, force)[0]
            tiles = scale.choose_tiling(
                segmenter.picked(scale.header_profile([header])),
                int(header.point_count),
                header.mins,
                header.maxs,
                workers,
                auto=auto,
                tiled=scheduler is not None,
            )
            if tiles.options.tiled:
                return streamed([k], announce(tiles), [header])
        cloud = lio.read(src, columns=columns)
        lio.check_writable(cloud, dst, field, replace_field=force)
        unit = lio.linear_unit(cloud)
        picked = segmenter.for_cloud(cloud)
        tiles = scale.choose_tiling(
            picked, len(cloud), *finite_bounds(cloud.xyz), workers, auto=auto, tiled=scheduler is not None
        )
        if not quiet:
            how = (f", tiles of {_tiles(tiles.options, unit)}, {workers} worker(s)") if tiles.options.tiled else ""
            stderr.print(f"lrgseg: [{k + 1}/{len(inputs)}] {src}: {len(cloud):,} points{how}")
        announce(picked)
        with _VoxelReport(unit, quiet) as chosen:
            run = {"workers": workers, "scheduler": scheduler, "scratch": dst.parent} if tiles.options.tiled else {}
            labels = tiles.segment(cloud, progress=not quiet, **run)
        made = record(tiles.options, voxel_size=chosen.voxel_size, unit=unit, field=field)
        lio.write(cloud, dst, labels=labels, field=field, replace_field=force, replace=force, provenance=made)
        if previews is not None:
            from lrgseg.evaluation.preview import render_preview

            render_preview(cloud.xyz, labels, previews[k], title=dst.name, unit=unit, replace=force)
        report(k, dst, int(labels.max(initial=-1)) + 1, int((labels < 0).sum()), start)

    for_each(inputs, one)


def _tiles(options: SegmentOptions, unit: str | None) -> str:
    """``1200 ft (buffer 240 ft)``: the tiling in the file's unit."""
    from lrgseg.units import length

    return f"{length(options.tile_size, unit)} (buffer {length(options.tile_buffer, unit)})"


class _VoxelReport(logging.Handler):
    """Catches the voxel size the segmentation resolves (:data:`lrgseg.pipeline.VOXEL_LOG`) and prints
    it in the file's unit as soon as it is known."""

    def __init__(self, unit: str | None, quiet: bool) -> None:
        super().__init__(logging.INFO)
        self.unit, self.quiet, self.voxel_size = unit, quiet, None

    def emit(self, record: logging.LogRecord) -> None:
        from lrgseg.units import length

        self.voxel_size = getattr(record, "voxel_size", None)
        if not self.quiet and self.voxel_size is not None:
            how = getattr(record, "how", "as given")
            unit = f" ({self.unit})" if self.unit and self.unit not in ("metre", "foot") else ""
            stderr.print(f"lrgseg: voxel size {length(self.voxel_size, self.unit)}{unit}, {how}")

    def __enter__(self) -> _VoxelReport:
        VOXEL_LOG.addHandler(self)
        VOXEL_LOG.setLevel(logging.INFO)
        return self

    def __exit__(self, *_: object) -> None:
        VOXEL_LOG.removeHandler(self)
