"""Helpers shared by the format modules: colour/intensity scaling, column specs, field names.

Every reader keeps the file's values untouched in ``PointCloud.fields``; these helpers only
compute the normalised ``colors`` / ``intensity`` views that the segmenter uses, and map fields
between formats for ``convert``.
"""

from __future__ import annotations

import re

import numpy as np

from lrgseg.errors import InputError, OutputError

# One letter per column for --columns; "_" (or "-") marks a column that is kept but not interpreted.
COLUMN_LETTERS = {"x": "x", "y": "y", "z": "z", "r": "red", "g": "green", "b": "blue", "i": "intensity"}
DEFAULT_COLUMNS = {3: "xyz", 4: "xyzi", 6: "xyzrgb", 7: "xyzrgbi"}
COLOR_NAMES = ("red", "green", "blue")
COLOR_SETS = (COLOR_NAMES, ("diffuse_red", "diffuse_green", "diffuse_blue"), ("r", "g", "b"))
INTENSITY_NAMES = ("intensity", "scalar_intensity", "scalar_Intensity", "Intensity")
COORD_NAMES = ("x", "y", "z")
XYZ_KEYS = ("xyz", "points", "coords", "pos")  # .npz arrays holding the coordinates
COLOR_KEYS = ("rgb", "colors", "colours", "color", "colour")  # .npz arrays holding the colours
#: a label under one of these names would replace the coordinates or the colours (compared ignoring case)
RESERVED_LABEL_NAMES = frozenset(
    n.lower() for n in (*COORD_NAMES, *XYZ_KEYS, *COLOR_KEYS, *(c for triple in COLOR_SETS for c in triple))
)
_FIELD_RE = re.compile(r"^[A-Za-z_][A-Za-z0-9_]{0,31}$")


def parse_columns(spec: str) -> list[str]:
    """Turn ``"xyzrgb"`` or ``"x,y,z,red,green,blue,label"`` into field names; ``_`` keeps a column as ``colK``."""
    spec = spec.strip()
    if "," in spec or " " in spec:
        names = [s for s in re.split(r"[,\s]+", spec) if s]
        names = [COLUMN_LETTERS.get(n.lower(), n) for n in names]
    else:
        names = []
        for k, letter in enumerate(spec.lower()):
            if letter in "_-":
                names.append(f"col{k}")
            elif letter in COLUMN_LETTERS:
                names.append(COLUMN_LETTERS[letter])
            else:
                raise InputError(
                    f"--columns {spec!r}: unknown letter {letter!r} (use x y z r g b i, '_' to keep a column as is,"
                    " or comma-separated names)"
                )
    for name in names:
        if not _FIELD_RE.match(name):
            raise InputError(f"--columns {spec!r}: {name!r} is not a valid field name")
    if len(set(names)) != len(names):
        raise InputError(f"--columns {spec!r}: a column name appears twice")
    if not {"x", "y", "z"} <= set(names):
        raise InputError(f"--columns {spec!r}: x, y and z columns are required")
    return names


def column_names(path: object, ncols: int, columns: str | None) -> list[str]:
    """Names for an ``ncols``-column table: the user's ``--columns`` or the defaults for 3/4/6/7 columns."""
    if columns is not None:
        names = parse_columns(columns)
        if len(names) != ncols:
            raise InputError(f"{path}: has {ncols} columns but --columns {columns!r} names {len(names)}")
        return names
    if ncols not in DEFAULT_COLUMNS:
        raise InputError(
            f"{path}: has {ncols} columns; say what they are with --columns "
            f"(e.g. --columns xyzrgb{'_' * max(ncols - 6, 0)})"
            if ncols > 3
            else f"{path}: has {ncols} columns, need at least x, y, z"
        )
    return [COLUMN_LETTERS[c] for c in DEFAULT_COLUMNS[ncols]]


def check_field_name(name: str) -> str:
    """The label field name must be a valid PLY property / LAS extra-bytes name (<= 32 chars, no spaces)
    and must not name coordinates or colour, in any format."""
    if not _FIELD_RE.match(name):
        raise OutputError(
            f"--field {name!r}: use 1-32 letters, digits or '_' (not starting with a digit), e.g. instance or ClusterID"
        )
    if name.lower() in RESERVED_LABEL_NAMES:
        raise OutputError(
            f"--field {name!r}: names the coordinates or the colour, which labels must never "
            "replace; choose another name, e.g. instance"
        )
    return name


def normalize_colors(rgb: np.ndarray, top: float | None = None) -> np.ndarray | None:
    """(N,3) colour values of any type -> float32 in [0,1].

    Integers (and integral floats above 1) are 8-bit when their maximum is <= 255 (also 8-bit values
    stored in 16-bit LAS fields), else 16-bit. Floats already in [0,1] are kept.  ``top`` is the
    maximum of the whole input when ``rgb`` is only part of it (a tile).
    """
    rgb = np.asarray(rgb)
    if rgb.size == 0:
        return rgb.astype(np.float32).reshape(-1, 3)
    if top is None:
        finite = rgb[np.isfinite(rgb)] if rgb.dtype.kind == "f" else rgb
        top = float(finite.max(initial=0))
    if rgb.dtype.kind == "f" and top <= 1.0:
        return np.clip(rgb, 0.0, 1.0).astype(np.float32)
    scale = 255.0 if top <= 255 else 65535.0
    return np.clip(rgb.astype(np.float64) / scale, 0.0, 1.0).astype(np.float32)


