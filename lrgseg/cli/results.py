"""``lrgseg preview``, ``split`` and ``stats``: seeing and using a labelled file without ground truth."""

from __future__ import annotations

import csv
import io as text_io
import json
import sys
import warnings
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from lrgseg import io as lio
from lrgseg.cli.common import QuietOption, app, check_inputs, check_point_outputs, guarded, plain_stem, stderr
from lrgseg.errors import InputError, LrgsegError, OutputError
from lrgseg.io.outputs import check_outputs, new_folders

FieldOption = Annotated[
    str | None,
    typer.Option(
        "--field",
        help="The instance field (-1 = no instance). Default: the one lrgseg segment wrote (its record says "
        "which), else instance.",
    ),
]


def _labels(cloud, field: str, path: Path) -> np.ndarray:
    if field not in cloud.fields:
        raise InputError(
            f"{path}: no field {field!r} (fields: {', '.join(cloud.fields)}); segment it first or "
            "name the field with --field"
        )
    return cloud.labels(field)


def _check_new_file(path: Path, force: bool, suffixes: tuple[str, ...], source: Path) -> None:
    """Refuse a report/image path of the wrong kind, or one the shared output check refuses
    (the input itself, an existing file without --force, a missing or read-only folder)."""
    if path.suffix.lower() not in suffixes:
        raise OutputError(f"{path}: give a {' or '.join(suffixes)} name")
    check_outputs([source], [path], force=force)


def _read_labelled(path: Path, field: str | None):
    """(cloud, labels, the field they came from): ``field``, else the field the file's lrgseg record
    names (a segmented copy of a labelled scan holds the ground truth too), else ``instance``."""
    check_inputs([path])
    cloud = lio.read(path)
    if field is None:
        field = lio.recorded_field(cloud) or "instance"
    return cloud, _labels(cloud, field, path), field


@app.command()
@guarded
def preview(
    file: Annotated[Path, typer.Argument(help="A labelled point file.")],
    field: FieldOption = None,
    output: Annotated[
        Path | None, typer.Option("--output", "-o", help="The PNG to write (default: NAME.png beside FILE).")
    ] = None,
    force: Annotated[bool, typer.Option("--force", "-f", help="Replace the PNG if it exists.")] = False,
    quiet: QuietOption = False,
) -> None:
    """Draw a labelled file: a top and an oblique view, one colour per instance (-1 grey), axes in the
    file's units and a scale bar."""
    from lrgseg.evaluation.preview import render_preview

    out = output if output is not None else file.with_name(f"{plain_stem(file)}.png")
    _check_new_file(out, force, (".png",), file)
    cloud, labels, field = _read_labelled(file, field)
    render_preview(cloud.xyz, labels, out, title=f"{file.name}: {field}", unit=lio.linear_unit(cloud), replace=force)
    if not quiet:
        stderr.print(f"lrgseg: {out}")


@app.command()
@guarded
def split(
    file: Annotated[Path, typer.Argument(help="A labelled point file.")],
    output: Annotated[Path, typer.Option("--output", "-o", help="Folder for the files (created if new).")],
    field: FieldOption = None,
    largest: Annotated[
        int | None, typer.Option("--largest", min=1, help="Only the N instances with the most points.")
    ] = None,
    force: Annotated[bool, typer.Option("--force", "-f", help="Replace files that exist.")] = False,
    quiet: QuietOption = False,
) -> None:
    """Write one file per instance (NAME_FIELD_ID.EXT, same format, every field and header kept), like
    CloudCompare's "split cloud by integer values" and PDAL's filters.groupby. Points labelled -1 are
    not written."""
    from lrgseg.instances import groups

    if output.exists() and not output.is_dir():
        raise OutputError(f"{output}: -o must be a folder")
    if not output.exists() and not output.parent.is_dir():
        raise OutputError(f"{output}: its parent folder {output.parent} does not exist")
    cloud, labels, field = _read_labelled(file, field)
    chosen = groups(labels, largest)
    if not chosen:
        raise LrgsegError(f"{file}: no point has an instance in field {field!r}")
    width = len(str(int(labels.max())))  # one instance, one name, whichever --largest picks
    suffix = file.suffix
    targets = [output / f"{plain_stem(file)}_{field}_{ident:0{width}d}{suffix}" for ident, _ in chosen]
    check_point_outputs([file], targets, force, None if output.exists() else output)
    others = [e.name for e in getattr(cloud.source, "elements", ()) if e.name != "vertex"]
    if cloud.format == "ply" and others:
        warnings.warn(f"{file}: the parts hold its points only, not its {', '.join(others)} elements", stacklevel=1)
    with new_folders(output):
        for (_, index), dst in zip(chosen, targets):
            keep = np.zeros(len(cloud), bool)
            keep[index] = True
            lio.write(lio.subset(cloud, keep, with_source=True), dst, replace=force)
    if not quiet:
        stderr.print(f"lrgseg: {len(targets)} files in {output}")


@app.command()
@guarded
def stats(
    file: Annotated[Path, typer.Argument(help="A labelled point file.")],
    field: FieldOption = None,
    output: Annotated[
        Path | None,
        typer.Option("--output", "-o", help="Write the table here: .csv or .json (default: CSV on standard output)."),
    ] = None,
    force: Annotated[bool, typer.Option("--force", "-f", help="Replace the table if it exists.")] = False,
    quiet: QuietOption = False,
) -> None:
    """A table with one row per instance: points, bounding box, centroid, height (z extent), main normal
    (of its best-fit plane) and majority class, in the file's units (like lidR's crown_metrics)."""
    from lrgseg.instances import COLUMNS, table

    if output is not None:
        _check_new_file(output, force, (".csv", ".json"), file)
    cloud, labels, field = _read_labelled(file, field)
    rows = table(cloud, labels)
    if output is not None and output.suffix.lower() == ".json":
        text = (
            json.dumps({"file": str(file), "field": field, "unit": lio.linear_unit(cloud), "instances": rows}, indent=2)
            + "\n"
        )
    else:
        buffer = text_io.StringIO()
        writer = csv.DictWriter(buffer, fieldnames=COLUMNS, lineterminator="\n")
        writer.writeheader()
        writer.writerows(rows)
        text = buffer.getvalue()
    if output is None:
        sys.stdout.write(text)
        return
    from lrgseg.io.atomic import atomic_output

    with atomic_output(output, replace=force) as stream:
        stream.write(text.encode())
    if not quiet:
        stderr.print(f"lrgseg: {output}: {len(rows)} instances")
