"""Scoring files: pairing ground truth with predictions, the evaluation driver, tables and reports.

The maths is :mod:`lrgseg.evaluation.scores`; this module reads files and writes what people read.
"""

from __future__ import annotations

import csv
import io
import json
import math
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from lrgseg.core.features import suggest_voxel_size
from lrgseg.errors import InputError
from lrgseg.evaluation.preview import render_preview
from lrgseg.evaluation.scores import METRICS, as_labels, evaluate_scan, mean_row
from lrgseg.io import point_files, read, recorded_field
from lrgseg.io.atomic import atomic_output

NO_GROUND_TRUTH = "no ground truth"


def scan_name(path: Path) -> str:
    """File name without the format suffix and without segment's ``.lrgseg`` tag."""
    return path.stem.removesuffix(".lrgseg")


def pair_files(gt_or_file: Path, pred: Path | None = None) -> list[tuple[Path, Path | None]]:
    """Resolve the ``evaluate GT_OR_FILE [PRED]`` arguments into (ground truth, prediction) pairs.

    A file alone holds both fields; a folder alone means all its cloud files.  A second file is the
    prediction of the first (same points, same order); a second folder holds predictions matched by
    name, ``NAME.EXT`` or segment's ``NAME.lrgseg.EXT``.
    """
    gt_or_file, pred = Path(gt_or_file), (None if pred is None else Path(pred))
    for path in (gt_or_file, pred):
        if path is not None and not path.exists():
            raise InputError(f"{path}: no such file or folder")
    gts = point_files(gt_or_file) if gt_or_file.is_dir() else [gt_or_file]
    if pred is None:
        return [(g, None) for g in gts]
    if not pred.is_dir():
        if len(gts) != 1:
            raise InputError(f"{pred}: a folder of ground truth needs a folder of predictions")
        return [(gts[0], pred)]
    by_name: dict[str, Path] = {}
    for p in point_files(pred):
        by_name.setdefault(scan_name(p), p)
    pairs = []
    for g in gts:
        if scan_name(g) not in by_name:
            raise InputError(f"{pred}: no prediction for {g.name}")
        pairs.append((g, by_name[scan_name(g)]))
    return pairs


def _field(cloud, name: str, path: Path) -> np.ndarray:
    return as_labels(cloud.require_field(name), f"{path}: field {name!r}", cloud.no_data.get(name))


def evaluate_files(
    pairs: Sequence[tuple[Path, Path | None]],
    *,
    gt_field: str = "instance",
    pred_field: str | None = None,
    voxel_size: float | None = None,
    previews: Sequence[Path] | None = None,
    replace: bool = True,
) -> list[dict[str, object]]:
    """Per-scan rows and the mean row (:func:`with_mean`) for (ground truth, prediction or None) file pairs.

    ``pred_field=None`` reads the field the prediction's lrgseg record names, else ``instance``
    (a segmented copy of a labelled scan also holds the ground truth's ``instance``); each row says
    which (``pred_field``). Ground truth and prediction from one field of one file are refused.

    ``voxel_size=None`` picks one per scan with the segmenter's own heuristic
    (:func:`lrgseg.core.features.suggest_voxel_size`), so a file scores on the voxels it was grown on.
    ``previews`` (one PNG path per pair) draws each prediction beside its ground truth; ``replace``
    says whether a preview may replace an existing file.
    """
    rows = []
    for gt_path, pred_path in pairs:
        cloud = read(gt_path)
        gt = _field(cloud, gt_field, gt_path)
        predicted = cloud if pred_path is None else read(pred_path)
        field = pred_field or recorded_field(predicted) or "instance"
        if pred_path is None and field == gt_field:
            raise InputError(
                f"{gt_path}: ground truth and prediction would both be field {gt_field!r}: give PRED, or name "
                "the fields with --gt-field / --pred-field"
            )
        pred = _field(predicted, field, pred_path or gt_path)
        if len(pred) != len(gt):
            raise InputError(f"{pred_path}: {len(pred)} points, but {gt_path} has {len(gt)}")
        xyz = cloud.local_xyz()
        size = voxel_size if voxel_size is not None else suggest_voxel_size(xyz[cloud.finite_mask()])
        rows.append({"scan": scan_name(gt_path), **evaluate_scan(xyz, gt, pred, size), "pred_field": field})
        if previews is not None:
            render_preview(
                cloud.xyz,
                pred,
                previews[len(rows) - 1],
                gt=gt,
                replace=replace,
                title=f"{gt_path.name}: NMI "
                f"{rows[-1]['nmi']:.3f}  mIoU {rows[-1]['miou']:.3f}  (prediction | ground truth)",
            )
    return with_mean(rows)


