"""Points binned into square XY tiles in one file on disk, read back a tile at a time.

Why: a merge of 10^8 points does not fit in memory, but one tile with its buffer does.  The points
arrive in chunks (a LAS reader's, or slices of a cloud in memory); each chunk is sorted by core tile
(stably, so a tile's points stay in file order) and appended to one records file, and every tile
remembers the spans of that file that hold its points.  Writing is sequential and reading is
``os.pread``: nothing is memory-mapped, so the resident memory is what a tile needs, not the file.

A :class:`TileStore` pickles as its folder and a few small arrays, so worker processes and Dask
workers open the same file (on shared storage for a cluster) and read only their tiles.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lrgseg.io.common import normalize_colors, normalize_intensity

RECORDS = "points.bin"


@dataclass
class Chunk:
    """Consecutive points ``start .. start + len(xyz)`` of the input (over all files of a catalog)."""

    start: int
    xyz: np.ndarray  #: (n, 3) float64 absolute coordinates
    colors: np.ndarray | None = None  #: (n, 3) raw values (LAS integers) or float32 in [0, 1]
    intensity: np.ndarray | None = None  #: (n,) raw values or float32 in [0, 1]
    truth: np.ndarray | None = None  #: (n,) integer ground truth (for the oracle)


@dataclass(frozen=True)
class TileGrid:
    """Square tiles of edge ``size`` anchored at ``lo`` (absolute x, y); ``nx * ny`` of them.

    Points outside the grid (header bounds can be a little off) go to the nearest edge tile."""

    lo: tuple[float, float]
    size: float
    buffer: float
    nx: int
    ny: int

    @classmethod
    def over(cls, lo: np.ndarray, hi: np.ndarray, size: float, buffer: float) -> TileGrid:
        nx, ny = (np.floor((np.asarray(hi[:2]) - lo[:2]) / size).astype(np.int64) + 1).tolist()
        return cls((float(lo[0]), float(lo[1])), float(size), float(buffer), max(nx, 1), max(ny, 1))

    def tile_of(self, xyz: np.ndarray) -> np.ndarray:
        """Core tile of each point; -1 for points with a non-finite coordinate."""
        finite = np.isfinite(xyz).all(axis=1)
        with np.errstate(invalid="ignore"):
            cell = np.floor((xyz[:, :2] - self.lo) / self.size)
        ix = np.clip(np.nan_to_num(cell[:, 0]), 0, self.nx - 1).astype(np.int64)
        iy = np.clip(np.nan_to_num(cell[:, 1]), 0, self.ny - 1).astype(np.int64)
        return np.where(finite, ix * self.ny + iy, -1)

    def box(self, tile: int) -> tuple[np.ndarray, np.ndarray]:
        """The tile's core square (absolute x, y)."""
        ix, iy = divmod(tile, self.ny)
        lo = np.asarray(self.lo) + np.array([ix, iy]) * self.size
        return lo, lo + self.size

    def sees(self, tile: int, xy: np.ndarray, inset: float = 0.0) -> np.ndarray:
        """Which absolute positions ((n, 2) or (n, 3)) lie in the tile's core or buffer, at least
        ``inset`` inside the buffer's outer edge."""
        lo, hi = self.box(tile)
        reach = self.buffer - inset
        return _inside(np.asarray(xy), lo - reach, hi + reach, strict=False)

    def around(self, tile: int) -> list[int]:
        """The (up to 8) tiles around ``tile`` inside the grid."""
        ix, iy = divmod(tile, self.ny)
        return [
            (ix + dx) * self.ny + iy + dy
            for dx in (-1, 0, 1)
            for dy in (-1, 0, 1)
            if (dx or dy) and 0 <= ix + dx < self.nx and 0 <= iy + dy < self.ny
        ]


