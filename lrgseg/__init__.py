"""lrgseg: class-agnostic instance segmentation of point clouds by learned region growing.

The API reads like the libraries it sits beside::

    import lrgseg
    cloud = lrgseg.read("scan.laz")                  # PointCloud: float64 xyz, colour, every field
    labels = lrgseg.segment(cloud)                   # int32 per point, -1 = none, instances 0..K-1
    lrgseg.write(cloud, "scan.lrgseg.laz", labels=labels)
    lrgseg.evaluate(cloud.fields["gt"], labels, xyz=cloud.xyz, voxel_size=0.1)

    segmenter = lrgseg.Segmenter(model="rgbd", voxel_size=0.005)   # load the network once ...
    for path in paths:                                              # ... and reuse it
        labels = segmenter.segment(lrgseg.read(path))

Heavy modules (torch, the network) load only when a function needs them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.2.0"
__all__ = ["PointCloud", "SegmentOptions", "Segmenter", "__version__", "evaluate", "read", "segment", "write"]

if TYPE_CHECKING:  # pragma: no cover
    from lrgseg.cloud import PointCloud
    from lrgseg.evaluation.scores import evaluate
    from lrgseg.io import read, write
    from lrgseg.pipeline import Segmenter, SegmentOptions, segment

_LAZY = {
    "PointCloud": "lrgseg.cloud",
    "read": "lrgseg.io",
    "write": "lrgseg.io",
    "segment": "lrgseg.pipeline",
    "Segmenter": "lrgseg.pipeline",
    "SegmentOptions": "lrgseg.pipeline",
    "evaluate": "lrgseg.evaluation.scores",
}


#: submodules the documentation names as ``lrgseg.NAME`` (imported on first use, as SciPy's are)
_SUBMODULES = ("integrations", "open3d_filter")


def __getattr__(name: str):
    from importlib import import_module

    if name in _LAZY:
        return getattr(import_module(_LAZY[name]), name)
    if name in _SUBMODULES:
        return import_module(f"lrgseg.{name}")
    raise AttributeError(f"module 'lrgseg' has no attribute {name!r}")


def __dir__() -> list[str]:
    """The lazy names too, so that tab completion and ``dir(lrgseg)`` show the API."""
    return sorted({*globals(), *__all__})
