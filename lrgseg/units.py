"""Lengths as the user's file means them: every length lrgseg reads or prints is in the file's units."""

from __future__ import annotations

SYMBOLS = {"metre": "m", "foot": "ft", "US survey foot": "US ft", "degree": "deg"}


def length(value: float, unit: str | None) -> str:
    """``2 ft``, ``0.05 m``; ``0.3 (file units)`` when the file does not say its unit."""
    if unit is None:
        return f"{value:g} (file units)"
    return f"{value:g} {SYMBOLS.get(unit, unit)}"


def symbol(unit: str | None) -> str:
    return "file units" if unit is None else SYMBOLS.get(unit, unit)
