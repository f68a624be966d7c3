"""LAS / LAZ 1.0-1.4 and COPC via laspy (+ lazrs for LAZ).

Reading keeps the ``laspy.LasData`` so that writing LAS back copies the raw point records byte for
byte (integer X/Y/Z included, so nothing is re-quantised) under a copy of the input header (version,
point format, scales, offsets, VLRs, EVLRs, CRS) and only appends an int32 extra-bytes dimension.
"""

from __future__ import annotations

import json
import math
import re
import struct
import warnings
from collections.abc import Iterable
from pathlib import Path
from typing import BinaryIO

import laspy
import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import InputError, OutputError
from lrgseg.io import las_records as lr
from lrgseg.io.common import (
    COLOR_NAMES,
    cloud_name,
    colors_as,
    export_fields,
    extra_fields,
    normalize_colors,
    normalize_intensity,
)

LABEL_DESCRIPTION = "lrgseg instance id"
HINTS = "lrgseg_las"  #: PLY comment / NPZ array carrying the header of the LAS file a cloud came from
_COORDS = ("X", "Y", "Z", "x", "y", "z")
#: names a label can never take: coordinates and every standard dimension of point formats 0-10
STANDARD_NAMES = frozenset(_COORDS).union(*(laspy.PointFormat(k).standard_dimension_names for k in range(11)))
#: LAZ is (de)compressed on every core where lazrs offers it: a merge is read and written whole in
#: the one process (its tiles run in parallel between), so these passes are the run's serial part.
LAZ_BACKEND = next((b for b in (laspy.LazBackend.LazrsParallel, laspy.LazBackend.Lazrs) if b.is_available()), None)


def _name_key(name: str) -> str:
    return name.lower().replace("_", "")


#: the standard names as every tool spells them alike: laspy's gps_time, lidR's gpstime, PDAL's GpsTime
_STANDARD_KEYS = frozenset(map(_name_key, STANDARD_NAMES))


def is_standard_name(field: str) -> bool:
    """Whether ``field`` names a standard LAS dimension in any tool's spelling (``classification``,
    lidR's ``Classification`` and ``ReturnNumber``, PDAL's ``GpsTime``): a label field of that name
    would clash with it there."""
    return _name_key(field) in _STANDARD_KEYS


# Byte offsets in the LAS public header block (same in LAZ, whose header is not compressed).
_CREATION_DATE_OFFSET = 90  # day of year, year: uint16 each
_LEGACY_COUNT_OFFSET = 107  # uint32
_LEGACY_BY_RETURN_OFFSET = 111  # 5 x uint32
_BOUNDS_OFFSET = 179  # max x, min x, max y, min y, max z, min z: float64
_BY_RETURN_14_OFFSET = 255  # LAS 1.4: 15 x uint64
_EVLR_START_OFFSET = 235  # LAS 1.4: uint64 start of the first extended VLR, then its uint32 count
_EVLR_COUNT_OFFSET = 243
_EVLR_HEADER_SIZE = 60  # reserved 2, user id 16, record id 2, length after header uint64, description 32


def _evlr_past_end(path: Path, offset: int, count: int) -> tuple[int, int, int] | None:
    """(number, claimed length, end) of the first of ``count`` extended VLRs from byte ``offset``
    that runs past the end of the file, or None where they all fit."""
    size = Path(path).stat().st_size
    with open(path, "rb") as stream:
        for k in range(count):
            stream.seek(offset + 20)
            raw = stream.read(8)  # record length after the 60-byte EVLR header
            length = struct.unpack("<Q", raw)[0] if len(raw) == 8 else 0
            end = offset + _EVLR_HEADER_SIZE + length
            if len(raw) < 8 or end > size:
                return k + 1, length, end
            offset = end
    return None


def _check_evlrs(path: Path) -> None:
    """Refuse, from the raw header before laspy reads them, an extended VLR claiming more bytes than
    the whole file holds (a corrupt length: laspy allocates it and runs out of memory); one cut short
    by a truncated file is told after the point records are checked (:func:`_check_extent`)."""
    with open(path, "rb") as stream:
        head = stream.read(_EVLR_COUNT_OFFSET + 4)
    if len(head) < _EVLR_COUNT_OFFSET + 4 or head[:4] != b"LASF" or head[25] < 4:
        return  # not LAS 1.4: no EVLRs (laspy judges the rest)
    size = Path(path).stat().st_size
    past = _evlr_past_end(path, *struct.unpack_from("<QI", head, _EVLR_START_OFFSET))
    if past is not None and past[1] > size:
        raise InputError(
            f"{path}: LAS file is corrupt: its extended VLR {past[0]} claims {past[1]:,} bytes, the file has {size:,}"
        )


