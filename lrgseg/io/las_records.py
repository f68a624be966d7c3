"""Raw LAS variable-length records (VLRs and EVLRs), read and written byte for byte.

Why not laspy's VLR objects: laspy parses the records it knows and serialises them again, drops the
reserved field and rebuilds the Extra Bytes VLR from its own view of the point format (losing the
input's no_data, min/max and options). Output files must carry the input's records unchanged, so
the writer keeps the raw bytes read here and only appends one descriptor to the Extra Bytes VLR.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path
from typing import BinaryIO

import numpy as np

VLR_HEADER = 54  # reserved u16, user id 16 bytes, record id u16, length u16, description 32 bytes
EVLR_HEADER = 60  # the same with a u64 length
DESCRIPTOR = 192  # one Extra Bytes descriptor (LAS 1.4 R15, table 24)
EXTRA_BYTES = ("LASF_Spec", 4)
LASZIP = ("laszip encoded", 22204)
COPC = (("copc", 1), ("copc", 1000))
PROVENANCE = ("lrgseg", 1)
_INT32 = 6  # Extra Bytes data type of a signed 32-bit integer
_NO_DATA, _MIN, _MAX = 1, 2, 4  # Extra Bytes option bits


@dataclass(frozen=True)
class Record:
    """One VLR or EVLR as stored: its header bytes (54 or 60) and its payload."""

    header: bytes
    data: bytes

    @property
    def key(self) -> tuple[str, int]:
        user = self.header[2:18].split(b"\0")[0].decode("ascii", "replace")
        return user, struct.unpack_from("<H", self.header, 18)[0]

    def with_data(self, data: bytes) -> Record:
        """The same record header (reserved, ids, description) with a new payload and its length."""
        if len(self.header) == VLR_HEADER:
            return Record(self.header[:20] + struct.pack("<H", len(data)) + self.header[22:], data)
        return Record(self.header[:20] + struct.pack("<Q", len(data)) + self.header[28:], data)


def make_record(key: tuple[str, int], description: str, data: bytes) -> Record:
    """A new VLR (reserved 0) with ``key`` = (user id, record id)."""
    header = (
        b"\0\0"
        + key[0].encode("ascii")[:16].ljust(16, b"\0")
        + struct.pack("<HH", key[1], len(data))
        + description.encode("ascii")[:32].ljust(32, b"\0")
    )
    return Record(header, data)


def _read_list(stream: BinaryIO, count: int, extended: bool) -> list[Record]:
    size = EVLR_HEADER if extended else VLR_HEADER
    out = []
    for _ in range(count):
        header = stream.read(size)
        if len(header) < size:
            break
        length = struct.unpack_from("<Q" if extended else "<H", header, 20)[0]
        out.append(Record(header, stream.read(length)))
    return out


def _layout(stream: BinaryIO) -> tuple[int, int, int, int]:
    """(header size, VLR count, first EVLR offset, EVLR count) from a LAS public header block."""
    stream.seek(0)
    head = stream.read(375)
    minor = head[25]
    header_size, _, n_vlrs = struct.unpack_from("<HII", head, 94)
    evlr_start, n_evlrs = 0, 0
    if minor >= 4 and len(head) >= 247:
        evlr_start, n_evlrs = struct.unpack_from("<QI", head, 235)
    elif minor == 3 and len(head) >= 235:  # LAS 1.3: one waveform EVLR at most
        evlr_start = struct.unpack_from("<Q", head, 227)[0]
        n_evlrs = 1 if evlr_start else 0
    return header_size, n_vlrs, evlr_start, n_evlrs


def read_records(stream: BinaryIO) -> tuple[list[Record], list[Record]]:
    """The VLRs and EVLRs of a LAS/LAZ file, as stored."""
    header_size, n_vlrs, evlr_start, n_evlrs = _layout(stream)
    stream.seek(header_size)
    vlrs = _read_list(stream, n_vlrs, extended=False)
    evlrs: list[Record] = []
    if n_evlrs:
        stream.seek(evlr_start)
        evlrs = _read_list(stream, n_evlrs, extended=True)
    return vlrs, evlrs


def read_file_records(path: Path) -> tuple[list[Record], list[Record]]:
    with open(path, "rb") as stream:
        return read_records(stream)


def restore_headers(stream: BinaryIO, vlrs: list[Record], evlrs: list[Record]) -> None:
    """Overwrite the record headers that laspy wrote (it zeroes the reserved field and trims the
    strings) with ``vlrs``/``evlrs``' own, in order; the payloads are already the same bytes."""
    end = stream.tell()
    header_size, _, evlr_start, _ = _layout(stream)
    for start, records, extended in ((header_size, vlrs, False), (evlr_start, evlrs, True)):
        stream.seek(start)
        for record in records:
            written = _read_list(stream, 1, extended)
            if not written or written[0].key != record.key or written[0].data != record.data:
                raise RuntimeError(f"the LAS writer reordered or changed VLR {record.key}")
            stream.seek(-(len(record.header) + len(record.data)), 1)
            stream.write(record.header)
            stream.seek(len(record.data), 1)
    stream.seek(end)


def label_descriptor(field: str, labels: np.ndarray, description: str) -> bytes:
    """An Extra Bytes descriptor for int32 labels: no_data -1, the true min and max of the
    instance ids (left out when there is none), and ``description``."""
    valid = labels[labels >= 0]
    options = _NO_DATA | (_MIN | _MAX if valid.size else 0)
    lo, hi = (int(valid.min()), int(valid.max())) if valid.size else (0, 0)
    return (
        b"\0\0"
        + struct.pack("<BB", _INT32, options)
        + field.encode("ascii").ljust(32, b"\0")
        + bytes(4)
        + struct.pack("<q", -1)
        + bytes(16)
        + struct.pack("<q", lo)
        + bytes(16)
        + struct.pack("<q", hi)
        + bytes(16)
        + bytes(48)
        + description.encode("ascii")[:32].ljust(32, b"\0")
    )


def descriptor_name(descriptor: bytes) -> str:
    return descriptor[4:36].split(b"\0")[0].decode("ascii", "replace")


def descriptors(data: bytes) -> list[bytes]:
    """The 192-byte descriptors of an Extra Bytes VLR payload."""
    return [data[k : k + DESCRIPTOR] for k in range(0, len(data) - DESCRIPTOR + 1, DESCRIPTOR)]
