"""NumPy ``.npy`` (2-D numeric tables or structured arrays) and ``.npz`` (named arrays).

A 2-D table's columns are named by ``--columns`` (or the defaults for 3/4/6/7 columns); a structured
array names its own fields. The written file is the input array with the label appended (a structured
field, or an ``instance``-named array in the ``.npz``), values untouched; a labelled table is written as
a structured array with one named field per column, so that it reads back by name.
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path
from typing import BinaryIO

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import InputError
from lrgseg.io import las
from lrgseg.io.common import (
    COLOR_KEYS,
    COLOR_NAMES,
    COLUMN_LETTERS,
    DEFAULT_COLUMNS,
    XYZ_KEYS,
    column_names,
    coordinate_columns,
    export_fields,
    extra_fields,
    normalize_colors,
    normalize_intensity,
    table_cloud_parts,
)

_CRS_KEY = "crs"  # a 0-d text array: the CRS description a LAS input had


def _structured_cloud(path: Path, arr: np.ndarray) -> PointCloud:
    names = {name.lower(): name for name in arr.dtype.names}
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise InputError(f"{path}: structured array has no {', '.join(missing)} field")
    fields = {name: np.asarray(arr[name]) for name in arr.dtype.names}
    xyz = np.stack([fields[names[c]].astype(np.float64) for c in "xyz"], axis=1)
    colors = None
    for triple in (COLOR_NAMES, ("r", "g", "b")):
        if all(c in names for c in triple):
            colors = normalize_colors(np.stack([fields[names[c]] for c in triple], axis=1))
            break
    intensity = normalize_intensity(fields[names["intensity"]]) if "intensity" in names else None
    return PointCloud(xyz=xyz, colors=colors, intensity=intensity, fields=fields)


def _table_cloud(path: Path, table: np.ndarray, columns: str | None) -> PointCloud:
    if table.ndim != 2 or table.dtype.kind not in "biuf":
        raise InputError(
            f"{path}: expected a 2-D numeric array (points x columns), got shape {table.shape} of {table.dtype}"
        )
    names = column_names(path, table.shape[1], columns)
    fields, colors, intensity = table_cloud_parts(path, table, names)
    xyz = np.stack([fields[c] for c in "xyz"], axis=1)
    return PointCloud(xyz=xyz, colors=colors, intensity=intensity, fields=fields)


def read_npy(path: Path, columns: str | None = None) -> PointCloud:
    """Read a ``.npy``: a structured array with x/y/z fields, or a 2-D table named by ``columns``."""
    with open(path, "rb") as stream:
        if stream.read(6) != b"\x93NUMPY":
            raise InputError(f"{path}: not a NumPy .npy file (it does not start with the NPY header)")
        stream.seek(0)
        _check_npy_size(path, stream, path.stat().st_size)
    try:
        arr = np.load(path, allow_pickle=False)
    except ValueError as exc:
        if "pickle" not in str(exc):
            raise
        raise InputError(f"{path}: holds Python objects, not numbers; lrgseg reads numeric arrays only") from None
    if len(arr) == 0 if arr.ndim else True:
        raise InputError(f"{path}: array has 0 points")
    cloud = _structured_cloud(path, arr) if arr.dtype.names else _table_cloud(path, arr, columns)
    cloud.source, cloud.format, cloud.path = arr, "npy", path
    return cloud


def _check_npy_size(name, stream, size: int) -> None:
    """Refuse an NPY whose header claims more data than its ``size`` bytes hold, before numpy
    allocates for it (a corrupt shape asks for terabytes)."""
    try:
        version = np.lib.format.read_magic(stream)
        read = np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
        shape, _, dtype = read(stream)
    except ValueError:
        return  # np.load tells what is wrong with the header
    if dtype.hasobject:
        return  # np.load refuses Python objects with its own message
    claimed = math.prod(shape) * dtype.itemsize
    if claimed > size - stream.tell():
        raise InputError(f"{name}: its header claims {claimed:,} bytes of {shape} {dtype}, the file holds fewer")


def read_npz(path: Path, columns: str | None = None) -> PointCloud:
    """Read a ``.npz``: ``xyz``/``points`` (or ``x``,``y``,``z``), optional ``rgb``/``colors``, ``intensity``."""
    with zipfile.ZipFile(path) as archive:
        for member in archive.infolist():
            if member.filename.endswith(".npy"):
                with archive.open(member) as stream:
                    _check_npy_size(f"{path}: {member.filename}", stream, member.file_size)
    with np.load(path, allow_pickle=False) as npz:
        arrays = {key: npz[key] for key in npz.files}
    key = next((k for k in XYZ_KEYS if k in arrays), None)
    if key is not None:
        base = _table_cloud(path, arrays[key], columns)
        taken = {key}
    elif all(c in arrays for c in "xyz"):
        base = _table_cloud(path, np.stack([arrays[c] for c in "xyz"], axis=1), "xyz")
        base.fields = {c: arrays[c] for c in "xyz"}
        taken = {"x", "y", "z"}
    else:
        raise InputError(
            f"{path}: .npz has no 'xyz' or 'points' array nor 'x', 'y', 'z' arrays "
            f"(it has: {', '.join(arrays) or 'nothing'})"
        )
    n = len(base)
    if n == 0:
        raise InputError(f"{path}: .npz has 0 points")
    fields = dict(base.fields)
    color_key = next((k for k in COLOR_KEYS if k in arrays and arrays[k].shape == (n, 3)), None)
    if color_key is not None:
        base.colors = normalize_colors(arrays[color_key])
        fields.update({c: arrays[color_key][:, k] for k, c in enumerate(COLOR_NAMES)})
        taken.add(color_key)
    if "intensity" in arrays and arrays["intensity"].shape == (n,):
        base.intensity = normalize_intensity(arrays["intensity"])
    for name, values in arrays.items():
        if name not in taken and values.ndim >= 1 and len(values) == n:
            fields[name] = values
    if base.colors is None and all(c in fields for c in COLOR_NAMES):
        base.colors = normalize_colors(np.stack([fields[c] for c in COLOR_NAMES], axis=1))
    crs = arrays.get(_CRS_KEY)
    if crs is not None and crs.ndim == 0 and crs.dtype.kind == "U":
        base.crs = str(crs)
    base.fields, base.source, base.format, base.path = fields, arrays, "npz", path
    return base


def describe_npy(cloud: PointCloud) -> dict:
    arr: np.ndarray = cloud.source
    return {"shape": list(arr.shape), "dtype": str(arr.dtype)}


def describe_npz(cloud: PointCloud) -> dict:
    return {"arrays": {k: f"{v.dtype}{list(v.shape)}" for k, v in cloud.source.items()}}


def _structured_from_fields(cloud: PointCloud, labels: np.ndarray | None, field: str) -> np.ndarray:
    """One structured record per point: x, y, z, then every other field, then the label."""
    n = len(cloud)
    columns = coordinate_columns(cloud)
    columns.update(extra_fields(export_fields(cloud), n, {field} if labels is not None else set()))
    if labels is not None:
        columns[field] = labels
    arr = np.empty(n, dtype=[(k, v.dtype) for k, v in columns.items()])
    for k, v in columns.items():
        arr[k] = v
    return arr


def _default_names(cloud: PointCloud, table: np.ndarray) -> bool:
    """True when reading ``table`` back without ``--columns`` would give its columns their current names."""
    defaults = DEFAULT_COLUMNS.get(table.shape[1])
    return defaults is not None and list(cloud.fields) == [COLUMN_LETTERS[c] for c in defaults]


def write_npy(cloud: PointCloud, stream: BinaryIO, labels: np.ndarray | None, field: str) -> None:
    """Write ``.npy``: the input array, as a structured array with named fields when it gets a label (or
    when its columns are not the ones a plain table is read with), so that it reads back by name."""
    arr = cloud.source if cloud.format == "npy" and isinstance(cloud.source, np.ndarray) else None
    if arr is not None and not arr.dtype.names and (labels is not None or not _default_names(cloud, arr)):
        arr = None  # a plain table would read back with the default column names: write named fields
    if arr is None:
        arr = _structured_from_fields(cloud, labels, field)
    elif labels is not None:
        names = [name for name in arr.dtype.names if name != field]
        out = np.empty(len(arr), dtype=[(name, arr.dtype[name]) for name in names] + [(field, np.int32)])
        for name in names:
            out[name] = arr[name]
        out[field] = labels
        arr = out
    np.save(stream, arr, allow_pickle=False)


def write_npz(cloud: PointCloud, stream: BinaryIO, labels: np.ndarray | None, field: str) -> None:
    """Write ``.npz``: the input arrays (or one array per field) plus the ``field`` label array."""
    if cloud.format == "npz" and isinstance(cloud.source, dict):
        arrays = dict(cloud.source)
    else:
        arrays = {"xyz": np.stack(list(coordinate_columns(cloud).values()), axis=1)}
        for name, values in export_fields(cloud).items():
            if (
                name.lower() not in ("x", "y", "z")
                and not (labels is not None and name == field)
                and np.ndim(values) >= 1
                and len(values) == len(cloud)
            ):
                arrays[name] = values
        if cloud.crs:
            arrays[_CRS_KEY] = np.array(cloud.crs)
        hints = las.header_hints(cloud)
        if hints:
            arrays[las.HINTS] = np.array(json.dumps(hints))
    if labels is not None:
        arrays[field] = labels
    np.savez_compressed(stream, **arrays)
