"""``lrgseg evaluate`` (score labels against ground truth) and ``lrgseg bench`` (several methods side by side)."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Annotated

import typer

from lrgseg.cli.common import (
    ForceReportsOption,
    QuietOption,
    app,
    guarded,
    plan_previews,
    stderr,
    with_segment_options,
    write_reports,
)
from lrgseg.errors import LrgsegError
from lrgseg.evaluation import report
from lrgseg.grow import STRATEGIES
from lrgseg.io.outputs import check_outputs, new_folders
from lrgseg.pipeline import ALL_METHODS, LISTED_METHODS, SegmentOptions, check_length


@app.command()
@guarded
def evaluate(
    gt_or_file: Annotated[
        Path, typer.Argument(help="A labelled file holding both fields, a ground-truth file, or a folder of them.")
    ],
    pred: Annotated[
        Path | None,
        typer.Argument(
            help="Predictions: a file with the same points in the same order, or a folder whose files match the "
            "ground truth by name (NAME.EXT or segment's NAME.lrgseg.EXT)."
        ),
    ] = None,
    gt_field: Annotated[
        str, typer.Option("--gt-field", help="Ground-truth instance field (-1 = ignored).")
    ] = "instance",
    pred_field: Annotated[
        str | None,
        typer.Option(
            "--pred-field",
            help="Predicted instance field (-1 = no instance; default: the field the prediction's lrgseg record "
            "names, else instance).",
        ),
    ] = None,
    voxel_size: Annotated[
        float | None,
        typer.Option(
            "--voxel-size",
            help="Voxel size of the protocol's one-point-per-voxel scores (default: the one segment "
            "picks for the cloud).",
        ),
    ] = None,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Also write the rows (per scan, mean) as JSON.")
    ] = None,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="Also write the rows as CSV.")] = None,
    preview: Annotated[
        Path | None,
        typer.Option(
            "--preview",
            help="PNG of the prediction beside the ground truth; a folder (NAME.png each) for several scans.",
        ),
    ] = None,
    force: ForceReportsOption = False,
) -> None:
    """Score instance labels against ground truth with the paper's protocol.

    NMI (geometric), AMI (max), ARI, PRC, RCL and mIoU (greedy IoU > 0.5 matching, ground truth by
    descending size) and class-agnostic AP/AP50/AP25, on one point per voxel and (all_*) on every point;
    the mean row weights every scan equally.
    """
    check_length(voxel_size, "voxel_size")
    pairs = report.pair_files(gt_or_file, pred)
    previews, new_folder = plan_previews(preview, [report.scan_name(g) for g, _ in pairs])
    reports = [p for p in (json_out, csv_out, *(previews or [])) if p is not None]
    check_outputs([p for pair in pairs for p in pair if p is not None], reports, force=force, new_folder=new_folder)
    with new_folders(new_folder):
        rows = report.evaluate_files(
            pairs, gt_field=gt_field, pred_field=pred_field, voxel_size=voxel_size, previews=previews, replace=force
        )
    fields = ", ".join(dict.fromkeys(str(row["pred_field"]) for row in rows if "pred_field" in row))
    report.print_table(report.table(rows, f"{len(pairs)} scan(s): {gt_field} vs {fields}"))
    write_reports(rows, json_out, csv_out, force)


@app.command()
@guarded
@with_segment_options(skip=("method", "search"))
def bench(
    inputs: Annotated[list[Path], typer.Argument(help="Labelled scans: files and/or folders.")],
    methods: Annotated[
        str,
        typer.Option("--methods", help=f"Comma-separated: any of {', '.join(LISTED_METHODS)}."),
    ] = "lrgnet,smoothness",
    search: Annotated[
        str, typer.Option("--search", help=f"Comma-separated search strategies for lrgnet ({', '.join(STRATEGIES)}).")
    ] = "greedy",
    gt_field: Annotated[str, typer.Option("--gt-field", help="Ground-truth instance field.")] = "instance",
    score_voxel_size: Annotated[
        float | None,
        typer.Option(
            "--score-voxel-size",
            help="Score on one point per voxel of this size, e.g. a dataset's protocol voxel (default: --voxel-size).",
        ),
    ] = None,
    json_out: Annotated[
        Path | None, typer.Option("--json", help="Also write every row (per scan, per method) as JSON.")
    ] = None,
    csv_out: Annotated[Path | None, typer.Option("--csv", help="Also write every row as CSV.")] = None,
    quiet: QuietOption = False,
    force: ForceReportsOption = False,
    *,
    options: SegmentOptions,
) -> None:
    """Run several methods on the same labelled scans and print one table: every score, seconds per scan
    and peak memory (each method in its own worker process)."""
    from lrgseg.evaluation.benchmark import benchmark, print_table, scan_files, segmenters_for

    names = [m.strip() for m in methods.split(",") if m.strip()]
    searches = [s.strip() for s in search.split(",") if s.strip()]
    if not names or not searches:
        raise LrgsegError("give at least one method and one search strategy")
    if unknown := [m for m in names if m not in ALL_METHODS]:
        raise LrgsegError(f"--methods {unknown[0]!r}: unknown; choose from {', '.join(LISTED_METHODS)}")
    check_length(score_voxel_size, "score_voxel_size")
    shared = {k: v for k, v in dataclasses.asdict(options).items() if k not in ("method", "search")}
    segmenters = segmenters_for(names, searches, **shared)
    check_outputs(scan_files(inputs), [p for p in (json_out, csv_out) if p is not None], force=force)
    log = None if quiet else (lambda line: stderr.print(f"lrgseg: {line}"))
    rows = benchmark(inputs, segmenters, gt_field=gt_field, score_voxel_size=score_voxel_size, log=log)
    print_table(rows, f"{len({r['scan'] for r in rows if r['scan'] != 'mean'})} scan(s), {gt_field}")
    write_reports(rows, json_out, csv_out, force)
