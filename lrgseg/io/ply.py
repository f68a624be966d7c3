"""PLY (ascii, binary little/big endian) via plyfile.

Reading keeps the whole ``PlyData`` (every element, property type, comment and obj_info) so that
writing a PLY back changes nothing but the added label property, in the input's own encoding.
"""

from __future__ import annotations

import io
import json
import re
import warnings
from pathlib import Path
from typing import BinaryIO

import numpy as np
import plyfile

from lrgseg.cloud import PointCloud
from lrgseg.errors import InputError, OutputError
from lrgseg.io import las
from lrgseg.io.common import (
    COLOR_NAMES,
    COLOR_SETS,
    INTENSITY_NAMES,
    cloud_name,
    colors_as,
    coordinate_columns,
    export_fields,
    extra_fields,
    normalize_colors,
    normalize_intensity,
)

# Triangle lists are the common case; knowing their length lets plyfile read faces without a Python loop.
_TRIANGLES = {"face": {"vertex_indices": 3, "vertex_index": 3}}


_STR = np.dtypes.StringDType()
_CRS_COMMENT = "crs "  # ``comment crs EPSG:32632 WGS 84 / UTM zone 32N``: the CRS a LAS input had
_END_HEADER = re.compile(rb"^end_header[ \t]*\r?\n", re.MULTILINE)
_ELEMENT_COUNT = re.compile(rb"^(element[ \t]+\S+[ \t]+)(\d+)", re.MULTILINE)


def _read_ascii(path: Path) -> plyfile.PlyData | None:
    """Read an ASCII PLY with numpy instead of plyfile's per-row loop; None where that does not apply.

    plyfile parses the header (given with element counts set to 0); every element is then one
    ``np.loadtxt`` call. Lists of varying length (polygons of mixed sizes) return None.
    """
    raw = path.read_bytes()
    end = _END_HEADER.search(raw)
    if end is None or not raw.startswith(b"ply") or b"format ascii" not in raw[: end.start()]:
        return None
    header = raw[: end.end()]
    counts = [int(m.group(2)) for m in _ELEMENT_COUNT.finditer(header)]
    skeleton = plyfile.PlyData.read(io.BytesIO(_ELEMENT_COUNT.sub(rb"\g<1>0", header)))
    lines = raw[end.end() :].decode("ascii").splitlines()
    if len(lines) < sum(counts):
        raise ValueError(f"{len(lines)} data lines for {sum(counts)} records")
    elements, start = [], 0
    for element, count in zip(skeleton.elements, counts):
        rows = lines[start : start + count]
        start += count
        lists = [p for p in element.properties if isinstance(p, plyfile.PlyListProperty)]
        if not lists:
            data = np.loadtxt(rows, dtype=element.dtype(), ndmin=1) if count else np.empty(0, element.dtype())
        elif len(lists) == 1 and len(element.properties) == 1 and count:
            try:
                table = np.loadtxt(rows, dtype=np.float64, ndmin=2)
            except ValueError:  # rows of different lengths
                return None
            if not np.all(table[:, 0] == table.shape[1] - 1):
                return None
            data = np.empty(count, dtype=[(lists[0].name, lists[0].val_dtype, (table.shape[1] - 1,))])
            data[lists[0].name] = table[:, 1:]
        else:
            return None
        out = plyfile.PlyElement(element.name, element.properties, count, comments=element.comments)
        out.data = data
        out.text_rows = rows  # the user's own tokens, written back as they were (see _write_ascii)
        elements.append(out)
    return plyfile.PlyData(elements, text=True, comments=skeleton.comments, obj_info=skeleton.obj_info)


def _write_ascii(data: plyfile.PlyData, stream: BinaryIO) -> bool:
    """Write an ASCII PLY with vectorised formatting; False (nothing written) where that does not apply.

    An element read from ASCII keeps its rows' text (``text_rows``: ``0.649719656`` stays so, not the
    float64 digits of the same float32), with a label appended to each row where one was added."""
    if any(
        isinstance(p, plyfile.PlyListProperty) and el.data.dtype[p.name].shape == ()
        for el in data.elements
        for p in el.properties
    ):
        return False  # variable-length lists: leave them to plyfile
    stream.write(data.header.encode("ascii") + b"\n")
    for el in data.elements:
        if not len(el.data):
            continue
        if (text := getattr(el, "text_rows", None)) is not None:
            stream.write(("\n".join(text) + "\n").encode("ascii"))
            continue
        parts = []
        for p in el.properties:
            values = el.data[p.name]
            if isinstance(p, plyfile.PlyListProperty):
                parts.append(np.full(len(values), str(values.shape[1]), dtype=_STR))
                parts.extend(_number_text(values[:, k]) for k in range(values.shape[1]))
            else:
                parts.append(_number_text(values))
        rows = parts[0]
        for part in parts[1:]:
            rows = np.strings.add(np.strings.add(rows, " "), part)
        stream.write(("\n".join(rows.tolist()) + "\n").encode("ascii"))
    return True


