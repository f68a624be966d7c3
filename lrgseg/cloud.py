"""The in-memory point cloud that every reader returns and every writer takes.

Coordinates are float64 and absolute; everything that computes on them works on
``xyz - origin`` so that a tile at 5,000,000 m northing loses no precision.
The reader's format-specific payload (``source``) lets the writer of the same
format reproduce the input bit for bit and only add the label field.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from lrgseg.errors import InputError


@dataclass
class PointCloud:
    """Points with optional colour and intensity, all original fields, and what a writer needs.

    Attributes
    ----------
    xyz : (N, 3) float64, absolute coordinates in the file's units.
    colors : (N, 3) float32 in [0, 1], or None when the file has no colour.
    intensity : (N,) float32 in [0, 1] (scaled by the field's integer range or its maximum), or None.
    fields : every per-point field of the file by name, as read (dtype kept), coordinates included.
    source : the reader's own payload (``laspy.LasData``, ``plyfile.PlyData``, ...) for exact round trips.
    format : short format name: "las", "ply", "npy", "npz", "txt".
    path : the file it was read from, if any.
    crs : a human-readable coordinate reference system description, if the file carries one.
    no_data : per field, the value its file declares as "no data" (LAS extra-bytes no_data).
    """

    xyz: np.ndarray
    colors: np.ndarray | None = None
    intensity: np.ndarray | None = None
    fields: dict[str, np.ndarray] = field(default_factory=dict)
    source: Any = None
    format: str = ""
    path: Path | None = None
    crs: str | None = None
    no_data: dict[str, float] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.xyz = np.asarray(self.xyz, dtype=np.float64).reshape(-1, 3)
        n = len(self.xyz)
        if self.colors is not None:
            self.colors = np.asarray(self.colors, dtype=np.float32).reshape(n, 3)
        if self.intensity is not None:
            self.intensity = np.asarray(self.intensity, dtype=np.float32).reshape(n)

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def origin(self) -> np.ndarray:
        """A float64 point near the data (the bounding-box minimum, floored) to recentre on."""
        if len(self.xyz) == 0:
            return np.zeros(3)
        finite = self.xyz[np.isfinite(self.xyz).all(axis=1)]
        return np.floor(finite.min(axis=0)) if len(finite) else np.zeros(3)

    def local_xyz(self) -> np.ndarray:
        """Coordinates relative to :attr:`origin`, still float64 (cast to float32 only after this)."""
        return self.xyz - self.origin

    def require_field(self, name: str) -> np.ndarray:
        """The per-point field ``name``; a clear error naming the fields there are when it is absent."""
        if name not in self.fields:
            where = f"{self.path.name}: " if self.path is not None else ""
            raise InputError(f"{where}no field {name!r} (fields: {', '.join(self.fields) or 'none'})")
        return np.asarray(self.fields[name])

    def finite_mask(self) -> np.ndarray:
        """True for points whose three coordinates are finite."""
        return np.isfinite(self.xyz).all(axis=1)

    def labels(self, name: str) -> np.ndarray:
        """Field ``name`` as int64 instance labels, its declared no_data and non-finite values -1."""
        return as_labels(self.require_field(name), f"field {name!r}", self.no_data.get(name))

    @classmethod
    def from_arrays(
        cls,
        xyz: np.ndarray,
        colors: np.ndarray | None = None,
        intensity: np.ndarray | None = None,
        **fields: np.ndarray,
    ) -> PointCloud:
        """Build a cloud from numpy arrays (colours in [0, 1] floats or 0-255 integers)."""
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        if colors is not None:
            colors = np.asarray(colors)
            if np.issubdtype(colors.dtype, np.integer):
                colors = colors.astype(np.float32) / (65535.0 if colors.max(initial=0) > 255 else 255.0)
        all_fields = {"x": xyz[:, 0], "y": xyz[:, 1], "z": xyz[:, 2]}
        all_fields.update({k: np.asarray(v) for k, v in fields.items()})
        return cls(xyz=xyz, colors=colors, intensity=intensity, fields=all_fields)


def as_labels(values: np.ndarray, what: str = "labels", no_data: float | None = None) -> np.ndarray:
    """Integer labels as int64: ``no_data`` and non-finite values become -1 (no instance), with a
    warning that says how many; float fields are accepted when the rest are whole numbers."""
    values = np.asarray(values).ravel()
    missing = np.zeros(values.shape, bool)
    if no_data is not None and no_data != -1:
        missing |= values == no_data
    if values.dtype.kind == "f":
        missing |= ~np.isfinite(values)
    if missing.any():
        warnings.warn(
            f"{what}: {int(missing.sum()):,} points with "
            f"{'no_data ' + format(no_data, 'g') + ' or ' if no_data is not None else ''}"
            "non-finite values are taken as -1 (no instance)",
            stacklevel=3,
        )
        values = np.where(missing, -1, values)
    if np.issubdtype(values.dtype, np.integer):
        return values.astype(np.int64, copy=False)
    if np.issubdtype(values.dtype, np.floating) or values.dtype == bool:
        as_int = values.astype(np.int64)
        if not np.all(as_int == values):
            raise InputError(f"{what} labels must be whole numbers")
        return as_int
    raise InputError(f"{what} labels must be integers, not {values.dtype}")