def read(path: Path, columns: str | None = None) -> PointCloud:
    """Read a LAS/LAZ/COPC file in one read (``columns`` does not apply), its header checked first
    (:func:`check_header`): laspy allocates whatever point count a header claims."""
    _check_evlrs(path)
    with laspy.open(path, laz_backend=LAZ_BACKEND) as reader:
        check_header(path, reader.header)
        las = reader.read()
    n = len(las.points)
    if n != las.header.point_count:  # laspy only logs this
        raise InputError(
            f"{path}: LAS file is truncated: its header says {las.header.point_count:,} points, it holds {n:,}"
        )
    fields = point_fields(las)
    xyz = np.stack([fields["x"], fields["y"], fields["z"]], axis=1)
    colors = None
    if all(c in fields for c in COLOR_NAMES):
        rgb = np.stack([fields[c] for c in COLOR_NAMES], axis=1)
        # Point formats with colour slots are often written with all-zero colour: that is no colour.
        if rgb.any():
            colors = normalize_colors(rgb)
    intensity = normalize_intensity(fields["intensity"]) if fields["intensity"].any() else None
    return PointCloud(
        xyz=xyz,
        colors=colors,
        intensity=intensity,
        fields=fields,
        source=las,
        format="las",
        path=path,
        crs=crs_description(las.header),
        no_data=declared_no_data(las.header),
    )


def point_fields(las: laspy.LasData) -> dict[str, np.ndarray]:
    """Every dimension of ``las`` by name as :func:`read` keeps it (scaled x, y, z instead of X, Y, Z)."""
    fields: dict[str, np.ndarray] = {"x": np.asarray(las.x), "y": np.asarray(las.y), "z": np.asarray(las.z)}
    for name in las.point_format.dimension_names:
        if name not in ("X", "Y", "Z"):
            fields[name] = np.asarray(las[name])
    return fields


#: no LAZ file compresses its point records this many times (typical: 5-15): a header claiming more lies
LAZ_MAX_RATIO = 1000


def read_header(path: Path, *, empty_ok: bool = False) -> laspy.LasHeader:
    """The header (VLRs and EVLRs included) of a LAS/LAZ file, without decompressing a point.

    An uncompressed file shorter than its header's point records is refused as truncated here; a
    LAZ file's points are only checked when they are read.
    """
    _check_evlrs(path)
    with laspy.open(path) as reader:
        return check_header(path, reader.header, empty_ok=empty_ok)


def check_header(path: Path, header: laspy.LasHeader, *, empty_ok: bool = False) -> laspy.LasHeader:
    """Refuse a header that no points can match (see :func:`read_header`), and one of no points unless
    ``empty_ok`` (an empty tile has a header worth describing, but nothing to segment); returns it."""
    if header.point_count == 0 and empty_ok:
        return header
    if header.point_count == 0:
        raise InputError(f"{path}: LAS file has 0 points")
    size = Path(path).stat().st_size
    if not header.are_points_compressed:
        holds = max(size - header.offset_to_point_data, 0) // header.point_format.size
        if holds < header.point_count:
            raise InputError(
                f"{path}: LAS file is truncated: its header says {header.point_count:,} points, it holds {holds:,}"
            )
    elif header.point_count * header.point_format.size > LAZ_MAX_RATIO * size:
        raise InputError(
            f"{path}: its header says {header.point_count:,} points, far more than a LAZ file of {size:,} "
            "bytes can hold (corrupt header?)"
        )
    _check_extent(Path(path), header)
    return header


def header_summary(path: Path, *, empty_ok: bool = False) -> tuple[laspy.LasHeader, dict[str, np.ndarray]]:
    """The header of ``path`` and an empty array per field (the names and types :func:`read` gives)."""
    header = read_header(path, empty_ok=empty_ok)
    empty = laspy.LasData(header=header, points=laspy.ScaleAwarePointRecord.zeros(0, header=header))
    return header, point_fields(empty)


def declared_no_data(header: laspy.LasHeader) -> dict[str, float]:
    """The no_data value of each one-element extra dimension that declares one."""
    out = {}
    for vlr in header.vlrs.get("ExtraBytesVlr"):
        for descriptor in vlr.extra_bytes_structs:
            if descriptor.data_type and descriptor.num_elements() == 1 and descriptor.no_data is not None:
                out[descriptor.format_name()] = descriptor.no_data[0].item()
    return out


