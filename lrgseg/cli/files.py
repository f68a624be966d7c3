"""``lrgseg info`` and ``lrgseg convert``: what a file holds, and the same points in another format."""

from __future__ import annotations

import json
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
    stderr,
)
from lrgseg.io.outputs import check_outputs
from lrgseg.provenance import sidecar_for


def _human_info(info: dict) -> str:
    lines = [f"{info['path']}: {info['format'].upper()}, {info['points']:,} points"]
    las = info.get("las")
    if las:
        lines[0] += (
            f", LAS {las['version']} point format {las['point_format']}"
            f"{' COPC' if las['copc'] else ''}{' (compressed)' if las['compressed'] else ''}"
        )
    ply = info.get("ply")
    if ply:
        lines[0] += f", {ply['encoding']}"
    if info["bounds"]:
        lo, hi = info["bounds"]["min"], info["bounds"]["max"]
        lines.append("  bounds     " + "  ".join(f"{a} {lo[k]:.10g} .. {hi[k]:.10g}" for k, a in enumerate("xyz")))
    if info["non_finite_points"]:
        lines.append(f"  non-finite {info['non_finite_points']:,} points with NaN/Inf coordinates")
    lines.append(f"  crs        {info['crs'] or '(none)'}")
    lines.append(f"  unit       {info.get('unit') or '(not stated; lengths are in the file units)'}")
    if info["color"] is None:  # described from the header
        lines.append("  colour     (not scanned: --full reads the points)")
    else:
        lines.append(
            f"  colour     {'yes' if info['color'] else 'no'}    intensity {'yes' if info['intensity'] else 'no'}"
        )
    lines.append("  fields     " + ", ".join(f"{name} {dtype}" for name, dtype in info["fields"].items()))
    if las:
        lines.append(f"  scales     {las['scales']}  offsets {las['offsets']}")
        lines.append(f"  vlrs       {', '.join(las['vlrs']) or '(none)'}")
        if las["evlrs"]:
            lines.append(f"  evlrs      {', '.join(las['evlrs'])}")
    made = info.get("provenance")
    if made:
        lines.append(
            "  made by    "
            + ", ".join(
                f"{k} {_provenance_value(k, v, info.get('unit'))}"
                for k, v in made.items()
                if k == "ground_instance" or (v is not None and v is not False and v != [])
            )
        )
    return "\n".join(lines)


def _provenance_value(key: str, value: object, unit: str | None) -> str:
    from lrgseg.units import length

    if key == "voxel_size" and isinstance(value, (int, float)):
        return length(value, unit)
    if key == "ground_instance":  # None is the default: wherever the file has classified ground
        return {None: "auto", True: "on", False: "off"}.get(value, str(value))
    return ",".join(map(str, value)) if isinstance(value, list) else str(value)


@app.command()
@guarded
def info(
    files: Annotated[list[Path], typer.Argument(help="Point files (.ply .las .laz .npy .npz .txt .xyz .pts).")],
    as_json: Annotated[bool, typer.Option("--json", help="Print a JSON list, one object per file.")] = False,
    columns: ColumnsOption = None,
    full: Annotated[
        bool,
        typer.Option(
            "--full",
            help="Read every point of LAS/LAZ files too (bounds from the points, colour and intensity "
            "checked); by default they are described from the header alone.",
        ),
    ] = False,
) -> None:
    """Show points, fields and their types, bounds, CRS, colour and intensity of each file."""
    if columns is not None:
        lio.parse_columns(columns)
    results: list[dict] = []

    def one(_: int, path: Path) -> None:
        described = lio.describe_file(path, columns=columns, full=full)
        if as_json:
            results.append(described)
        else:
            print(_human_info(described), flush=True)

    try:
        for_each(files, one)
    finally:
        if as_json:
            print(json.dumps(results, indent=2))


@app.command()
@guarded
def convert(
    src: Annotated[Path, typer.Argument(help="Input point file.")],
    dst: Annotated[Path, typer.Argument(help="Output file; its extension picks the format.")],
    force: Annotated[bool, typer.Option("--force", "-f", help="Replace DST if it exists.")] = False,
    columns: ColumnsOption = None,
    quiet: QuietOption = False,
) -> None:
    """Convert between formats, keeping every field (same format: an exact copy, re-encoded)."""
    if columns is not None:
        lio.parse_columns(columns)
    check_inputs([src])
    check_point_outputs([src], [dst], force)
    start = time.perf_counter()
    cloud = lio.read(src, columns=columns)
    made = lio.provenance_of(cloud)  # an lrgseg output stays one: its record moves to the new format's place
    side = sidecar_for(dst) if made is not None else None
    if side is not None:
        check_outputs([src], [side], force=force)
    lio.write(cloud, dst, replace=force, provenance=made)
    if not quiet:
        stderr.print(f"lrgseg: {src} -> {dst}: {len(cloud):,} points, {time.perf_counter() - start:.2f} s")
