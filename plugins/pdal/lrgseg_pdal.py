"""lrgseg as a PDAL ``filters.python`` stage: instance labels in a PDAL dimension (``ClusterID`` by default).

PDAL calls ``lrgseg_filter(ins, outs)`` once per point view with ``ins`` = one numpy array per
dimension (``X``/``Y``/``Z`` float64, ``Red``/``Green``/``Blue``/``Intensity`` uint16, ...). The stage
reads the options from the ``pdalargs`` global that PDAL injects from the pipeline's ``pdalargs``
(every setting of :class:`lrgseg.SegmentOptions`, e.g. ``voxel_size``, ``model``, ``min_points``,
``tile_size``, plus ``field``), and writes int32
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
from lrgseg.pipeline import OPTION_NAMES, SegmentOptions, Segmenter

# PDAL replaces this with the stage's "pdalargs" dictionary before calling the function.
pdalargs: dict = {}

#: the pdalargs the stage takes: every segmentation setting, and the output dimension's name
OPTIONS = (*OPTION_NAMES, "field")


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
    args = dict(pdalargs or {})
    field = str(args.pop("field", "ClusterID"))
    try:
        segmenter = Segmenter(SegmentOptions.from_mapping(args, parse_strings=True))
    except LrgsegError as exc:
        raise LrgsegError(f"lrgseg PDAL stage: {exc} (or 'field')") from None
    outs[field] = np.ascontiguousarray(segmenter.segment(cloud_from_dimensions(ins)), dtype=np.int32)
    return True