def _check_extent(path: Path, header: laspy.LasHeader) -> None:
    """What laspy lets through: EVLRs cut short by a truncated file (refused), and an uncompressed file
    holding more point records than its header counts (laspy reads the counted ones; warned)."""
    size = path.stat().st_size
    past = _evlr_past_end(path, header.start_of_first_evlr, header.number_of_evlrs)
    if past is not None:
        raise InputError(
            f"{path}: LAS file is truncated: its extended VLR {past[0]} of "
            f"{header.number_of_evlrs} ends at byte {past[2]:,}, the file has {size:,}"
        )
    if header.are_points_compressed:
        return
    end = header.start_of_first_evlr if header.number_of_evlrs else size
    held = (end - header.offset_to_point_data) // header.point_format.size
    if held > header.point_count:
        warnings.warn(
            f"{path}: its header counts {header.point_count:,} points but the file holds {held:,} point "
            f"records; only the first {header.point_count:,} are read",
            stacklevel=3,
        )


def is_copc(header: laspy.LasHeader) -> bool:
    return bool(header.vlrs.get("CopcInfoVlr"))


def crs_description(header: laspy.LasHeader) -> str | None:
    """A one-line CRS description: pyproj's when installed, else read from the WKT or GeoTIFF-key VLRs."""
    try:
        crs = header.parse_crs()
    except ImportError:
        crs = None
    except Exception:  # an unparsable CRS VLR is not a reason to refuse the points
        crs = None
    if crs is not None:
        auth = crs.to_authority()
        return f"{auth[0]}:{auth[1]} {crs.name}" if auth else crs.name
    vlrs = list(header.vlrs) + list(header.evlrs or [])
    for vlr in vlrs:
        if isinstance(vlr, laspy.vlrs.known.WktCoordinateSystemVlr) and vlr.string.strip("\0 "):
            return _wkt_summary(vlr.string)
    for vlr in vlrs:
        if isinstance(vlr, laspy.vlrs.known.GeoKeyDirectoryVlr):
            return _geokey_summary(vlr, vlrs)
    return None


#: GeoTIFF ProjLinearUnitsGeoKey values (EPSG unit codes)
_GEOTIFF_UNITS = {9001: "metre", 9002: "foot", 9003: "US survey foot"}
_UNIT_ALIASES = {
    "meter": "metre",
    "m": "metre",
    "international foot": "foot",
    "foot_international": "foot",
    "ft": "foot",
    "foot_us": "US survey foot",
    "us survey foot": "US survey foot",
    "us_survey_foot": "US survey foot",
    "ftus": "US survey foot",
    "degree": "degree",
}
_WKT_TOKEN = re.compile(r'(\w+)\s*\[|\]|"([^"]*)"')


def linear_unit(header: laspy.LasHeader) -> str | None:
    """The horizontal length unit of the file's CRS ("metre", "foot", "US survey foot", "degree"
    for geographic coordinates), read from its WKT or GeoTIFF-key VLRs; ``None`` when it is not said."""
    vlrs = list(header.vlrs) + list(header.evlrs or [])
    for vlr in vlrs:
        if isinstance(vlr, laspy.vlrs.known.WktCoordinateSystemVlr) and vlr.string.strip("\0 "):
            unit = wkt_linear_unit(vlr.string)
            if unit:
                return unit
    for vlr in vlrs:
        if isinstance(vlr, laspy.vlrs.known.GeoKeyDirectoryVlr):
            keys = {key.id: key for key in vlr.geo_keys}
            linear = keys.get(3076)  # ProjLinearUnitsGeoKey
            if linear is not None and linear.tiff_tag_location == 0:
                return _GEOTIFF_UNITS.get(linear.value_offset, f"EPSG unit {linear.value_offset}")
            if 3072 not in keys and 2048 in keys:  # geographic, not projected
                return "degree"
    return None


def wkt_linear_unit(wkt: str) -> str | None:
    """The unit of the projected CRS's axes in WKT 1 (its own UNIT) or WKT 2 (LENGTHUNIT of its
    CS/AXIS); "degree" for a geographic CRS."""
    stack: list[str] = []
    expect_name = False
    geographic = False
    for match in _WKT_TOKEN.finditer(wkt):
        keyword, string = match.group(1), match.group(2)
        if keyword:
            word = keyword.upper()
            parents = stack[-2:]
            expect_name = (
                word in ("UNIT", "LENGTHUNIT")
                and bool(parents)
                and (parents[-1] in ("PROJCS", "PROJCRS") or parents == ["PROJCRS", "AXIS"])
            )
            geographic |= word in ("GEOGCS", "GEOGCRS") and not stack
            stack.append(word)
        elif string is not None:
            if expect_name:
                return _UNIT_ALIASES.get(string.strip().lower(), string)
        elif stack:
            stack.pop()
            expect_name = False
    return "degree" if geographic else None


