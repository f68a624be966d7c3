"""Read any supported point file into a :class:`~lrgseg.cloud.PointCloud` and write it back with labels.

``read`` picks the format from the extension; ``write`` picks it from the output's extension. A
cloud written to its own format is reproduced exactly (same values, types, header, metadata) with
only the label field added; written to another format its fields are mapped by name (``convert``).
Every write is atomic: the target either is complete or does not change.
"""

from __future__ import annotations

import os
import stat
import warnings
from collections.abc import Callable
from pathlib import Path

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import InputError, LrgsegError, OutputError
from lrgseg.io import arrays, las, ply, text
from lrgseg.io.atomic import atomic_output
from lrgseg.io.common import check_field_name, cloud_name, parse_columns

__all__ = [
    "SUPPORTED_EXTENSIONS",
    "point_files",
    "check_field_name",
    "check_input_file",
    "check_label_field",
    "check_writable",
    "describe",
    "describe_file",
    "format_of",
    "las_header",
    "linear_unit",
    "provenance_of",
    "recorded_field",
    "parse_columns",
    "read",
    "subset",
    "write",
]

# extension -> (format name, reader)
_READERS: dict[str, tuple[str, Callable[..., PointCloud]]] = {
    ".ply": ("ply", ply.read),
    ".las": ("las", las.read),
    ".laz": ("las", las.read),
    ".npy": ("npy", arrays.read_npy),
    ".npz": ("npz", arrays.read_npz),
    ".txt": ("txt", text.read),
    ".xyz": ("txt", text.read),
    ".pts": ("txt", text.read),
}
SUPPORTED_EXTENSIONS = tuple(_READERS)
_KNOWN_UNSUPPORTED = {
    ".pcd": "PCD is not supported; convert it to PLY first (e.g. with Open3D or pcl_pcd2ply)",
    ".e57": "E57 is not supported; export it to LAS or PLY first",
}


def point_files(folder: str | os.PathLike) -> list[Path]:
    """The point files of a folder (by extension), sorted by name; an error when there are none."""
    folder = Path(folder)
    files = sorted(p for p in folder.iterdir() if p.is_file() and p.suffix.lower() in SUPPORTED_EXTENSIONS)
    if not files:
        raise InputError(f"{folder}: no point files ({', '.join(SUPPORTED_EXTENSIONS)})")
    return files


def format_of(path: str | os.PathLike) -> str:
    """The format name for ``path``'s extension, or an error listing the supported ones."""
    path = Path(path)
    ext = path.suffix.lower()
    if ext in _READERS:
        return _READERS[ext][0]
    hint = _KNOWN_UNSUPPORTED.get(ext, f"unknown extension {ext or '(none)'!r}")
    raise InputError(f"{path}: {hint}; supported: {', '.join(SUPPORTED_EXTENSIONS)}")


def read(path: str | os.PathLike, *, columns: str | None = None) -> PointCloud:
    """Read a point file. ``columns`` names the columns of ``.npy``/``.npz`` tables and text files ("xyzrgb")."""
    path = Path(path)
    format_of(path)
    if columns is not None:
        parse_columns(columns)
    check_input_file(path)
    if path.stat().st_size == 0:
        raise InputError(f"{path}: file is empty (0 bytes)")
    name, reader = _READERS[path.suffix.lower()]
    try:
        cloud = reader(path, columns)
    except LrgsegError:
        raise
    except MemoryError:
        raise
    except Exception as exc:  # the parsers raise many types for truncated or corrupt files
        raise _unreadable(path, name, exc) from None
    if len(cloud) == 0:
        raise InputError(f"{path}: file has 0 points")
    return cloud


