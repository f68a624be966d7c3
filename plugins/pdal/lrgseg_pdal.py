"""lrgseg as a PDAL ``filters.python`` stage: instance labels in a PDAL dimension (``ClusterID`` by default).

PDAL calls ``lrgseg_filter(ins, outs)`` once per point view with ``ins`` = one numpy array per
dimension (``X``/``Y``/``Z`` float64, ``Red``/``Green``/``Blue``/``Intensity`` uint16, ...). The stage
reads the options from the ``pdalargs`` global that PDAL injects from the pipeline's ``pdalargs``
(``voxel_size``, ``search``, ``seed``, ``model``, ``method``, ``device``, ``field``), and writes int32
labels (``-1`` = no instance) to ``outs[field]``. The dimension must be declared in the same stage with
``"add_dimension": "ClusterID=int32"`` and written with ``writers.las`` ``"extra_dims": "ClusterID=int32"``;
see ``pipeline.json`` and ``README.md`` next to this file.

Colour and intensity are interpreted like ``lrgseg segment`` interprets the same LAS file (all-zero
colour or intensity means "none"), so the labels equal the command line's.
"""

from __future__ import annotations

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.io.common import normalise_colors, normalise_intensity

# PDAL replaces this with the stage's "pdalargs" dictionary before calling the function.
pdalargs: dict = {}

OPTIONS = ("voxel_size", "search", "seed", "model", "method", "device", "field")


def cloud_from_dimensions(ins: dict[str, np.ndarray]) -> PointCloud:
    """An lrgseg cloud from PDAL's per-dimension arrays (colour, intensity scaled as the LAS reader does)."""
    missing = [d for d in ("X", "Y", "Z") if d not in ins]
    if missing:
        raise LrgsegError(f"lrgseg PDAL stage: the point view has no {'/'.join(missing)} dimension")
    xyz = np.stack([np.asarray(ins[d], dtype=np.float64) for d in ("X", "Y", "Z")], axis=1)
    colors = None
    if all(d in ins for d in ("Red", "Green", "Blue")):
        rgb = np.stack([ins["Red"], ins["Green"], ins["Blue"]], axis=1)
        colors = normalise_colors(rgb) if rgb.any() else None
    intensity = ins.get("Intensity")
    intensity = normalise_intensity(intensity) if intensity is not None and intensity.any() else None
    return PointCloud.from_arrays(xyz, colors=colors, intensity=intensity)


def lrgseg_filter(ins: dict[str, np.ndarray], outs: dict[str, np.ndarray]) -> bool:
    """PDAL entry point: segment the view and put int32 instance labels in ``outs[field]``."""
    from lrgseg.api import segment

    args = dict(pdalargs or {})
    unknown = sorted(set(args) - set(OPTIONS))
    if unknown:
        raise LrgsegError(f"lrgseg PDAL stage: unknown pdalargs {unknown}; known: {', '.join(OPTIONS)}")
    field = str(args.get("field", "ClusterID"))
    voxel_size = args.get("voxel_size")
    labels = segment(
        cloud_from_dimensions(ins),
        voxel_size=None if voxel_size is None else float(voxel_size),
        search=str(args.get("search", "greedy")),
        device=str(args.get("device", "auto")),
        seed=int(args.get("seed", 0)),
        model=args.get("model"),
        method=str(args.get("method", "lrgnet")),
    )
    outs[field] = np.ascontiguousarray(labels, dtype=np.int32)
    return True