def _wkt_summary(wkt: str) -> str:
    wkt = wkt.strip("\0 ")
    name = re.search(r'^\s*\w+\[\s*"([^"]*)"', wkt)
    codes = re.findall(r'(?:AUTHORITY|ID)\[\s*"(\w+)"\s*,\s*"?(\d+)"?\s*\]\s*\]\s*$', wkt)
    label = name.group(1) if name else wkt[:60]
    return f"{codes[-1][0]}:{codes[-1][1]} {label}" if codes else label


def _geokey_summary(directory, vlrs) -> str:
    keys = {key.id: key for key in directory.geo_keys}
    strings = next((v.strings for v in vlrs if isinstance(v, laspy.vlrs.known.GeoAsciiParamsVlr)), [])
    citation = " ".join(s.strip("|\0 ") for s in strings if s.strip("|\0 "))
    for key_id in (3072, 2048):  # ProjectedCSTypeGeoKey, GeographicTypeGeoKey
        key = keys.get(key_id)
        if key is not None and key.tiff_tag_location == 0 and key.value_offset not in (0, 32767):
            return f"EPSG:{key.value_offset} {citation}".strip()
    return citation or "GeoTIFF keys (user-defined)"


def describe(cloud: PointCloud) -> dict:
    """LAS details for ``lrgseg info``."""
    return describe_header(cloud.source.header)


def describe_header(h: laspy.LasHeader) -> dict:
    """LAS details for ``lrgseg info`` from the header alone."""
    return {
        "version": str(h.version),
        "point_format": h.point_format.id,
        "compressed": bool(h.are_points_compressed),
        "copc": is_copc(h),
        "scales": h.scales.tolist(),
        "offsets": h.offsets.tolist(),
        "extra_dimensions": list(h.point_format.extra_dimension_names),
        "vlrs": [
            f"{v.user_id}/{v.record_id} {type(v).__name__}" for v in h.vlrs if type(v).__name__ != "LasZipVlr"
        ],  # the compressor's own, dropped on read
        "evlrs": [f"{v.user_id}/{v.record_id} {type(v).__name__}" for v in (h.evlrs or [])],
    }


def _wkt(header: laspy.LasHeader) -> str | None:
    vlrs = [*header.vlrs, *(header.evlrs or [])]
    return next(
        (
            v.string.strip("\0 ")
            for v in vlrs
            if isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr) and v.string.strip("\0 ")
        ),
        None,
    )


def header_hints(cloud: PointCloud) -> dict | None:
    """The LAS header facts a cloud carries: its own header (a LAS input), or the ones lrgseg stored in
    the PLY comment or NPZ array named :data:`HINTS` when it converted a LAS file (checked: a file
    may hold anything), so that writing LAS again restores them."""
    if cloud.format == "las" and isinstance(cloud.source, laspy.LasData):
        h = cloud.source.header
        rgb = [cloud.fields.get(c) for c in COLOR_NAMES]
        eight = all(c is not None for c in rgb) and max(int(c.max(initial=0)) for c in rgb) <= 255
        return {
            "version": str(h.version),
            "point_format": h.point_format.id,
            "scales": h.scales.tolist(),
            "offsets": h.offsets.tolist(),
            "crs_wkt": _wkt(h),
            "colour_bits": 8 if eight else 16,
        }
    text = None
    if cloud.format == "ply":
        text = next(
            (c[len(HINTS) + 1 :] for c in getattr(cloud.source, "comments", []) if c.startswith(HINTS + " ")), None
        )
    elif cloud.format == "npz" and isinstance(cloud.source, dict):
        value = cloud.source.get(HINTS)
        text = str(value) if value is not None and np.ndim(value) == 0 else None
    try:
        hints = json.loads(text) if text else None
        point_format = hints["point_format"]
        ok = (
            hints["version"] in ("1.0", "1.1", "1.2", "1.3", "1.4")
            and type(point_format) is int
            and 0 <= point_format <= 10
            and all(math.isfinite(v) and v > 0 for v in hints["scales"])
            and len(hints["scales"]) == 3
            and all(math.isfinite(v) for v in hints["offsets"])
            and len(hints["offsets"]) == 3
            and isinstance(hints["crs_wkt"], (str, type(None)))
            and hints["colour_bits"] in (8, 16)
        )
    except (ValueError, TypeError, KeyError):
        ok = False
    return hints if ok else None


