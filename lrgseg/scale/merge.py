"""Large merges built from a real LAS/LAZ sample, for benchmarks and stitching checks.

Copies of the sample are laid side by side on an ``nx`` x ``ny`` grid by shifting the integer
X/Y records by a whole number of scale steps (nothing is re-quantised), and written a copy at a
time, so a 100M-point merge needs no more memory than the sample.
"""

from __future__ import annotations

from pathlib import Path

import laspy
import numpy as np

from lrgseg.io.atomic import atomic_output


def tile_copies(src: str | Path, dst: str | Path, nx: int, ny: int) -> int:
    """Write ``nx * ny`` copies of ``src`` side by side (row by row) to ``dst``; returns the point count."""
    las = laspy.read(src)
    header = las.header
    step = np.ceil((header.maxs[:2] - header.mins[:2]) / header.scales[:2]).astype(np.int64) + 1
    raw = las.points.array
    with atomic_output(dst) as stream:
        with laspy.LasWriter(stream, header, do_compress=Path(dst).suffix.lower() == ".laz", closefd=False) as out:
            for iy in range(ny):
                for ix in range(nx):
                    copy = raw.copy()
                    copy["X"] += np.int32(ix * step[0])
                    copy["Y"] += np.int32(iy * step[1])
                    out.write_points(laspy.PackedPointRecord(copy, header.point_format))
    return len(raw) * nx * ny
