"""The ground of a scan that has no classification, estimated, so that it can be one instance as the
classified ground is (:mod:`lrgseg.classes`).

Why: a grown ground is cut into pieces wherever growing happens to stop, and those pieces swallow
or split what stands on them; clustering above the ground is what PDAL and lidR pipelines do once a
ground filter has run. The filter is a simple morphological one (SMRF: Pingel, Clarke and McBride
2013, PDAL's ``filters.smrf``) with square windows: the lowest point of each 1 m cell, opened with
windows growing to 18 m; cells that an opening lowers by more than the slope allows hold objects,
the ground model is interpolated over them, and a point is ground when it lies within 0.2 m (plus
the model's local slope) of it. Measured in docs/lidar.md.
"""

from __future__ import annotations

import math
import warnings

import numpy as np
from scipy import ndimage

from lrgseg.profiles import METRES_PER_UNIT

CELL_M = 1.0  #: the raster's cell (metres)
SLOPE = 0.15  #: the steepest terrain (rise over run) an opening may lower without calling it an object
WINDOW_M = 18.0  #: the widest opening window (metres): the largest building footprint's half width
THRESHOLD_M = 0.2  #: how far above or below the ground model a ground point may lie (metres)
SCALAR = 1.0  #: metres of threshold added per unit of the ground model's slope (steep ground is rougher)
#: the raster may hold at most this many cells per point (+ MIN_CELLS): a stray point kilometres
#: away would otherwise make it mostly empty and too large for the memory
CELLS_PER_POINT = 20
MIN_CELLS = 4_000_000


def _raster_shape(lo: np.ndarray, hi: np.ndarray, per_metre: float) -> tuple[int, int]:
    """The ground filter's raster over the bounds ``lo``-``hi`` (file units of ``per_metre`` metres)."""
    extent = np.maximum((np.asarray(hi, np.float64)[:2] - np.asarray(lo, np.float64)[:2]) * per_metre, 0) / CELL_M
    return tuple(int(n) for n in np.floor(extent) + 1)


def fits_raster(lo: np.ndarray, hi: np.ndarray, unit: str | None, points: int) -> bool:
    """Whether ``points`` spread over ``lo``-``hi`` are dense enough for the raster (see :data:`CELLS_PER_POINT`)."""
    return math.prod(_raster_shape(lo, hi, METRES_PER_UNIT.get(unit, 1.0))) <= MIN_CELLS + CELLS_PER_POINT * points


def warn_too_sparse(name: str) -> None:
    warnings.warn(
        f"{name}: its points are spread too thinly for the ground filter's 1 m raster (a stray point far "
        "away?), so its ground is grown; remove the strays or classify the ground first",
        stacklevel=3,
    )


class GroundModel:
    """The ground's height and slope on a raster of :data:`CELL_M` cells over the bounds ``lo``-``hi``
    (file units ``unit``): fed each point's height, cell by cell (:meth:`add`, all at once or chunk by
    chunk, so that a streamed merge gets the model a one-pass run gets), then :meth:`fit`, it tells
    which points are ground (:meth:`is_ground`)."""

    def __init__(self, lo: np.ndarray, hi: np.ndarray, unit: str | None = None):
        self.per_metre = METRES_PER_UNIT.get(unit, 1.0)  # the filter's settings are metres
        self.lo = np.asarray(lo, np.float64)[:2] * self.per_metre
        self.lowest = np.full(_raster_shape(lo, hi, self.per_metre), np.inf)
        self.height: np.ndarray | None = None
        self.slope: np.ndarray | None = None

    def _cells(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        cells = np.floor((np.asarray(xyz[:, :2], np.float64) * self.per_metre - self.lo) / CELL_M).astype(np.int64)
        return tuple(np.clip(cells[:, a], 0, self.lowest.shape[a] - 1) for a in (0, 1))

    def add(self, xyz: np.ndarray) -> None:
        """Take finite points ``xyz`` (N, 3) into each cell's lowest height."""
        np.minimum.at(self.lowest, self._cells(xyz), np.asarray(xyz[:, 2], np.float64) * self.per_metre)

    def fit(self) -> GroundModel:
        """Open the lowest heights with growing windows, mark the cells an opening lowers by more than
        the slope allows as objects, and interpolate the ground over them."""
        seen = np.isfinite(self.lowest)
        if not seen.any():
            return self
        surface = _filled(self.lowest, seen)
        objects = np.zeros(self.lowest.shape, bool)
        for radius in range(1, int(round(WINDOW_M / CELL_M)) + 1):
            size = 2 * radius + 1
            opened = ndimage.maximum_filter(ndimage.minimum_filter(surface, size=size), size=size)
            objects |= surface - opened > SLOPE * radius * CELL_M
            surface = opened
        ground = seen & ~objects
        if ground.any():
            self.height = _filled(self.lowest, ground)
            flat = min(self.height.shape) < 2
            self.slope = np.zeros(self.height.shape) if flat else np.hypot(*np.gradient(self.height, CELL_M))
        return self

    def is_ground(self, xyz: np.ndarray) -> np.ndarray:
        """Which of the finite points ``xyz`` (N, 3) lie within the threshold of the fitted ground (bool, N)."""
        if self.height is None:
            return np.zeros(len(xyz), bool)
        at = ((np.asarray(xyz[:, :2], np.float64) * self.per_metre - self.lo) / CELL_M - 0.5).T  # cell centres
        above = np.asarray(xyz[:, 2], np.float64) * self.per_metre
        above -= ndimage.map_coordinates(self.height, at, order=1, mode="nearest")
        return np.abs(above) <= THRESHOLD_M + SCALAR * ndimage.map_coordinates(self.slope, at, order=1, mode="nearest")


def estimate_ground(xyz: np.ndarray, unit: str | None = None, *, bounds: np.ndarray | None = None) -> np.ndarray:
    """Which of the finite points ``xyz`` (N, 3), z up, in file units ``unit``, are ground (bool, N).
    ``bounds`` (2, 3): the raster's extent, when other points than these set it (default: theirs)."""
    xyz = np.asarray(xyz, np.float64)
    lo, hi = (xyz.min(axis=0), xyz.max(axis=0)) if bounds is None else bounds
    model = GroundModel(lo, hi, unit)
    model.add(xyz)
    return model.fit().is_ground(xyz)


def _filled(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``values`` with every cell that is not ``known`` given its nearest known cell's value."""
    nearest = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
    return np.where(known, values, 0.0)[tuple(nearest)]


__all__ = ["GroundModel", "estimate_ground", "fits_raster", "warn_too_sparse"]