def lost_elsewhere(cloud: PointCloud, target: str) -> list[str]:
    """What a LAS input carries that a ``target`` file ("ply", "npz", ...) cannot keep, in words.

    PLY and NPZ keep the header's version, point format, scales, offsets, WKT CRS and colour depth
    (:func:`header_hints`); the other formats keep none of it.
    """
    if not isinstance(cloud.source, laspy.LasData):
        return []
    header: laspy.LasHeader = cloud.source.header
    carried = target in ("ply", "npz")
    crs_vlrs = (
        laspy.vlrs.known.WktCoordinateSystemVlr,
        laspy.vlrs.known.GeoKeyDirectoryVlr,
        laspy.vlrs.known.GeoAsciiParamsVlr,
        laspy.vlrs.known.GeoDoubleParamsVlr,
        laspy.vlrs.known.ExtraBytesVlr,
    )
    # the provenance record moves to the other format's own place (a PLY comment, a sidecar)
    others = [
        v for v in header.vlrs if not isinstance(v, crs_vlrs) and (v.user_id.rstrip("\0"), v.record_id) != lr.PROVENANCE
    ]
    lost = [
        (
            "the header's system and software names and dates"
            if carried
            else f"the LAS {header.version} point format {header.point_format.id} header (scales, offsets, names)"
        )
    ]
    if cloud.crs and not (carried and _wkt(header)):
        lost.append(f"the CRS ({cloud.crs}{', as a name only' if carried else ''})")
    if others:
        lost.append(f"{len(others)} VLR(s) ({', '.join(sorted({f'{v.user_id}/{v.record_id}' for v in others}))})")
    if header.evlrs:
        lost.append(f"{len(header.evlrs)} EVLR(s)")
    if "wavepacket_index" in header.point_format.dimension_names:
        lost.append("the waveform packets")
    return lost


def provenance(header: laspy.LasHeader) -> dict | None:
    """The ``lrgseg`` provenance VLR's JSON, if the file has one."""
    vlr = next((v for v in header.vlrs if (v.user_id, v.record_id) == lr.PROVENANCE), None)
    if vlr is None:
        return None
    try:
        value = json.loads(vlr.record_data_bytes())
    except ValueError:
        return None
    return value if isinstance(value, dict) else None


def _label_params(field: str) -> laspy.ExtraBytesParams:
    return laspy.ExtraBytesParams(name=field, type=np.int32, description=LABEL_DESCRIPTION, no_data=[-1])


def _label_description() -> str:
    from lrgseg import __version__

    return f"{LABEL_DESCRIPTION} {__version__}"[:32]


def write(
    cloud: PointCloud,
    stream: BinaryIO,
    labels: np.ndarray | None,
    field: str,
    compress: bool,
    provenance: dict | None = None,
) -> None:
    """Write ``cloud`` as LAS/LAZ: the input's records untouched plus the label when it came from LAS.

    ``provenance`` (how the labels were made) goes into an ``lrgseg`` VLR as JSON.
    """
    if cloud.format == "las" and isinstance(cloud.source, laspy.LasData):
        src = cloud.source
        header = _exact_header(src.header, labels is not None, field, cloud.path)
        record = _exact_records(src.points.array, header, labels, field)
        _write_records(stream, header, [record], cloud.path, record, labels, field, compress, provenance, src.header)
    else:
        out = _generic(cloud, labels, field)
        _write_records(stream, out.header, [out.points], None, out.points, labels, field, compress, provenance)


def write_exact(
    stream: BinaryIO,
    src: laspy.LasHeader,
    path: Path,
    chunks: Iterable[tuple[np.ndarray, np.ndarray]],
    label_range: np.ndarray,
    field: str,
    compress: bool,
    provenance: dict | None = None,
) -> None:
    """Write the LAS file at ``path`` again from chunks of its raw point records (``src``'s structured
    arrays, each with its labels), as :func:`write` writes it whole: every record byte kept under a
    copy of its header, VLRs and EVLRs, the label added.  ``label_range``: the labels' values, or any
    array with their minimum and maximum (the descriptor's statistics)."""
    header = _exact_header(src, True, field, path)
    records = (_exact_records(raw, header, labels, field) for raw, labels in chunks)
    _write_records(stream, header, records, path, None, label_range, field, compress, provenance, src)


