"""Lengths as the user's file means them: every length lrgseg reads or prints is in the file's units."""

from __future__ import annotations

import warnings

SYMBOLS = {"metre": "m", "foot": "ft", "US survey foot": "US ft", "degree": "deg"}


def length(value: float, unit: str | None) -> str:
    """``2 ft``, ``0.05 m``; ``0.3 (file units)`` when the file does not say its unit."""
    if unit is None:
        return f"{value:g} (file units)"
    return f"{value:g} {SYMBOLS.get(unit, unit)}"


def symbol(unit: str | None) -> str:
    return "file units" if unit is None else SYMBOLS.get(unit, unit)


def warn_degrees(name: str, unit: str | None) -> None:
    """Warn where a file's CRS says degrees (geographic): voxels are cubes of one length, and a degree
    of longitude is neither a degree of latitude nor a metre of height. Only a warning: such a CRS is
    often a wrong label on local coordinates."""
    if unit == "degree":
        warnings.warn(
            f"{name}: its CRS gives longitude and latitude in degrees, but lrgseg takes x, y and z in one "
            "unit; if they really are degrees, reproject it to metres or feet first (e.g. PDAL's "
            "filters.reprojection)",
            stacklevel=3,
        )
