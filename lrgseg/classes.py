"""Which points of a classified cloud (ASPRS LAS classes) take part in region growing, and how the
labels of the others are put back.

Why: ground, water or noise are not objects, and left in they are grown into a few huge segments
that swallow what stands on them. Points of an ignored class stay out of growing and get -1; the
ground (class 2) is left out too and comes back as one instance of its own (``ground_instance``, on
by default wherever a cloud has classified ground, and estimated on outdoor scans without a
classification, :mod:`lrgseg.ground`): classified LiDAR is clustered above the ground,
as PDAL's and lidR's pipelines do, and a ground grown into segments is cut wherever the growing
happens to stop, so tiles of a merge could never reproduce it. Withheld points (the LAS flag that
says "do not use") and noise (classes 7 and 18) are left out by default, as PDAL and lidR readers do.
"""

from __future__ import annotations

import warnings
from collections.abc import Iterable

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import InputError, LrgsegError

GROUND = 2
NOISE = (7, 18)  #: ASPRS low noise and high noise
CLASS_FIELDS = ("classification", "Classification", "scalar_Classification")
WITHHELD_FIELDS = ("withheld", "Withheld")


def parse_classes(spec: str | Iterable[int] | None) -> tuple[int, ...]:
    """``"2,7,18"`` or ``[2, 7, 18]`` -> (2, 7, 18); ``None`` -> the default (noise); ``"none"`` or
    ``""`` -> no class."""
    if spec is None:
        return NOISE
    given = spec
    if isinstance(spec, str):
        if spec.strip().lower() in ("", "none"):
            return ()
        spec = [part for part in spec.split(",") if part.strip()]
    try:
        values = tuple(sorted({int(str(part).strip()) for part in spec}))
    except (TypeError, ValueError):
        raise LrgsegError(
            f"ignore_classes {given!r}: give class numbers separated by commas, e.g. 2,7,18", param="ignore_classes"
        ) from None
    bad = [v for v in values if not 0 <= v <= 255]
    if bad:
        raise LrgsegError(f"ignore_classes {spec!r}: classes are 0..255, not {bad[0]}", param="ignore_classes")
    return values


def _field(cloud: PointCloud, names: tuple[str, ...]) -> np.ndarray | None:
    return next((np.asarray(cloud.fields[n]) for n in names if n in cloud.fields), None)


def selection(
    cloud: PointCloud,
    ignore_classes: tuple[int, ...] = NOISE,
    ground_instance: bool | None = None,
    *,
    required: bool = False,
) -> tuple[np.ndarray | None, np.ndarray | None]:
    """(points that take part in growing, ground points given one instance); ``None`` for "all" and
    "none". ``ground_instance`` None: the ground is one instance unless its class is ignored, False:
    it is grown like any class. ``required``: refuse a cloud without a classification (the user asked
    for classes)."""
    classes = _field(cloud, CLASS_FIELDS)
    withheld = _field(cloud, WITHHELD_FIELDS)
    if classes is None and required:
        name = str(cloud.path) if cloud.path is not None else "input cloud"
        raise LrgsegError(f"{name}: has no classification field, so --ignore-classes cannot apply")
    withheld = np.zeros(len(cloud), bool) if withheld is None else withheld.astype(bool)
    out = withheld.copy()
    if classes is not None and ignore_classes:
        out |= np.isin(classes, ignore_classes)
    ground = None
    if ground_instance is None:
        ground_instance = GROUND not in ignore_classes
    if classes is not None and ground_instance:
        ground = (classes == GROUND) & ~withheld
        out |= ground
        ground = ground if ground.any() else None
    return (~out if out.any() else None), ground


#: classes that say nothing of the ground: 0 "never classified", 1 "unclassified" and noise
SILENT_CLASSES = (0, 1, *NOISE)


def unclassified(cloud: PointCloud) -> bool:
    """Whether the cloud's classification says nothing of its ground: there is none, or every point is
    of a :data:`SILENT_CLASSES` class, as a scanner's raw (perhaps noise-filtered) export has it."""
    classes = _field(cloud, CLASS_FIELDS)
    return classes is None or bool(np.isin(classes, SILENT_CLASSES).all())


def nothing_to_grow(name: str) -> InputError:
    """The error for a cloud whose every point is of an ignored class (or withheld) and none is ground."""
    return InputError(
        f"{name}: every point is of an ignored class (or withheld); nothing to segment", param="ignore_classes"
    )


def warn_no_ground(name: str) -> None:
    """``ground_instance=True`` asked for on a classified cloud without ground: say it did nothing."""
    warnings.warn(f"{name}: no point is of class 2 (ground), so --ground-instance does nothing", stacklevel=3)


def put_back(labels: np.ndarray, keep: np.ndarray | None, ground: np.ndarray | None, n: int) -> np.ndarray:
    """Labels for all ``n`` points: the grown ones where ``keep``, -1 elsewhere, and the ground as
    one more instance (the next id after the grown ones)."""
    out = np.full(n, -1, np.int32)
    if keep is None:
        out[:] = labels
    else:
        out[keep] = labels
    if ground is not None:
        out[ground] = int(out.max(initial=-1)) + 1
    return out