def normalize_intensity(values: np.ndarray, top: float | None = None, low: float | None = None) -> np.ndarray:
    """Intensity -> float32 in [0,1]: by 255 when it looks 8-bit, by 65535 for 16-bit, else by its maximum.

    ``top`` and ``low`` are the whole input's maximum and minimum when ``values`` is only part of it."""
    values = np.asarray(values)
    if values.size == 0:
        return values.astype(np.float32)
    if top is None or low is None:
        finite = values[np.isfinite(values)] if values.dtype.kind == "f" else values
        top = float(finite.max(initial=0))
        low = float(finite.min(initial=0))
    if values.dtype.kind == "f" and 0.0 <= low and top <= 1.0:
        return values.astype(np.float32)
    scale = 255.0 if top <= 255 else 65535.0 if top <= 65535 else top
    return np.clip(values.astype(np.float64) / scale, 0.0, 1.0).astype(np.float32)


def colors_as(cloud_colors: np.ndarray, fields: dict[str, np.ndarray], dtype: np.dtype) -> list[np.ndarray]:
    """Colour channels for a target format whose colour type is ``dtype`` (uint8 for PLY, uint16 for LAS).

    The file's own channels are copied when they already have that type (an exact round trip through
    NPZ, say); otherwise they are rebuilt from the normalised colours.
    """
    dtype = np.dtype(dtype)
    if all(name in fields and fields[name].dtype == dtype for name in COLOR_NAMES):
        return [fields[name] for name in COLOR_NAMES]
    top = np.iinfo(dtype).max
    scaled = np.rint(cloud_colors.astype(np.float64) * top).astype(dtype)
    return [scaled[:, k] for k in range(3)]


def cloud_name(cloud) -> str:
    """How messages name a cloud: its file, or "input cloud" for one built in Python."""
    return str(cloud.path) if cloud.path is not None else "input cloud"


def export_fields(cloud) -> dict[str, np.ndarray]:
    """The fields to write to another format: the file's own, plus colour (uint8) and intensity
    (float32 in [0,1]) when the cloud has them only as normalised arrays (a cloud built in Python)."""
    fields = dict(cloud.fields)
    if cloud.colors is not None and not any(all(c in fields for c in triple) for triple in COLOR_SETS):
        rgb = np.rint(cloud.colors.astype(np.float64) * 255).astype(np.uint8)
        fields.update({name: rgb[:, k] for k, name in enumerate(COLOR_NAMES)})
    if cloud.intensity is not None and not any(name in fields for name in INTENSITY_NAMES):
        fields["intensity"] = cloud.intensity
    return fields


def coordinate_columns(cloud) -> dict[str, np.ndarray]:
    """x, y, z columns in the file's own numeric type when it has one (float32 stays float32, int32
    stays int32 and an int64 above 2**53 keeps its last digit), else float64."""
    out = {}
    for k, name in enumerate(COORD_NAMES):
        original = cloud.fields.get(name)
        out[name] = original if original is not None and original.dtype.kind in "fiu" else cloud.xyz[:, k]
    return out


def extra_fields(fields: dict[str, np.ndarray], n: int, skip: set[str]) -> dict[str, np.ndarray]:
    """Per-point fields other than coordinates and ``skip``, flattened to 1-D columns (``name_k`` for 2-D ones)."""
    out: dict[str, np.ndarray] = {}
    for name, values in fields.items():
        if name.lower() in COORD_NAMES or name in skip:
            continue
        values = np.asarray(values)
        if values.ndim == 0 or len(values) != n or values.dtype.kind not in "biuf":
            continue
        if values.dtype.kind == "b":
            values = values.astype(np.uint8)
        elif values.dtype.kind == "f" and values.dtype.itemsize < 4:  # LAS and PLY have no float16: exact in float32
            values = values.astype(np.float32)
        if values.ndim == 1:
            out[name] = values
        else:
            flat = values.reshape(n, -1)
            for k in range(flat.shape[1]):
                out[f"{name}_{k}"] = flat[:, k]
    return out


def table_cloud_parts(
    path: object, table: np.ndarray, names: list[str]
) -> tuple[dict, np.ndarray | None, np.ndarray | None]:
    """Fields, normalised colours and intensity of a 2-D numeric table whose columns are ``names``."""
    fields = {name: table[:, k] for k, name in enumerate(names)}
    colors = None
    if all(c in fields for c in COLOR_NAMES):
        colors = normalize_colors(np.stack([fields[c] for c in COLOR_NAMES], axis=1))
    intensity = normalize_intensity(fields["intensity"]) if "intensity" in fields else None
    return fields, colors, intensity
