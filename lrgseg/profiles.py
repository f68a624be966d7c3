"""``--model auto``: the network and settings for a scan, chosen from the scan's own signature.

Each bundled network is made for one kind of scan (lrgseg/models/MODEL_CARD.md), and the settings
that help one kind hurt another (docs/experiments/real-rooms.md): kNN normals on the raw points help
reconstructed rooms but hurt laser scans, whose raw density swings with the range. The signature is
what every file tells without labels: how far the scan reaches (in metres, from the file's unit) and
how evenly its points are spread. The rules were chosen on generated scenes and mOSD learn, never on
mOSD test.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from lrgseg.core.voxel import pack_keys
from lrgseg.units import symbol

#: metres per file unit for the units a LAS file may declare (None, as PLY and NPY: metres)
METRES_PER_UNIT = {None: 1.0, "metre": 1.0, "foot": 0.3048, "US survey foot": 1200 / 3937}
#: scans reaching less than this (metres, the bounding box's longest side) are close-range scans
CLOSE_RANGE_M = 3.0
#: scans reaching more than this are outdoor (or building-sized) scans
ROOM_MAX_M = 25.0
#: reconstructed rooms (fused RGB-D meshes) spread their points evenly: the coefficient of variation
#: of the point count per occupied block of DENSITY_BLOCK_M stays under this, a laser scan's is 1.2 or more
EVEN_DENSITY_CV = 1.0
DENSITY_BLOCK_M = 0.05  #: metres
#: the voxel rooms grow at (metres), the scale the network and the paper's room protocol use
ROOM_VOXEL_M = 0.1


@dataclass(frozen=True)
class ScanProfile:
    """What ``--model auto`` picked for one scan and why (``reason`` is printed on stderr)."""

    kind: str
    reason: str
    #: (name, value) of the SegmentOptions the pick sets where the user left them automatic
    settings: tuple[tuple[str, Any], ...] = ()
    #: the smallest voxel size (file units) to grow at when the voxel size is chosen automatically
    min_voxel: float | None = None


def scan_profile(
    lo: np.ndarray,
    hi: np.ndarray,
    *,
    unit: str | None,
    density_cv: float | None = None,
) -> ScanProfile:
    """The profile of a scan with bounding box ``lo``-``hi`` (file units).

    ``density_cv`` (:func:`density_variation`) is needed only for room-sized scans; None treats the
    room as laser-scanned (uneven)."""
    per_metre = METRES_PER_UNIT.get(unit, 1.0)
    reach = reach_m(lo, hi, unit)
    across = f"{reach:.3g} m across"
    if per_metre != 1.0:  # a feet file: its own unit first, the rule's metres beside it
        across = f"{reach / per_metre:,.0f} {symbol(unit)} = {across}"
    if reach < CLOSE_RANGE_M:  # rgbd leads with or without colour (mOSD learn stripped of colour too)
        return ScanProfile("close-range", f"a close-range scan ({across}): rgbd", (("model", "rgbd"),))
    if reach <= ROOM_MAX_M:
        merge = (("merge_planes", True),)
        voxel = ROOM_VOXEL_M / per_metre
        grid = f"coplanar merge, voxels of {ROOM_VOXEL_M:g} m or more"
        if density_cv is None or density_cv >= EVEN_DENSITY_CV:
            # the grid turned along the walls: all six figures up on turned laser rooms, not on
            # reconstructed ones (docs/experiments/real-rooms.md, "Rooms off the grid's axes")
            return ScanProfile(
                "room",
                f"a room-sized scan of uneven density ({across}, a laser scan): default, {grid} along the walls",
                (*merge, ("align_walls", True)),
                voxel,
            )
        return ScanProfile(
            "room",
            f"a room-sized, evenly sampled scan ({across}, an RGB-D reconstruction): rooms, {grid}",
            (("model", "rooms"), *merge),
            voxel,
        )
    if unit is None:  # a table-top in millimetres reads as a field: say what was assumed
        across += " if its unstated unit is metres"
    return ScanProfile("outdoor", f"a large scan ({across}, outdoor or building): default")


def cloud_profile(xyz: np.ndarray, *, unit: str | None) -> ScanProfile:
    """:func:`scan_profile` of finite points ``xyz`` (file units), measuring the density only for rooms."""
    lo, hi = xyz.min(axis=0), xyz.max(axis=0)
    room_sized = CLOSE_RANGE_M <= reach_m(lo, hi, unit) <= ROOM_MAX_M
    block = DENSITY_BLOCK_M / METRES_PER_UNIT.get(unit, 1.0)
    return scan_profile(lo, hi, unit=unit, density_cv=density_variation(xyz, block) if room_sized else None)


def reach_m(lo: np.ndarray, hi: np.ndarray, unit: str | None) -> float:
    """The longest side of the bounding box ``lo``-``hi`` (file units) in metres."""
    return float(np.max(np.asarray(hi, float) - np.asarray(lo, float))) * METRES_PER_UNIT.get(unit, 1.0)


def density_variation(xyz: np.ndarray, block: float) -> float:
    """The coefficient of variation of the point count per occupied cube of edge ``block``."""
    keys = np.floor((xyz - xyz.min(axis=0)) / block).astype(np.int64)
    _, counts = np.unique(pack_keys(keys), return_counts=True)  # 1-D keys: far cheaper than rows
    return float(np.std(counts) / np.mean(counts))


__all__ = ["ScanProfile", "cloud_profile", "density_variation", "reach_m", "scan_profile"]
