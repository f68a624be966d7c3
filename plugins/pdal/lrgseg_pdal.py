"""lrgseg as a PDAL ``filters.python`` stage: instance labels in a PDAL dimension (``ClusterID`` by default).

PDAL calls ``lrgseg_filter(ins, outs)`` once per point view with ``ins`` = one numpy array per
dimension (``X``/``Y``/``Z`` float64, ``Red``/``Green``/``Blue``/``Intensity`` uint16,
``Classification`` uint8, ...). The stage reads its options from the ``pdalargs`` global that PDAL
injects from the pipeline's ``pdalargs`` (a JSON object, or PDAL's documented form: a JSON string):
every setting of :class:`lrgseg.SegmentOptions` (e.g. ``voxel_size``, ``model``, ``ignore_classes``,
``ground_instance``, ``tile_size``), plus ``field``. It writes labels (``-1`` = no instance) to
``outs[field]`` in the type the dimension was registered with: ``int64``, as PDAL's own
``filters.dbscan`` registers ``ClusterID`` (``Signed64``). Declare it in the same stage with
``"add_dimension": "ClusterID=int64"`` and write it with ``writers.las`` ``"extra_dims": "ClusterID=int64"``;
see ``pipeline.json`` and ``README.md`` next to this file.

Colour and intensity are interpreted like ``lrgseg segment`` interprets the same LAS file (all-zero
colour or intensity means "none"), and classes are left out as ``lrgseg segment`` leaves them out
(noise and withheld points by default), so the labels equal the command line's.
"""

from __future__ import annotations

import json

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.io import las
from lrgseg.io.common import normalize_colors, normalize_intensity
from lrgseg.pipeline import OPTION_NAMES, Segmenter, SegmentOptions

# PDAL replaces this with the stage's "pdalargs" before calling the function.
pdalargs: dict | str = {}

#: the pdalargs the stage takes: every segmentation setting, and the output dimension's name
OPTIONS = (*OPTION_NAMES, "field")
#: PDAL's type for cluster labels (filters.dbscan's ClusterID is Signed64)
LABEL_TYPE = np.int64


def options(args: dict | str | None) -> dict:
    """``pdalargs`` as a dictionary: PDAL passes the JSON object; a JSON string is decoded here too."""
    if isinstance(args, str):
        try:
            args = json.loads(args) if args.strip() else {}
        except ValueError as exc:
            raise LrgsegError(f"lrgseg PDAL stage: pdalargs is not valid JSON ({exc})") from None
    return dict(args or {})


def cloud_from_dimensions(ins: dict[str, np.ndarray]) -> PointCloud:
    """An lrgseg cloud from PDAL's per-dimension arrays (colour, intensity scaled as the LAS reader does;
    Classification and Withheld kept for the class options)."""
    missing = [d for d in ("X", "Y", "Z") if d not in ins]
    if missing:
        raise LrgsegError(f"lrgseg PDAL stage: the point view has no {'/'.join(missing)} dimension")
    xyz = np.stack([np.asarray(ins[d], dtype=np.float64) for d in ("X", "Y", "Z")], axis=1)
    colors = None
    if all(d in ins for d in ("Red", "Green", "Blue")):
        rgb = np.stack([ins["Red"], ins["Green"], ins["Blue"]], axis=1)
        colors = normalize_colors(rgb) if rgb.any() else None
    intensity = ins.get("Intensity")
    intensity = normalize_intensity(intensity) if intensity is not None and intensity.any() else None
    fields = {d: np.asarray(ins[d]) for d in ("Classification", "Withheld") if d in ins}
    return PointCloud.from_arrays(xyz, colors=colors, intensity=intensity, **fields)


def lrgseg_filter(ins: dict[str, np.ndarray], outs: dict[str, np.ndarray]) -> bool:
    """PDAL entry point: segment the view and put instance labels in ``outs[field]``."""
    args = options(pdalargs)
    field = str(args.pop("field", "ClusterID"))
    if unknown := sorted(set(args) - set(OPTIONS)):
        named = ", ".join(map(repr, unknown))
        raise LrgsegError(f"lrgseg PDAL stage: unknown option {named}; the stage takes {', '.join(OPTIONS)}")
    if las.is_standard_name(field):  # X, Red, GpsTime, Classification: PDAL would overwrite it
        raise LrgsegError(f"lrgseg PDAL stage: field {field!r} is a standard dimension; name another, e.g. ClusterID")
    try:
        segmenter = Segmenter(SegmentOptions.from_mapping(args, parse_strings=True))
    except LrgsegError as exc:
        raise LrgsegError(f"lrgseg PDAL stage: {exc}") from None
    labels = segmenter.segment(cloud_from_dimensions(ins))
    dtype = ins[field].dtype if field in ins else np.dtype(LABEL_TYPE)  # the type add_dimension registered
    outs[field] = np.ascontiguousarray(labels, dtype=dtype)
    return True