def _inside(xy: np.ndarray, lo: np.ndarray, hi: np.ndarray, strict: bool) -> np.ndarray:
    if strict:
        return (xy[:, 0] > lo[0]) & (xy[:, 0] < hi[0]) & (xy[:, 1] > lo[1]) & (xy[:, 1] < hi[1])
    return (xy[:, 0] >= lo[0]) & (xy[:, 0] <= hi[0]) & (xy[:, 1] >= lo[1]) & (xy[:, 1] <= hi[1])


@dataclass
class TileStore:
    """The binned points of one merge: a records file, each tile's spans in it, and what the tiles share.

    ``origin`` is the floored minimum of all finite points (the untiled cloud's origin), so every
    tile is voxelised on the grid the whole cloud would be.  Colour and intensity are kept as read
    and scaled per tile with the whole input's range (``colour_top``, ``intensity_top``, None: the
    input has none), as :func:`lrgseg.io.las.read` scales them over the whole file.
    """

    folder: Path
    grid: TileGrid
    dtype: np.dtype
    spans: dict[int, np.ndarray]  #: tile -> (k, 2) record ranges
    origin: np.ndarray
    bounds: np.ndarray  #: (2, 3) minimum and maximum of the finite points
    colour_top: float | None
    intensity_top: float | None
    intensity_low: float | None

    @property
    def tiles(self) -> list[int]:
        """The non-empty tiles, in grid order."""
        return sorted(self.spans)

    def count(self, tile: int) -> int:
        spans = self.spans.get(tile)
        return 0 if spans is None else int((spans[:, 1] - spans[:, 0]).sum())

    def core(self, tile: int) -> np.ndarray:
        """The records of the tile's own points, in file order."""
        spans = self.spans.get(tile)
        if spans is None:
            return np.zeros(0, self.dtype)
        size = self.dtype.itemsize
        fd = os.open(self.folder / RECORDS, os.O_RDONLY)
        try:
            parts = [np.frombuffer(os.pread(fd, int(e - s) * size, int(s) * size), self.dtype) for s, e in spans]
        finally:
            os.close(fd)
        return np.concatenate(parts)

    def extended(self, tile: int, margin: float = 0.0, rim: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """The tile's core and buffer records (and ``rim`` beyond the buffer) in file order, and which
        of them lie within ``buffer + margin`` of the core's border (where a neighbour's extended tile
        may reach)."""
        lo, hi = self.grid.box(tile)
        buffer = self.grid.buffer
        parts = [self.core(tile)]
        for nb in self.grid.around(tile):
            if nb in self.spans:
                rec = self.core(nb)
                parts.append(rec[_inside(rec["xyz"], lo - buffer - rim, hi + buffer + rim, strict=False)])
        ext = np.concatenate(parts)
        ext = ext[np.argsort(ext["index"], kind="stable")]
        inner = buffer + margin
        return ext, ~_inside(ext["xyz"], lo + inner, hi - inner, strict=True)

    def local_xyz(self, records: np.ndarray) -> np.ndarray:
        return records["xyz"] - self.origin

    def colors(self, records: np.ndarray) -> np.ndarray | None:
        return None if self.colour_top is None else normalize_colors(records["colors"], top=self.colour_top)

    def intensity(self, records: np.ndarray) -> np.ndarray | None:
        if self.intensity_top is None:
            return None
        return normalize_intensity(records["intensity"], top=self.intensity_top, low=self.intensity_low)

    def densest(self) -> int:
        return max(self.spans, key=self.count)


def _dtype(chunk: Chunk) -> np.dtype:
    fields = [("index", np.int64), ("xyz", np.float64, (3,))]
    if chunk.colors is not None:
        fields.append(("colors", chunk.colors.dtype, (3,)))
    if chunk.intensity is not None:
        fields.append(("intensity", chunk.intensity.dtype))
    if chunk.truth is not None:
        fields.append(("truth", np.int64))
    return np.dtype(fields)


def _range(values: np.ndarray, prior: tuple[float, float]) -> tuple[float, float]:
    finite = values[np.isfinite(values)] if values.dtype.kind == "f" else values
    if not finite.size:
        return prior
    return min(prior[0], float(finite.min())), max(prior[1], float(finite.max()))


class NoPoints(ValueError):
    """No chunk held a point to bin (every one non-finite, or of a class left out)."""


def bin_chunks(chunks: Iterable[Chunk], grid: TileGrid, folder: str | Path, *, raw: bool = False) -> TileStore:
    """Append every chunk's finite points, sorted by tile, to ``folder``'s records file.

    ``raw``: colour and intensity are a file's raw values, and count only when some point has a
    non-zero value, as :func:`lrgseg.io.las.read` decides it for a whole file."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    spans: dict[int, list[tuple[int, int]]] = {}
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    colour_range = intensity_range = (math.inf, -math.inf)
    colour_any = intensity_any = False
    dtype = None
    written = 0
    with open(folder / RECORDS, "wb") as out:
        for chunk in chunks:
            if dtype is None:
                dtype = _dtype(chunk)
            tiles = grid.tile_of(chunk.xyz)
            keep = np.flatnonzero(tiles >= 0)
            order = keep[np.argsort(tiles[keep], kind="stable")]
            rec = np.empty(len(order), dtype)
            rec["index"] = chunk.start + order
            rec["xyz"] = chunk.xyz[order]
            if len(order):
                lo, hi = np.minimum(lo, rec["xyz"].min(axis=0)), np.maximum(hi, rec["xyz"].max(axis=0))
            if "colors" in dtype.names:
                rec["colors"] = chunk.colors[order]
                colour_range = _range(rec["colors"], colour_range)
                colour_any |= bool(rec["colors"].any())
            if "intensity" in dtype.names:
                rec["intensity"] = chunk.intensity[order]
                intensity_range = _range(rec["intensity"], intensity_range)
                intensity_any |= bool(rec["intensity"].any())
            if "truth" in dtype.names:
                rec["truth"] = chunk.truth[order]
            out.write(rec.tobytes())
            sorted_tiles = tiles[order]
            starts = np.flatnonzero(np.r_[True, sorted_tiles[1:] != sorted_tiles[:-1]]) if len(order) else []
            ends = np.r_[starts[1:], len(order)] if len(order) else []
            for s, e in zip(starts, ends):
                spans.setdefault(int(sorted_tiles[s]), []).append((written + int(s), written + int(e)))
            written += len(order)
    if dtype is None or not written:
        raise NoPoints("no point has finite coordinates")
    has_colour = "colors" in dtype.names and (colour_any or not raw)
    has_intensity = "intensity" in dtype.names and (intensity_any or not raw)
    return TileStore(
        folder,
        grid,
        dtype,
        {t: np.asarray(s, np.int64) for t, s in spans.items()},
        np.floor(lo),
        np.stack([lo, hi]),
        colour_range[1] if has_colour else None,
        intensity_range[1] if has_intensity else None,
        intensity_range[0] if has_intensity else None,
    )


def cloud_chunks(cloud, truth: np.ndarray | None = None, size: int = 1 << 20) -> Iterator[Chunk]:
    """A :class:`~lrgseg.cloud.PointCloud` in memory as chunks (colour and intensity already scaled)."""
    for start in range(0, len(cloud), size):
        part = slice(start, start + size)
        yield Chunk(
            start,
            cloud.xyz[part],
            None if cloud.colors is None else cloud.colors[part],
            None if cloud.intensity is None else cloud.intensity[part],
            None if truth is None else truth[part],
        )


def finite_bounds(xyz: np.ndarray, chunk: int = 1 << 22) -> tuple[np.ndarray, np.ndarray]:
    """Minimum and maximum of the points with finite coordinates, a chunk at a time (no whole-cloud copy)."""
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for start in range(0, len(xyz), chunk):
        part = xyz[start : start + chunk]
        part = part[np.isfinite(part).all(axis=1)]
        if len(part):
            lo, hi = np.minimum(lo, part.min(axis=0)), np.maximum(hi, part.max(axis=0))
    return lo, hi