def _number_text(values: np.ndarray) -> np.ndarray:
    """Shortest text that reads back to exactly the value (float32 printed via float64)."""
    return (values.astype(np.float64) if values.dtype.kind == "f" else values).astype(_STR)


def _read_plydata(path: Path) -> plyfile.PlyData:
    """Read every element fast (numpy for ASCII, memory-mapped binary) and detach the data from the file."""
    data = _read_ascii(path)
    if data is not None:
        return data
    try:
        data = plyfile.PlyData.read(str(path), mmap="c", known_list_len=_TRIANGLES)
    except plyfile.PlyElementParseError as exc:
        if "unexpected list length" not in str(exc):
            raise
        data = plyfile.PlyData.read(str(path), mmap="c")
    for element in data.elements:
        element.data = np.array(element.data)
    return data


def read(path: Path, columns: str | None = None) -> PointCloud:
    """Read a PLY file; the ``vertex`` element gives the points (``columns`` does not apply)."""
    data = _read_plydata(path)
    if "vertex" not in data:
        raise InputError(f"{path}: PLY file has no 'vertex' element")
    vertex = data["vertex"]
    names = [p.name for p in vertex.properties if not isinstance(p, plyfile.PlyListProperty)]
    missing = [c for c in "xyz" if c not in names]
    if missing:
        raise InputError(f"{path}: PLY vertex element has no {', '.join(missing)} property")
    # native byte order for computing; the big-endian original stays in ``source`` for writing
    fields = {name: vertex.data[name].astype(vertex.data.dtype[name].newbyteorder("=")) for name in names}
    if not len(vertex.data):
        raise InputError(f"{path}: PLY file has 0 points")
    xyz = np.stack([fields[c].astype(np.float64) for c in "xyz"], axis=1)
    colors = None
    for triple in COLOR_SETS:
        if all(c in fields for c in triple):
            colors = normalize_colors(np.stack([fields[c] for c in triple], axis=1))
            break
    intensity = next((normalize_intensity(fields[n]) for n in INTENSITY_NAMES if n in fields), None)
    crs = next((c[len(_CRS_COMMENT) :].strip() for c in data.comments if c.startswith(_CRS_COMMENT)), None)
    return PointCloud(
        xyz=xyz, colors=colors, intensity=intensity, fields=fields, source=data, format="ply", path=path, crs=crs
    )


def _encoding(data: plyfile.PlyData) -> str:
    return (
        "ascii"
        if data.text
        else {"<": "binary_little_endian", ">": "binary_big_endian"}.get(
            data.byte_order, "binary_little_endian" if np.little_endian else "binary_big_endian"
        )
    )


def describe(cloud: PointCloud) -> dict:
    """PLY details for ``lrgseg info``."""
    data: plyfile.PlyData = cloud.source
    return {
        "encoding": _encoding(data),
        "elements": {el.name: el.count for el in data.elements},
        "comments": list(data.comments),
    }


def subset_source(data: plyfile.PlyData, keep: np.ndarray) -> plyfile.PlyData:
    """The vertices ``keep`` of ``data`` in the same encoding, with its comments and obj_info (and an
    ASCII file's own tokens); other elements (faces) are left out, as they index the whole file."""
    vertex = data["vertex"]
    rows = vertex.data[keep]
    part = plyfile.PlyElement("vertex", vertex.properties, len(rows), comments=vertex.comments)
    part.data = rows
    if (text := getattr(vertex, "text_rows", None)) is not None:
        part.text_rows = np.asarray(text, dtype=object)[keep].tolist()
    return plyfile.PlyData(
        [part], text=data.text, byte_order=data.byte_order, comments=list(data.comments), obj_info=list(data.obj_info)
    )


def _with_label(element: plyfile.PlyElement, labels: np.ndarray, field: str) -> plyfile.PlyElement:
    """A copy of ``element`` with an ``int`` property ``field`` (replacing one of that name in place)."""
    props = list(element.properties)
    label_prop = plyfile.PlyProperty(field, "i4")
    names = [p.name for p in props]
    if field in names:
        props[names.index(field)] = label_prop
    else:
        props.append(label_prop)
    old = element.data
    dtype = np.dtype([(p.name, old.dtype[p.name] if p.name != field else np.dtype("i4")) for p in props])
    new = np.empty(len(old), dtype=dtype)
    for p in props:
        new[p.name] = labels if p.name == field else old[p.name]
    out = plyfile.PlyElement(element.name, props, len(new), comments=element.comments)
    out.data = new
    if (text := getattr(element, "text_rows", None)) is not None and field not in names:
        rows = np.strings.add(np.strings.rstrip(np.array(text, dtype=_STR)), " ")
        out.text_rows = np.strings.add(rows, labels.astype(_STR)).tolist()
    return out