def _write_records(
    stream: BinaryIO,
    header: laspy.LasHeader,
    records: Iterable,
    path: Path | None,
    points,
    labels: np.ndarray | None,
    field: str,
    compress: bool,
    provenance: dict | None,
    src: laspy.LasHeader | None = None,
) -> None:
    """The point records under ``header`` with the VLRs and EVLRs :func:`_records` chooses; ``src``: the
    input header whose summary fields are put back."""
    vlrs, evlrs = _records(header, points, path, labels, field, new_provenance=provenance is not None)
    if provenance is not None:
        vlrs.append(lr.make_record(lr.PROVENANCE, "lrgseg provenance", json.dumps(provenance).encode()))
    # laspy writes the payloads (in place: assigning header.vlrs re-syncs extra bytes), then the
    # headers are put back as they were
    header.vlrs[:] = [laspy.VLR(*r.key, "", r.data) for r in vlrs]
    if header.evlrs is not None:
        header.evlrs[:] = [laspy.VLR(*r.key, "", r.data) for r in evlrs]
    with laspy.LasWriter(stream, header, do_compress=compress, laz_backend=LAZ_BACKEND, closefd=False) as writer:
        for record in records:
            writer.write_points(record)
        if header.version.minor >= 4 and header.evlrs is not None:
            writer.write_evlrs(header.evlrs)
    if src is not None:
        _restore_summary(stream, src, path)
    lr.restore_headers(stream, vlrs, evlrs if header.evlrs is not None else [])


def _records(
    header: laspy.LasHeader, points, path: Path | None, labels: np.ndarray | None, field: str, *, new_provenance: bool
) -> tuple[list[lr.Record], list[lr.Record]]:
    """The VLRs and EVLRs to write: the input file's as stored where the cloud still has them
    unchanged (its Extra Bytes descriptors byte for byte; COPC's index records dropped, an older
    provenance record too when a new one comes), the label's descriptor appended to the Extra Bytes
    VLR, and what laspy makes of any record added or changed in Python."""
    stored: tuple[list[lr.Record], list[lr.Record]] = ([], [])
    if path is not None and Path(path).is_file():
        stored = lr.read_file_records(Path(path))
    else:  # a cloud built in Python or a non-LAS input: laspy's extra-bytes statistics, once
        for made in header.vlrs.get("ExtraBytesVlr"):
            for descriptor in made.extra_bytes_structs:
                descriptor.grow(points)
    drop = {lr.LASZIP, *lr.COPC} | ({lr.PROVENANCE} if new_provenance else set())
    vlrs = _as_stored(
        [v for v in header.vlrs if not isinstance(v, laspy.vlrs.known.ExtraBytesVlr)], stored[0], drop, extra_bytes=True
    )
    evlrs = _as_stored(list(header.evlrs or []), stored[1], drop, extra_bytes=False)
    index = next((k for k, r in enumerate(vlrs) if r.key == lr.EXTRA_BYTES), None)
    if index is None:  # none stored: laspy's descriptors of the extra dimensions it was given (if any)
        made = header.vlrs.get("ExtraBytesVlr")
        kept = b"".join(
            bytes(s)
            for s in (made[0].extra_bytes_structs if made else [])
            if labels is None or s.name.rstrip(b"\0").decode() != field
        )
        if kept or labels is not None:
            vlrs.append(lr.make_record(lr.EXTRA_BYTES, "Extra Bytes Record", kept))
            index = len(vlrs) - 1
    if labels is None:
        return vlrs, evlrs
    kept = b"".join(d for d in lr.descriptors(vlrs[index].data) if lr.descriptor_name(d) != field)
    vlrs[index] = vlrs[index].with_data(kept + lr.label_descriptor(field, labels, _label_description()))
    return vlrs, evlrs


def _as_stored(
    current: list, stored: list[lr.Record], drop: set[tuple[str, int]], *, extra_bytes: bool
) -> list[lr.Record]:
    """``current`` (laspy's records, less ``drop``) as raw records: in the stored order, each as stored
    when laspy reads that stored record back to the same bytes, else as laspy serialises it (at the
    end); the stored Extra Bytes VLR is kept in its place when ``extra_bytes``."""
    pending = [
        ((v.user_id, v.record_id), v.record_data_bytes(), v) for v in current if (v.user_id, v.record_id) not in drop
    ]
    out = []
    for record in stored:
        if record.key in drop:
            continue
        if record.key == lr.EXTRA_BYTES:
            if extra_bytes:
                out.append(record)
            continue
        parsed = laspy.vlrs.known.vlr_factory(laspy.VLR(*record.key, "", record.data)).record_data_bytes()
        match = next((k for k, (key, data, _) in enumerate(pending) if key == record.key and data == parsed), None)
        if match is not None:
            pending.pop(match)
            out.append(record)
    return out + [lr.make_record(key, v.description, data) for key, data, v in pending]