def check_input_file(path: Path) -> None:
    """Refuse a path that is not a readable regular file: missing, a folder, a FIFO or device, a name too long."""
    try:
        st = path.stat()
    except FileNotFoundError:
        raise InputError(f"{path}: no such file") from None
    except OSError as exc:
        raise InputError(f"{path}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(st.st_mode):
        raise InputError(f"{path}: is a folder, not a point file")
    if not stat.S_ISREG(st.st_mode):
        raise InputError(f"{path}: is not a regular file (a pipe, socket or device); save the points to a file first")


def _unreadable(path: Path, name: str, exc: Exception) -> InputError:
    """The one-line error for a file a parser failed on (truncated, corrupt, unreadable)."""
    if isinstance(exc, PermissionError):
        return InputError(f"{path}: permission denied")
    detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
    return InputError(f"{path}: cannot read as {name.upper()} (corrupt or truncated?): {detail}")


def las_header(path: str | os.PathLike, *, empty_ok: bool = False):
    """The header of a LAS/LAZ file and an empty array per field (see :func:`lrgseg.io.las.header_summary`),
    without reading a point; a bad file is one :class:`InputError` (one of no points too, unless ``empty_ok``)."""
    path = Path(path)
    check_input_file(path)
    if path.stat().st_size == 0:
        raise InputError(f"{path}: file is empty (0 bytes)")
    try:
        return las.header_summary(path, empty_ok=empty_ok)
    except LrgsegError:
        raise
    except Exception as exc:
        raise _unreadable(path, "las", exc) from None


def _check_labels(cloud: PointCloud, labels: np.ndarray | None) -> np.ndarray | None:
    if labels is None:
        return None
    labels = np.asarray(labels)
    if labels.shape != (len(cloud),):
        raise OutputError(f"{cloud_name(cloud)}: labels have shape {labels.shape}, expected ({len(cloud)},)")
    if labels.dtype.kind not in "iu" or (labels.size and (labels.min() < -1 or labels.max() > np.iinfo(np.int32).max)):
        raise OutputError(f"labels must be integers in -1..{np.iinfo(np.int32).max}")
    return labels.astype(np.int32)


def write(
    cloud: PointCloud,
    path: str | os.PathLike,
    *,
    labels: np.ndarray | None = None,
    field: str = "instance",
    replace_field: bool = False,
    replace: bool = True,
    provenance: dict | None = None,
) -> None:
    """Write ``cloud`` to ``path`` (format from the extension), adding ``labels`` as int32 field ``field``.

    Refuses (``OutputError``) when the input already has a field ``field`` unless ``replace_field``,
    and, with ``replace=False`` (the CLI without ``--force``), when ``path`` exists when the write ends.
    ``provenance`` (see :mod:`lrgseg.provenance`) goes into a LAS VLR, a PLY comment, or else a
    ``NAME.EXT.json`` sidecar (under the same ``replace`` rule).
    """
    path = Path(path)
    target = format_of(path)
    labels = _check_labels(cloud, labels)
    if labels is not None:
        check_label_field(cloud, field, replace_field=replace_field)
    lost = las.lost_elsewhere(cloud, target) if cloud.format == "las" and target != "las" else []
    if lost:
        warnings.warn(f"{path}: {target.upper()} cannot keep {'; '.join(lost)} of {cloud_name(cloud)}", stacklevel=2)
    with atomic_output(path, replace=replace) as stream:
        if target == "ply":
            ply.write(cloud, stream, labels, field, provenance=provenance)
        elif target == "las":
            las.write(cloud, stream, labels, field, compress=path.suffix.lower() == ".laz", provenance=provenance)
        elif target == "npy":
            arrays.write_npy(cloud, stream, labels, field)
        elif target == "npz":
            arrays.write_npz(cloud, stream, labels, field)
        else:
            text.write(cloud, stream, labels, field, suffix=path.suffix)
    if provenance is not None:
        from lrgseg.provenance import sidecar_for, write_sidecar

        if sidecar_for(path) is not None:
            write_sidecar(path, provenance, replace=replace)


def check_label_field(cloud: PointCloud, field: str, *, replace_field: bool = False) -> None:
    """Refuse a label name that is invalid, or already in the input (unless ``replace_field``).

    Called by :func:`write`; call it before a long computation too, so that it fails early.
    """
    check_field_name(field)
    names = set(cloud.fields)
    if cloud.format == "npz" and isinstance(cloud.source, dict):
        names |= set(cloud.source)
    if field in names and not replace_field:
        raise OutputError(
            f"{cloud_name(cloud)}: already has a field {field!r}; "
            "use --force to replace it or --field to choose another name"
        )
    if cloud.format == "las" and las.is_standard_name(field):
        raise OutputError(f"{cloud_name(cloud)}: {field!r} is a standard LAS dimension; choose another --field")


def check_writable(cloud: PointCloud, path: str | os.PathLike, field: str, *, replace_field: bool = False) -> None:
    """Refuse, before a long computation, what :func:`write` would refuse for ``cloud`` and ``path``."""
    check_label_field(cloud, field, replace_field=replace_field)
    if format_of(path) == "ply":
        ply.check_fields(cloud, field)


_DESCRIBERS = {
    "ply": ply.describe,
    "las": las.describe,
    "npy": arrays.describe_npy,
    "npz": arrays.describe_npz,
    "txt": text.describe,
}


def _field_types(fields: dict[str, np.ndarray]) -> dict[str, str]:
    return {name: str(v.dtype) + (str(list(v.shape[1:])) if v.ndim > 1 else "") for name, v in fields.items()}


def describe_file(path: str | os.PathLike, *, columns: str | None = None, full: bool = False) -> dict:
    """:func:`describe` of the file at ``path``.  A LAS/LAZ file is described from its header alone
    (point count, bounds, CRS, fields) unless ``full``: colour and intensity are then ``None`` (the
    header says which fields exist, not whether they hold values)."""
    path = Path(path)
    if full or format_of(path) != "las":
        return describe(read(path, columns=columns))
    header, fields = las_header(path, empty_ok=True)
    return {
        "path": str(path),
        "format": "las",
        "points": int(header.point_count),
        "fields": _field_types(fields),
        "bounds": {"min": header.mins.tolist(), "max": header.maxs.tolist()},
        "non_finite_points": 0,  # LAS coordinates are scaled integers
        "crs": las.crs_description(header),
        "color": None,
        "intensity": None,
        "unit": las.linear_unit(header),
        "provenance": las.provenance(header),
        "las": las.describe_header(header),
    }


def describe(cloud: PointCloud) -> dict:
    """A JSON-friendly summary for ``lrgseg info``: points, fields and types, bounds, CRS, colour, intensity."""
    finite = cloud.finite_mask()
    good = cloud.xyz[finite]
    info: dict = {
        "path": str(cloud.path) if cloud.path else None,
        "format": cloud.format,
        "points": len(cloud),
        "fields": _field_types(cloud.fields),
        "bounds": {"min": good.min(axis=0).tolist(), "max": good.max(axis=0).tolist()} if len(good) else None,
        "non_finite_points": int((~finite).sum()),
        "crs": cloud.crs,
        "color": cloud.colors is not None,
        "intensity": cloud.intensity is not None,
        "unit": linear_unit(cloud),
        "provenance": provenance_of(cloud),
    }
    if cloud.format in _DESCRIBERS and cloud.source is not None:
        info[cloud.format] = _DESCRIBERS[cloud.format](cloud)
    return info


def linear_unit(cloud: PointCloud) -> str | None:
    """The length unit of the cloud's coordinates when its file says it (a LAS CRS, or the WKT that
    a PLY or NPZ converted from LAS keeps, :func:`lrgseg.io.las.header_hints`), else ``None``."""
    if cloud.format == "las" and cloud.source is not None:
        return las.linear_unit(cloud.source.header)
    hints = las.header_hints(cloud)
    return las.wkt_linear_unit(hints["crs_wkt"]) if hints and hints["crs_wkt"] else None


def provenance_of(cloud: PointCloud) -> dict | None:
    """How an lrgseg output was made (:mod:`lrgseg.provenance`), read from where ``write`` put it."""
    from lrgseg import provenance

    if cloud.format == "las" and cloud.source is not None:
        return las.provenance(cloud.source.header)
    if cloud.format == "ply" and cloud.source is not None:
        return provenance.from_ply_comments(list(cloud.source.comments))
    return provenance.read_sidecar(cloud.path) if cloud.path is not None else None


def recorded_field(cloud: PointCloud) -> str | None:
    """The label field an lrgseg output's record names, where the cloud has it (a segmented copy of a
    labelled scan holds the ground truth's field too, so the record says which is the prediction)."""
    made = provenance_of(cloud) or {}
    return made.get("field") if made.get("field") in cloud.fields else None


def subset(cloud: PointCloud, keep: np.ndarray, *, with_source: bool = False) -> PointCloud:
    """The points ``keep`` of ``cloud`` as a cloud of their own, every field cut alike.

    ``with_source``: a LAS cloud keeps its records (header, VLRs) so that it is written back as
    the same kind of file, with bounds and counts of its own points; a PLY cloud its encoding,
    comments and tokens (its vertices only).
    """
    n = len(cloud)
    fields = {k: v[keep] for k, v in cloud.fields.items() if np.ndim(v) >= 1 and len(v) == n}
    source = None
    if with_source and cloud.format == "las":
        source = las.subset_source(cloud.source, keep)
    elif with_source and cloud.format == "ply" and cloud.source is not None:
        source = ply.subset_source(cloud.source, keep)
    return PointCloud(
        xyz=cloud.xyz[keep],
        colors=None if cloud.colors is None else cloud.colors[keep],
        intensity=None if cloud.intensity is None else cloud.intensity[keep],
        fields=fields,
        source=source,
        format=cloud.format if source is not None else "",
        path=cloud.path,
        crs=cloud.crs,
        no_data=dict(cloud.no_data),
    )