def with_mean(rows: list[dict[str, object]]) -> list[dict[str, object]]:
    """``rows`` and their mean row; a scan whose ground truth is empty (all -1) gets a note and a warning
    and stays out of the mean, which notes how many were left out."""
    if not rows:
        return rows
    scored = [row for row in rows if row.get("all_gt_instances") != 0]
    for row in rows:
        if row.get("all_gt_instances") == 0:
            row["note"] = NO_GROUND_TRUTH
            warnings.warn(
                f"{row['scan']}: no ground truth (every point is -1): not scored, left out of the mean", stacklevel=2
            )
    mean = mean_row(scored)
    if len(scored) < len(rows):
        mean["note"] = f"{len(rows) - len(scored)} scan(s) without ground truth left out"
    return rows + [mean]


# ---------------------------------------------------------------------------------------------
# Output


def _cell(value: object, column: str) -> str:
    if not isinstance(value, float):
        return str(value)
    if math.isnan(value):
        return "-"
    if column.endswith("mib"):
        return f"{value:.0f}"
    if column == "seconds" or abs(value) > 1:
        return f"{value:.2f}"
    return f"{value:.3f}".replace("0.", ".", 1)  # scores in [0, 1]: .924


def _header(column: str) -> str:
    """Two-line headers keep the columns narrow: ``all_nmi`` -> ``all`` over ``NMI``."""
    prefix, _, name = column.rpartition("_") if column.startswith("all_") else ("", "", column)
    pretty = {"seconds": "s/scan", "peak_mib": "peak\nMiB", "miou": "mIoU"}.get(name, name.upper())
    return f"{prefix}\n{pretty}" if prefix else (pretty if "\n" in pretty else f"\n{pretty}")


def table(
    rows: Sequence[Mapping[str, object]],
    title: str | None = None,
    *,
    label: str = "scan",
    columns: Sequence[str] | None = None,
):
    """A compact rich table: one row per scan (or method), the mean row set apart and bold.

    The default columns are the protocol's scores on voxel points, then the same on all points.
    """
    from rich import box
    from rich.table import Table

    if columns is None:
        columns = [*METRICS, *(f"all_{m}" for m in METRICS)]
    tab = Table(title=title, header_style="bold", box=box.SIMPLE_HEAD, collapse_padding=True, pad_edge=False)
    tab.add_column(f"\n{label}", no_wrap=True)
    for col in columns:
        tab.add_column(_header(col), justify="right", no_wrap=True)
    for row in rows:
        is_mean = row.get(label) == "mean"
        if is_mean:
            tab.add_section()
        tab.add_row(
            str(row.get(label, "")),
            *(_cell(row.get(c, ""), c) for c in columns),
            style="bold" if is_mean else None,
        )
    return tab


def print_table(tab, console=None) -> None:
    """Print a table whole: on a terminal at its width, elsewhere (pipes, logs) never squeezed."""
    from rich.console import Console

    console = console or Console()
    if not console.is_terminal:
        console = Console(file=console.file, width=max(console.width, 200))
    console.print(tab)


def write_json(rows: Sequence[Mapping[str, object]], path: Path, *, replace: bool = True) -> None:
    """Rows as a JSON list (NaN written as null, so that any JSON reader takes it), atomically."""
    clean = [{k: (None if isinstance(v, float) and math.isnan(v) else v) for k, v in r.items()} for r in rows]
    _write_text(json.dumps(clean, indent=2) + "\n", path, replace)


def write_csv(rows: Sequence[Mapping[str, object]], path: Path, *, replace: bool = True) -> None:
    """Rows as CSV with a header of every column that appears in any row, atomically."""
    fields: list[str] = []
    for row in rows:
        fields += [k for k in row if k not in fields]
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    writer.writerows(rows)
    _write_text(text.getvalue(), path, replace)


def _write_text(text: str, path: Path, replace: bool) -> None:
    with atomic_output(path, replace=replace) as stream:
        stream.write(text.encode("utf-8"))


__all__ = [
    "NO_GROUND_TRUTH",
    "evaluate_files",
    "pair_files",
    "print_table",
    "scan_name",
    "table",
    "with_mean",
    "write_csv",
    "write_json",
]
