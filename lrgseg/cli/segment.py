"""``lrgseg segment``: label every point of each input with an instance id and write a copy with that field."""

from __future__ import annotations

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
    plan_outputs,
    stderr,
    with_segment_options,
)
from lrgseg.pipeline import SegmentOptions, Segmenter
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
    quiet: QuietOption = False,
    columns: ColumnsOption = None,
    *,
    options: SegmentOptions,
) -> None:
    """Label every point with an instance id (int32, -1 = none) and write a copy of each input with that field.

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
    if new_folder is not None:
        new_folder.mkdir()
    segmenter = Segmenter(options)

    def one(k: int, src: Path) -> None:
        dst = outputs[k]
        start = time.perf_counter()
        cloud = lio.read(src, columns=columns)
        lio.check_writable(cloud, dst, field, replace_field=force)
        if not quiet:
            stderr.print(f"lrgseg: [{k + 1}/{len(inputs)}] {src}: {len(cloud):,} points")
            if not options.tiled and len(cloud) > SUGGEST_TILING_POINTS:
                stderr.print("lrgseg: hint: for clouds this large, --tile-size (in file units, about 150 voxels) "
                             "bounds the memory")
        labels = segmenter.segment(cloud, progress=not quiet)
        lio.write(cloud, dst, labels=labels, field=field, replace_field=force, replace=force)
        if not quiet:
            count = len(set(labels[labels >= 0].tolist())) if len(labels) else 0
            stderr.print(f"lrgseg: [{k + 1}/{len(inputs)}] {dst}: {count} instances, "
                         f"{int((labels < 0).sum()):,} unlabelled points, {time.perf_counter() - start:.1f} s")

    for_each(inputs, one)