def subset_source(src: laspy.LasData, keep: np.ndarray) -> laspy.LasData:
    """The records ``keep`` of ``src`` under a copy of its header, bounds and counts updated."""
    points = src.points[keep]
    header = src.header.copy()
    header.update(points)
    return laspy.LasData(header=header, points=points)


def _restore_summary(stream: BinaryIO, src: laspy.LasHeader, path: Path | None) -> None:
    """Put back the input header's summary fields that laspy recomputes or stamps on write.

    The points are the input's, so its bounds, counts by return and creation date still describe them
    (or were already off in the input): keeping them makes the header identical, not "corrected".
    The legacy counts (the ones LAS 1.0-1.3 readers read; laspy zeroes them in any LAS 1.4 file) come
    back as the input file stored them where it holds the same points, else as the standard says.
    """
    end = stream.tell()
    stream.seek(_CREATION_DATE_OFFSET)
    if src.creation_date is None:  # laspy stamps today's date where the input left day/year at 0
        stream.write(bytes(4))
    by_return = np.asarray(src.number_of_points_by_return, dtype=np.uint64)
    stream.seek(_LEGACY_COUNT_OFFSET)
    stored = _stored_legacy_counts(path, src.point_count)
    if stored is not None:
        stream.write(stored)
    elif src.version.minor < 4 or src.point_format.id < 6:
        legacy = np.concatenate([[src.point_count], by_return[:5]]).astype(np.uint64)
        if legacy.max() <= np.iinfo(np.uint32).max:
            stream.write(legacy.astype("<u4").tobytes())
    stream.seek(_BOUNDS_OFFSET)
    stream.write(struct.pack("<6d", src.maxs[0], src.mins[0], src.maxs[1], src.mins[1], src.maxs[2], src.mins[2]))
    if src.version.minor >= 4:
        stream.seek(_BY_RETURN_14_OFFSET)
        stream.write(by_return[:15].astype("<u8").tobytes())
    stream.seek(end)


def _stored_legacy_counts(path: Path | None, point_count: int) -> bytes | None:
    """Bytes 107-131 of the LAS file ``path`` (legacy point count, counts by return) where it holds
    ``point_count`` points (the same points: not a part of them), else None."""
    if path is None or not Path(path).is_file():
        return None
    with laspy.open(path) as reader:
        if reader.header.point_count != point_count:
            return None
    with open(path, "rb") as stream:
        stream.seek(_LEGACY_COUNT_OFFSET)
        return stream.read(_LEGACY_BY_RETURN_OFFSET + 20 - _LEGACY_COUNT_OFFSET)


def _exact_header(src: laspy.LasHeader, labelled: bool, field: str, path: Path | None) -> laspy.LasHeader:
    header = src.copy()
    if is_copc(header):
        warnings.warn(f"{path}: COPC input is written as plain LAZ (not COPC: points are not re-indexed)", stacklevel=4)
    if labelled:
        if is_standard_name(field):
            raise OutputError(f"{path}: {field!r} is a standard LAS dimension; choose another --field")
        if field in header.point_format.extra_dimension_names:
            header.remove_extra_dims([field])
        header.add_extra_dims([_label_params(field)])
    return header


def _exact_records(
    raw: np.ndarray, header: laspy.LasHeader, labels: np.ndarray | None, field: str
) -> laspy.ScaleAwarePointRecord:
    record = laspy.ScaleAwarePointRecord.zeros(len(raw), header=header)
    for name in raw.dtype.names:
        if name in record.array.dtype.names and not (labels is not None and name == field):
            record.array[name] = raw[name]
    if labels is not None:
        record.array[field] = labels
    return record


