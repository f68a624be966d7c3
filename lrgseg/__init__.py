"""lrgseg: class-agnostic instance segmentation of point clouds by learned region growing.

The API reads like the libraries it sits beside::

    import lrgseg
    cloud = lrgseg.read("scan.laz")                  # PointCloud: float64 xyz, colour, every field
    labels = lrgseg.segment(cloud)                   # int32 per point, -1 = none, instances 0..K-1
    lrgseg.write(cloud, "scan.lrgseg.laz", labels=labels)
    lrgseg.evaluate(cloud.fields["gt"], labels, xyz=cloud.xyz, voxel_size=0.1)

Heavy modules (torch, the network) load only when a function needs them.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

__version__ = "0.1.0"
__all__ = ["PointCloud", "__version__", "evaluate", "read", "segment", "write"]

if TYPE_CHECKING:  # pragma: no cover
    from .api import evaluate, segment
    from .cloud import PointCloud
    from .io import read, write

_LAZY = {"PointCloud": ("cloud", "PointCloud"), "read": ("io", "read"), "write": ("io", "write"),
         "segment": ("api", "segment"), "evaluate": ("api", "evaluate")}


def __getattr__(name: str):
    if name in _LAZY:
        from importlib import import_module

        module, attr = _LAZY[name]
        return getattr(import_module(f".{module}", __name__), attr)
    raise AttributeError(f"module 'lrgseg' has no attribute {name!r}")
