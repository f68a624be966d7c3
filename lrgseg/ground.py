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

import numpy as np
from scipy import ndimage

from lrgseg.profiles import METRES_PER_UNIT

CELL_M = 1.0  #: the raster's cell (metres)
SLOPE = 0.15  #: the steepest terrain (rise over run) an opening may lower without calling it an object
WINDOW_M = 18.0  #: the widest opening window (metres): the largest building footprint's half width
THRESHOLD_M = 0.2  #: how far above or below the ground model a ground point may lie (metres)
SCALAR = 1.0  #: metres of threshold added per unit of the ground model's slope (steep ground is rougher)


def estimate_ground(xyz: np.ndarray, unit: str | None = None) -> np.ndarray:
    """Which of the finite points ``xyz`` (N, 3), z up, in file units ``unit``, are ground (bool, N)."""
    per_metre = METRES_PER_UNIT.get(unit, 1.0)
    xyz = np.asarray(xyz, np.float64) * per_metre  # the filter's settings are metres
    lo = xyz[:, :2].min(axis=0)
    cells = np.floor((xyz[:, :2] - lo) / CELL_M).astype(np.int64)
    shape = tuple(cells.max(axis=0) + 1)
    lowest = np.full(shape, np.inf)
    np.minimum.at(lowest, (cells[:, 0], cells[:, 1]), xyz[:, 2])
    model = _ground_model(lowest)
    if model is None:
        return np.zeros(len(xyz), bool)
    height, slope = model
    at = ((xyz[:, :2] - lo) / CELL_M - 0.5).T  # cell centres lie at (i + 0.5) cells
    above = xyz[:, 2] - ndimage.map_coordinates(height, at, order=1, mode="nearest")
    return np.abs(above) <= THRESHOLD_M + SCALAR * ndimage.map_coordinates(slope, at, order=1, mode="nearest")


def _ground_model(lowest: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The ground's height and slope in each cell, from each cell's lowest point (inf: no point), or
    None when every cell holds an object."""
    seen = np.isfinite(lowest)
    surface = _filled(lowest, seen)
    objects = np.zeros(lowest.shape, bool)
    for radius in range(1, int(round(WINDOW_M / CELL_M)) + 1):
        size = 2 * radius + 1
        opened = ndimage.maximum_filter(ndimage.minimum_filter(surface, size=size), size=size)
        objects |= surface - opened > SLOPE * radius * CELL_M
        surface = opened
    ground = seen & ~objects
    if not ground.any():
        return None
    height = _filled(lowest, ground)
    slope = np.hypot(*np.gradient(height, CELL_M)) if min(lowest.shape) > 1 else np.zeros(lowest.shape)
    return height, slope


def _filled(values: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``values`` with every cell that is not ``known`` given its nearest known cell's value."""
    nearest = ndimage.distance_transform_edt(~known, return_distances=False, return_indices=True)
    return np.where(known, values, 0.0)[tuple(nearest)]


__all__ = ["estimate_ground"]
