"""Text tables: ``.txt`` / ``.xyz`` / ``.pts`` (whitespace, comma or semicolon separated).

Lines starting with ``#`` or ``//`` are comments; a PTS file may start with a point-count line; a
header line (or the comment just above the data) that names every column is used for the names.
Writing the same format keeps every original line and token and appends the label to each data row,
so the values are exactly the input's.
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import InputError
from lrgseg.io.common import (
    COLUMN_LETTERS,
    column_names,
    coordinate_columns,
    export_fields,
    extra_fields,
    normalize_intensity,
    table_cloud_parts,
)

_STR = np.dtypes.StringDType()
_NUMBER = re.compile(r"^[+-]?(\d+\.?\d*|\.\d+)([eE][+-]?\d+)?$|^[+-]?(nan|inf|infinity)$", re.IGNORECASE)
_HEADER_NAMES = {"r": "red", "g": "green", "b": "blue", "i": "intensity", "scalar_intensity": "intensity"}
_PTS_COLUMNS = {4: "xyzi", 7: "xyzirgb"}  # Leica PTS order: intensity before colour


@dataclass
class TextSource:
    """What the text writer needs to reproduce the file: all lines, which are rows, the separator."""

    lines: list[str]
    data_rows: np.ndarray  # line index of every point
    header_row: int | None  # line index of the line naming the columns, if any
    names: list[str]  # the column names used
    sep: str
    newline: str


def _is_comment(line: str) -> bool:
    stripped = line.lstrip()
    return stripped.startswith(("#", "//"))


def _split(line: str, delimiter: str | None) -> list[str]:
    return [t for t in re.split(r"\s+" if delimiter is None else re.escape(delimiter), line.strip()) if t]


def _delimiter(line: str) -> str | None:
    return "," if "," in line else ";" if ";" in line else None


def _next_data_line(path: Path, lines: list[str], start: int) -> int:
    """Index of the first non-blank, non-comment line from ``start``; no such line means no points."""
    found = next((k for k in range(start, len(lines)) if lines[k].strip() and not _is_comment(lines[k])), None)
    if found is None:
        raise InputError(f"{path}: text file has 0 points")
    return found


def _header_names(tokens: list[str]) -> list[str]:
    names = []
    for token in tokens:
        name = re.sub(r"\W", "_", token.strip().lstrip("/#").strip())
        low = name.lower()
        names.append(
            low if low in ("x", "y", "z", "red", "green", "blue", "intensity") else _HEADER_NAMES.get(low, name)
        )
    return names


def read(path: Path, columns: str | None = None) -> PointCloud:
    """Read a text table; columns from ``columns``, a header line naming them, or the defaults."""
    raw = path.read_bytes()
    try:
        text = raw.decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: not a text point file (not UTF-8 text)") from None
    newline = "\r\n" if "\r\n" in text[:4096] else "\n"
    lines = text.splitlines()
    first = _next_data_line(path, lines, 0)
    tokens = _split(lines[first], _delimiter(lines[first]))
    if len(tokens) == 1 and tokens[0].isdigit():  # PTS point count
        first = _next_data_line(path, lines, first + 1)
    delimiter = _delimiter(lines[first])
    tokens = _split(lines[first], delimiter)
    header_row, names = None, None
    if not all(_NUMBER.match(t) for t in tokens):  # a header line naming the columns
        header_row, names = first, _header_names(tokens)
        first = _next_data_line(path, lines, first + 1)
    elif first > 0 and _is_comment(lines[first - 1]):  # or a comment just above the data naming them
        candidate = _header_names(_split(lines[first - 1].lstrip().lstrip("/#"), delimiter))
        if len(candidate) == len(tokens) and {"x", "y", "z"} <= set(candidate):
            header_row, names = first - 1, candidate
    body = np.array(lines[first:], dtype=_STR)
    stripped = np.strings.strip(body)
    is_row = (stripped != "") & ~np.strings.startswith(stripped, "#") & ~np.strings.startswith(stripped, "//")
    try:
        table = np.loadtxt(body[is_row].tolist(), delimiter=delimiter, comments="#", ndmin=2, dtype=np.float64)
    except ValueError:
        where = _first_bad_row(lines, first, is_row, delimiter)
        raise InputError(f"{path}: unreadable numbers or ragged rows ({where})") from None
    ncols = table.shape[1]
    if (
        columns is None
        and names is not None
        and len(names) == ncols
        and {"x", "y", "z"} <= set(names)
        and len(set(names)) == ncols
    ):
        chosen = names
    elif columns is None and path.suffix.lower() == ".pts" and ncols in _PTS_COLUMNS:
        chosen = [COLUMN_LETTERS[c] for c in _PTS_COLUMNS[ncols]]
    else:
        chosen = column_names(path, ncols, columns)
    fields, colors, intensity = table_cloud_parts(path, table, chosen)
    if intensity is not None and path.suffix.lower() == ".pts" and fields["intensity"].min() < 0:
        intensity = normalize_intensity(np.clip(fields["intensity"] + 2048.0, 0, 4095) / 4095.0)
    sep = delimiter or ("\t" if "\t" in lines[first] else " ")
    source = TextSource(
        lines=lines,
        data_rows=np.flatnonzero(is_row) + first,
        header_row=header_row,
        names=chosen,
        sep=sep,
        newline=newline,
    )
    xyz = np.stack([fields[c] for c in "xyz"], axis=1)
    return PointCloud(
        xyz=xyz, colors=colors, intensity=intensity, fields=fields, source=source, format="txt", path=path
    )


def _first_bad_row(lines: list[str], first: int, is_row: np.ndarray, delimiter: str | None) -> str:
    """Where a table stops being a table, in words (for the error message only)."""
    rows = first + np.flatnonzero(is_row)
    width = len(_split(lines[rows[0]], delimiter))
    for k in rows:
        tokens = _split(lines[k], delimiter)
        if len(tokens) != width:
            return f"line {k + 1} has {len(tokens)} columns, the first row {width}"
        bad = next((t for t in tokens if not _NUMBER.match(t)), None)
        if bad is not None:
            return f"line {k + 1}: {bad[:20]!r} is not a number"
    return "a value is not a number"


def describe(cloud: PointCloud) -> dict:
    src: TextSource = cloud.source
    return {"columns": list(cloud.fields), "separator": src.sep, "header_line": src.header_row is not None}


def _to_text(values: np.ndarray) -> np.ndarray:
    """Shortest repr-exact text of every value (numpy prints floats with round-trip precision).

    float32 goes through float64 so that the text parses back (as float64) to exactly the same value.
    """
    return (values.astype(np.float64) if values.dtype.kind == "f" else values).astype(_STR)


def write(cloud: PointCloud, stream: BinaryIO, labels: np.ndarray | None, field: str, *, suffix: str = ".txt") -> None:
    """Write a text table: the input's lines plus a label column, or every field for other inputs.

    Without a header line in the input, a ``# x y z ... instance`` comment goes above the first row so
    that the labelled file reads back with the right column names (``// x y z ...`` in ``.pts``, after
    the count line: the comment style of CloudCompare's text files).
    """
    pts = suffix.lower() == ".pts"
    same_kind = cloud.path is None or (cloud.path.suffix.lower() == ".pts") == pts
    if cloud.format == "txt" and isinstance(cloud.source, TextSource) and same_kind:
        src: TextSource = cloud.source
        lines = np.array(src.lines, dtype=_STR)
        if labels is not None:
            lines[src.data_rows] = np.strings.add(
                np.strings.add(np.strings.rstrip(lines[src.data_rows]), src.sep), _to_text(labels)
            )
            if src.header_row is not None:
                lines[src.header_row] = f"{src.lines[src.header_row].rstrip()}{src.sep}{field}"
            else:
                # in the rows' own separator, so that the labelled file reads back with these names
                sep = src.sep if src.sep.strip() else " "
                names = np.array([f"{'//' if pts else '#'} {sep.join([*src.names, field])}"], dtype=_STR)
                lines = np.insert(lines, src.data_rows[0], names)
        newline = src.newline
    else:
        columns = coordinate_columns(cloud)
        columns.update(extra_fields(export_fields(cloud), len(cloud), {field} if labels is not None else set()))
        if labels is not None:
            columns[field] = labels
        rows = _to_text(columns.pop("x"))
        for values in columns.values():
            rows = np.strings.add(np.strings.add(rows, " "), _to_text(values))
        lines = np.concatenate([np.array([f"# x {' '.join(columns)}"], dtype=_STR), rows])
        newline = "\n"
    stream.write((newline.join(lines.tolist()) + newline).encode("utf-8"))