def _choose_scale(xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Offsets at the floored minimum; the finest power-of-ten scale that fits int32, but no finer than 1e-6."""
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    offsets = np.floor(lo)
    span = np.maximum(hi - offsets, 1.0)
    scales = np.array([max(1e-6, 10.0 ** math.ceil(math.log10(s / 2.0e9))) for s in span])
    return scales, offsets


def _generic(cloud: PointCloud, labels: np.ndarray | None, field: str) -> laspy.LasData:
    """LAS 1.4 from any cloud: point format 7 with colour, else 6; known names go to standard dimensions."""
    n = len(cloud)
    if not np.isfinite(cloud.xyz).all():
        bad = int((~cloud.finite_mask()).sum())
        raise OutputError(f"{cloud_name(cloud)}: {bad} points have NaN/Inf coordinates, which LAS cannot store")
    hints = header_hints(cloud)
    header = _header_like(hints, cloud) if hints else None
    if header is None:
        header = laspy.LasHeader(point_format=7 if cloud.colors is not None else 6, version="1.4")
        header.scales, header.offsets = _choose_scale(cloud.xyz)
    if hints and hints["crs_wkt"]:
        header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(hints["crs_wkt"]))
        if header.point_format.id >= 6:
            header.global_encoding.wkt = True
    elif cloud.crs:
        warnings.warn(
            f"{cloud_name(cloud)}: its CRS ({cloud.crs}) is known only by name here and is not written "
            "to the LAS header; set it with e.g. pdal translate --writers.las.a_srs",
            stacklevel=3,
        )
    standard = set(header.point_format.standard_dimension_names)
    skip = set(COLOR_NAMES) | ({field} if labels is not None else set())
    fields = export_fields(cloud)
    others = extra_fields(fields, n, skip)
    probe = laspy.ScaleAwarePointRecord.zeros(n, header=header)
    if cloud.intensity is not None and not _fits_standard(probe, "intensity", others.get("intensity")):
        others["intensity"] = np.rint(cloud.intensity.astype(np.float64) * 65535).astype(np.uint16)
    extras: dict[str, np.ndarray] = {}
    for name in [k for k in others if k in standard and not _fits_standard(probe, k, others[k])]:
        extras[f"{name[:28]}_src"] = others.pop(name)
        warnings.warn(
            f"{cloud_name(cloud)}: field {name!r} does not fit LAS {name}; written as extra dimension {name[:28]}_src",
            stacklevel=3,
        )
    for name in [k for k in others if k not in standard]:
        extras[name[:32]] = others.pop(name)
    params = [laspy.ExtraBytesParams(name=k, type=v.dtype) for k, v in extras.items()]
    if labels is not None:
        params.append(_label_params(field))
    if params:
        header.add_extra_dims(params)
    out = laspy.LasData(header=header, points=laspy.ScaleAwarePointRecord.zeros(n, header=header))
    out.x, out.y, out.z = cloud.xyz[:, 0], cloud.xyz[:, 1], cloud.xyz[:, 2]
    if not np.array_equal(out.xyz, cloud.xyz):
        warnings.warn(
            f"{cloud_name(cloud)}: coordinates quantised to LAS scales {header.scales.tolist()}", stacklevel=3
        )
    if cloud.colors is not None:
        as_read = (
            hints
            and hints["colour_bits"] == 8
            and all(fields.get(c, np.empty(0)).dtype == np.uint8 for c in COLOR_NAMES)
        )
        if as_read:  # the LAS file this came from held 8-bit values in its 16-bit fields: put them back as such
            out.red, out.green, out.blue = (fields[c] for c in COLOR_NAMES)
        else:
            if not all(name in fields and fields[name].dtype == np.uint16 for name in COLOR_NAMES):
                warnings.warn(
                    f"{cloud_name(cloud)}: colour written as 16-bit LAS colour (8-bit values x 257, "
                    "the LAS convention)",
                    stacklevel=3,
                )
            out.red, out.green, out.blue = colors_as(cloud.colors, fields, np.uint16)
    if "return_number" not in others and "number_of_returns" not in others:
        out.return_number = out.number_of_returns = np.ones(n, np.uint8)  # one return each: LAS has no return 0
    for name, values in {**others, **extras}.items():
        out[name] = values
    if labels is not None:
        out[field] = labels
    return out


def _header_like(hints: dict, cloud: PointCloud) -> laspy.LasHeader | None:
    """A header with the version, point format, scales and offsets of the LAS file ``cloud`` came from,
    or None where they no longer fit (colour without a colour format, coordinates beyond the scales)."""
    point_format = laspy.PointFormat(hints["point_format"])
    if cloud.colors is not None and "red" not in point_format.dimension_names:
        return None
    scales, offsets = np.asarray(hints["scales"], float), np.asarray(hints["offsets"], float)
    steps = (cloud.xyz - offsets) / scales
    if np.abs(steps).max(initial=0) >= 2**31 - 1:
        return None
    try:
        header = laspy.LasHeader(point_format=point_format.id, version=hints["version"])
    except laspy.LaspyException:  # e.g. point format 6 in a LAS 1.2 header
        return None
    header.scales, header.offsets = scales, offsets
    return header


def _fits_standard(probe: laspy.ScaleAwarePointRecord, name: str, values: np.ndarray | None) -> bool:
    """True when ``values`` survive being stored in the standard dimension ``name`` (of ``probe``) unchanged."""
    if values is None:
        return False
    try:
        probe[name] = values
    except (OverflowError, ValueError, TypeError):
        return False
    return bool(np.array_equal(np.asarray(probe[name]), values))
