"""Per-instance results of a labelling: a table (``lrgseg stats``) and one cloud per instance
(``lrgseg split``), in the file's own units.

The table follows lidR's ``crown_metrics`` and PDAL's ``filters.groupby`` habits: one row per
instance id (``-1``, no instance, has no row), with its point count, bounding box, centroid, height
(z extent), main normal (the normal of the instance's best-fit plane, pointing up; its least
principal axis) and the majority ASPRS class where the cloud has a classification.
"""

from __future__ import annotations

import numpy as np

from lrgseg.classes import CLASS_FIELDS
from lrgseg.cloud import PointCloud

COLUMNS = (
    "instance",
    "points",
    "min_x",
    "min_y",
    "min_z",
    "max_x",
    "max_y",
    "max_z",
    "centroid_x",
    "centroid_y",
    "centroid_z",
    "height",
    "normal_x",
    "normal_y",
    "normal_z",
    "class_majority",
)


def groups(labels: np.ndarray, largest: int | None = None) -> list[tuple[int, np.ndarray]]:
    """(instance id, point indices) for every instance, by id; the ``largest`` biggest only, by size."""
    labels = np.asarray(labels).ravel()
    valid = np.flatnonzero(labels >= 0)
    order = valid[np.argsort(labels[valid], kind="stable")]
    ids, starts = np.unique(labels[order], return_index=True)
    out = list(zip(ids.tolist(), np.split(order, starts[1:]))) if len(ids) else []
    if largest is not None:
        out = sorted(out, key=lambda g: (-len(g[1]), g[0]))[:largest]
    return out


def main_normal(xyz: np.ndarray) -> np.ndarray:
    """Unit normal of the best-fit plane of ``xyz`` (NaN for fewer than 3 points), z >= 0."""
    if len(xyz) < 3:
        return np.full(3, np.nan)
    centred = xyz - xyz.mean(axis=0)
    _, vectors = np.linalg.eigh(centred.T @ centred)
    normal = vectors[:, 0]
    return -normal if normal[2] < 0 else normal


def _number(value):
    """JSON/CSV-friendly: NaN -> None, floats to 6 decimals (finer than any LAS scale in use)."""
    if isinstance(value, float):
        return round(value, 6) if np.isfinite(value) else None
    return value


def table(cloud: PointCloud, labels: np.ndarray) -> list[dict]:
    """One row per instance (see :data:`COLUMNS`); coordinates in the file's units."""
    classes = next((np.asarray(cloud.fields[n]) for n in CLASS_FIELDS if n in cloud.fields), None)
    rows = []
    for ident, index in groups(labels):
        xyz = cloud.xyz[index]
        xyz = xyz[np.isfinite(xyz).all(axis=1)]
        lo, hi = (xyz.min(axis=0), xyz.max(axis=0)) if len(xyz) else (np.full(3, np.nan),) * 2
        centroid = xyz.mean(axis=0) if len(xyz) else np.full(3, np.nan)
        normal = main_normal(xyz)
        row = {"instance": ident, "points": len(index)}
        for k, axis in enumerate("xyz"):
            row[f"min_{axis}"], row[f"max_{axis}"] = float(lo[k]), float(hi[k])
        for k, axis in enumerate("xyz"):
            row[f"centroid_{axis}"] = float(centroid[k])
        row["height"] = float(hi[2] - lo[2])
        for k, axis in enumerate("xyz"):
            row[f"normal_{axis}"] = float(normal[k])
        if classes is not None:
            values, counts = np.unique(classes[index], return_counts=True)
            row["class_majority"] = int(values[np.argmax(counts)])
        else:
            row["class_majority"] = None
        rows.append({name: _number(row[name]) for name in COLUMNS})
    return rows