def write(
    cloud: PointCloud, stream: BinaryIO, labels: np.ndarray | None, field: str, provenance: dict | None = None
) -> None:
    """Write ``cloud`` as PLY: exactly the input PLY plus the label when it came from a PLY file.

    ``provenance`` becomes a ``comment lrgseg {...}`` header line (replacing an older one).
    """
    from lrgseg.provenance import PLY_COMMENT, ply_comment

    extra = [ply_comment(provenance)] if provenance is not None else []
    if cloud.format == "ply" and isinstance(cloud.source, plyfile.PlyData):
        src: plyfile.PlyData = cloud.source
        elements = [
            _with_label(el, labels, field) if el.name == "vertex" and labels is not None else el for el in src.elements
        ]
        comments = [c for c in src.comments if not (extra and c.startswith(PLY_COMMENT + "{"))] + extra
        out = plyfile.PlyData(
            elements, text=src.text, byte_order=src.byte_order, comments=comments, obj_info=src.obj_info
        )
        if out.text and _write_ascii(out, stream):
            return
    else:
        hints = las.header_hints(cloud)
        comments = (
            ["written by lrgseg"]
            + ([f"{_CRS_COMMENT}{cloud.crs}"] if cloud.crs else [])
            + ([f"{las.HINTS} {json.dumps(hints)}"] if hints else [])
        )
        out = plyfile.PlyData(
            [_generic_vertex(cloud, labels, field)], text=False, byte_order="<", comments=[*comments, *extra]
        )
    out.write(stream)


def _genuine_16bit(fields: dict[str, np.ndarray]) -> bool:
    """True for 16-bit colour channels that are not 8-bit values scaled by 257 (or stored as is)."""
    channels = [fields.get(name) for name in COLOR_NAMES]
    return all(c is not None and c.dtype.kind in "iu" for c in channels) and any(
        c.max(initial=0) > 255 and bool(np.any(c % 257)) for c in channels
    )


def _ply_type(cloud: PointCloud, name: str, values: np.ndarray) -> np.dtype:
    """The PLY type for a column: its own, or for 64-bit integers (which PLY lacks) the 32-bit integer type
    that holds every value; refused when none does."""
    if values.dtype.itemsize <= 4 or values.dtype.kind == "f":
        return values.dtype
    for narrow in (np.int32, np.uint32):
        info = np.iinfo(narrow)
        if not len(values) or (values.min() >= info.min and values.max() <= info.max):
            return np.dtype(narrow)
    raise OutputError(
        f"{cloud_name(cloud)}: field {name!r} holds {values.dtype} values beyond 32 bits, which PLY "
        "cannot store; write .las, .npz, .npy or .txt instead"
    )


def check_fields(cloud: PointCloud, field: str) -> None:
    """Refuse, before a long computation, a field that a PLY written from ``cloud`` could not hold."""
    if cloud.format == "ply" and isinstance(cloud.source, plyfile.PlyData):
        return  # written back as read
    for name, values in extra_fields(export_fields(cloud), len(cloud), {field}).items():
        _ply_type(cloud, name, values)


def _generic_vertex(cloud: PointCloud, labels: np.ndarray | None, field: str) -> plyfile.PlyElement:
    """A vertex element from any cloud: coordinates, uchar colours, every other field, the label."""
    n = len(cloud)
    fields = export_fields(cloud)
    columns = coordinate_columns(cloud)
    skip = {field} if labels is not None else set()
    if cloud.colors is not None:
        if _genuine_16bit(fields):
            warnings.warn(
                f"{cloud_name(cloud)}: 16-bit colour written as 8-bit PLY red/green/blue (what viewers read)",
                stacklevel=3,
            )
        columns.update(zip(COLOR_NAMES, colors_as(cloud.colors, fields, np.uint8)))
        skip |= {name for triple in COLOR_SETS for name in triple}
    columns.update(extra_fields(fields, n, skip))
    if labels is not None:
        columns[field] = labels
    bad = [name for name in columns if not name.isidentifier()]
    if bad:
        raise OutputError(f"field name(s) {', '.join(bad)} cannot be PLY property names")
    types = {name: _ply_type(cloud, name, values) for name, values in columns.items()}
    for name in [k for k in columns if types[k] != columns[k].dtype]:
        warnings.warn(
            f"{cloud_name(cloud)}: field {name!r} written as PLY {types[name]} (PLY has no 64-bit "
            "integers; every value fits, so none changes)",
            stacklevel=3,
        )
    arr = np.empty(n, dtype=[(name, types[name].newbyteorder("<")) for name in columns])
    for name, values in columns.items():
        arr[name] = values
    return plyfile.PlyElement.describe(arr, "vertex")
