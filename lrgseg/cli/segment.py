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
from lrgseg.io.outputs import check_outputs
from lrgseg.pipeline import VOXEL_LOG, Segmenter, SegmentOptions
from lrgseg.provenance import record, sidecar_for
from lrgseg.tiling import SUGGEST_TILING_POINTS


@app.command()
@guarded
@with_segment_options()
def segment(
    inputs: Annotated[list[Path], typer.Argument(
        help="Point files to segment (processed in one run, network loaded once).")],
    output: Annotated[Path | None, typer.Option(
        "--output", "-o",
        help="Output file (one input) or folder (outputs keep the input names). Default: NAME.lrgseg.EXT beside "
             "each input.")] = None,
    field: Annotated[str, typer.Option(
        "--field", help="Name of the label field (e.g. ClusterID for PDAL).")] = "instance",
    force: Annotated[bool, typer.Option(
        "--force", "-f", help="Replace existing outputs, and replace an input field named like --field.")] = False,
    preview: Annotated[Path | None, typer.Option(
        "--preview", help="Also draw each result (top and oblique view, axes in file units, a scale bar): a "
                          ".png file for one input, a folder (NAME.png each) for several.")] = None,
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
    still run. Exit status: 0 done, 2 bad usage or input, 1 unexpected error.
    """
    lio.check_field_name(field)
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

    def one(k: int, src: Path) -> None:
        dst = outputs[k]
        start = time.perf_counter()
        cloud = lio.read(src, columns=columns)
        lio.check_writable(cloud, dst, field, replace_field=force)
        unit = lio.linear_unit(cloud)
        if not quiet:
            stderr.print(f"lrgseg: [{k + 1}/{len(inputs)}] {src}: {len(cloud):,} points")
            if not options.tiled and len(cloud) > SUGGEST_TILING_POINTS:
                stderr.print("lrgseg: hint: for clouds this large, --tile-size (in file units, about 150 voxels) "
                             "bounds the memory")
        with _VoxelReport(unit, quiet) as chosen:
            labels = segmenter.segment(cloud, progress=not quiet)
        made = record(options, voxel_size=chosen.voxel_size, unit=unit, field=field)
        lio.write(cloud, dst, labels=labels, field=field, replace_field=force, replace=force, provenance=made)
        if previews is not None:
            from lrgseg.evaluation.preview import render_preview

            render_preview(cloud.xyz, labels, previews[k], title=dst.name, unit=unit, replace=force)
        if not quiet:
            count = len(set(labels[labels >= 0].tolist())) if len(labels) else 0
            stderr.print(f"lrgseg: [{k + 1}/{len(inputs)}] {dst}: {count} instances, "
                         f"{int((labels < 0).sum()):,} unlabelled points, {time.perf_counter() - start:.1f} s")

    for_each(inputs, one)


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
            how = "chosen from the point spacing" if getattr(record, "chosen", False) else "as given"
            unit = f" ({self.unit})" if self.unit and self.unit not in ("metre", "foot") else ""
            stderr.print(f"lrgseg: voxel size {length(self.voxel_size, self.unit)}{unit}, {how}")

    def __enter__(self) -> _VoxelReport:
        VOXEL_LOG.addHandler(self)
        VOXEL_LOG.setLevel(logging.INFO)
        return self

    def __exit__(self, *_: object) -> None:
        VOXEL_LOG.removeHandler(self)
