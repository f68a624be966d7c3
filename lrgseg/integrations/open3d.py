"""lrgseg as an Open3D operation: segment an Open3D point cloud the way ``cluster_dbscan`` clusters it.

Open3D has no plugin mechanism for geometry operations, so "an Open3D filter" means the same call
shape and return types as ``PointCloud.cluster_dbscan``: int32 labels with ``-1`` for points in no
instance, a numpy array for a legacy ``open3d.geometry.PointCloud`` and an Int32 ``open3d.core.Tensor``
on the cloud's device for a tensor ``open3d.t.geometry.PointCloud``.

The cloud is converted to :class:`lrgseg.cloud.PointCloud` with the colour and intensity scaling of
lrgseg's own readers and handed to a :class:`lrgseg.Segmenter`, so the labels equal those of
``lrgseg segment`` on a file with the same points. Open3D stays an optional dependency: it is imported
only when one of these functions runs.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.evaluation.preview import GREY, palette
from lrgseg.io.common import normalize_colors, normalize_intensity
from lrgseg.optional import optional_import
from lrgseg.pipeline import Segmenter


def _open3d() -> Any:
    return optional_import("open3d", "open3d", "the Open3D integration")


def _kind(pcd: Any) -> str:
    """'legacy' or 'tensor'; anything else is a usage error."""
    o3d = _open3d()
    if isinstance(pcd, o3d.t.geometry.PointCloud):
        return "tensor"
    if isinstance(pcd, o3d.geometry.PointCloud):
        return "legacy"
    raise LrgsegError(
        f"expected an open3d.geometry.PointCloud or open3d.t.geometry.PointCloud, got {type(pcd).__name__}"
    )


def _tensor_numpy(tensor: Any) -> np.ndarray:
    """A numpy copy of an Open3D tensor on any device."""
    return np.array(tensor.cpu().numpy())


def from_open3d(pcd: Any) -> PointCloud:
    """Convert a legacy or tensor Open3D cloud to an lrgseg :class:`PointCloud`.

    Colours (uint8, uint16 or float) and a tensor cloud's ``intensity`` attribute are normalised to
    [0, 1] exactly as lrgseg's file readers do. Every other attribute (normals, labels, ...) is kept
    in ``fields``, (N,1) attributes as 1-D columns.
    """
    if _kind(pcd) == "legacy":
        xyz = np.asarray(pcd.points, dtype=np.float64)
        colors = normalize_colors(np.asarray(pcd.colors)) if pcd.has_colors() else None
        extra = {"normals": np.asarray(pcd.normals, dtype=np.float64)} if pcd.has_normals() else {}
        return PointCloud.from_arrays(xyz, colors=colors, **extra)

    attrs = {key: _tensor_numpy(pcd.point[key]) for key in pcd.point}
    # an empty tensor cloud has no positions attribute at all: it is a cloud of no points
    xyz = attrs.pop("positions", np.zeros((0, 3))).astype(np.float64)
    n = len(xyz)
    attrs = {k: (v.reshape(n) if v.ndim == 2 and v.shape[1] == 1 else v) for k, v in attrs.items()}
    colors = normalize_colors(attrs.pop("colors")) if "colors" in attrs else None
    intensity = normalize_intensity(attrs.pop("intensity")) if "intensity" in attrs else None
    return PointCloud.from_arrays(xyz, colors=colors, intensity=intensity, **attrs)


def to_open3d(cloud: PointCloud, labels: np.ndarray | None = None, tensor: bool = True) -> Any:
    """Convert an lrgseg :class:`PointCloud` to an Open3D cloud, optionally with its instance labels.

    The tensor cloud keeps float64 positions (float32 would cost centimetres at UTM coordinates),
    colours as Float32 in [0, 1], intensity and the labels as (N,1) attributes (``instance``), which
    ``open3d.t.io.write_point_cloud`` writes to PLY. Legacy clouds cannot carry labels: pass
    ``tensor=False`` without labels, or colour them with :func:`colorize_instances`.
    """
    o3d = _open3d()
    if not tensor:
        if labels is not None:
            raise LrgsegError(
                "a legacy open3d.geometry.PointCloud cannot carry labels: use tensor=True or colorize_instances()"
            )
        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.xyz))
        if cloud.colors is not None:
            pcd.colors = o3d.utility.Vector3dVector(cloud.colors.astype(np.float64))
        return pcd
    pcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.ascontiguousarray(cloud.xyz, dtype=np.float64)))
    if cloud.colors is not None:
        pcd.point["colors"] = o3d.core.Tensor(np.ascontiguousarray(cloud.colors, dtype=np.float32))
    if cloud.intensity is not None:
        pcd.point["intensity"] = o3d.core.Tensor(cloud.intensity.reshape(-1, 1).astype(np.float32))
    if labels is not None:
        add_instance_attribute(pcd, labels)
    return pcd


def segment_point_cloud(
    pcd: Any, voxel_size: float | None = None, *, print_progress: bool = False, **options: Any
) -> Any:
    """Instance labels for every point of an Open3D cloud, shaped like ``cluster_dbscan``'s result.

    ``voxel_size`` comes first, as ``cluster_dbscan(eps, min_points)`` takes its own; every other
    setting of :class:`lrgseg.SegmentOptions` (``model``, ``search``, ``min_points``, ``tile_size``,
    ...) is a keyword, refused by name when unknown.  ``print_progress`` is Open3D's spelling of a
    progress bar.  Returns int32 labels (``-1`` = no instance, instances ``0..K-1``): a numpy array
    (N,) for a legacy cloud, an Int32 ``open3d.core.Tensor`` (N,) on the cloud's device for a tensor
    cloud.  The tensor cloud itself is not modified; store the result with
    :func:`add_instance_attribute`.
    """
    kind = _kind(pcd)
    segmenter = Segmenter(voxel_size=voxel_size, **options)
    labels = np.ascontiguousarray(segmenter.segment(from_open3d(pcd), progress=print_progress), dtype=np.int32)
    if kind == "legacy":
        return labels
    o3d = _open3d()
    return o3d.core.Tensor(labels, dtype=o3d.core.int32, device=pcd.device)


def _labels_numpy(labels: Any, n: int) -> np.ndarray:
    labels = _tensor_numpy(labels) if hasattr(labels, "cpu") and hasattr(labels, "numpy") else np.asarray(labels)
    labels = labels.reshape(-1)
    if len(labels) != n:
        raise LrgsegError(f"got {len(labels)} labels for a cloud of {n} points")
    if labels.dtype.kind not in "iu":
        raise LrgsegError(f"labels must be integers, got {labels.dtype}")
    return labels.astype(np.int32)


def add_instance_attribute(tpcd: Any, labels: Any, key: str = "instance", *, replace: bool = False) -> Any:
    """Store labels in a tensor cloud as an (N,1) Int32 attribute, the shape Open3D's PLY writer keeps.

    Returns the same cloud, so ``o3d.t.io.write_point_cloud(path, add_instance_attribute(pcd, labels))``
    writes a PLY whose int ``instance`` vertex property lrgseg and Open3D read back (for CloudCompare,
    name it ``scalar_instance``: see ``plugins/cloudcompare/README.md``).  An attribute of that name
    (a ground truth, often) is replaced only with ``replace=True``, as ``lrgseg segment`` asks ``--force``.
    """
    if _kind(tpcd) != "tensor":
        raise LrgsegError(
            "legacy Open3D clouds cannot carry attributes: convert with "
            "open3d.t.geometry.PointCloud.from_legacy(pcd) first"
        )
    if key in ("positions", "colors", "normals") or (key in tpcd.point and not replace):
        raise LrgsegError(
            f"the cloud already has an attribute {key!r}; name another key"
            + ("" if key in ("positions", "colors", "normals") else " or pass replace=True")
        )
    o3d = _open3d()
    values = _labels_numpy(labels, len(tpcd.point["positions"])).reshape(-1, 1)
    tpcd.point[key] = o3d.core.Tensor(values, dtype=o3d.core.int32, device=tpcd.device)
    return tpcd


def instance_colors(labels: np.ndarray) -> np.ndarray:
    """(N,3) float colours in [0, 1]: instance ``k`` gets slot ``k`` of lrgseg's preview palette, -1 grey.

    The same palette as ``lrgseg.evaluation.preview``, so a cloud painted here and a preview PNG agree.
    """
    labels = np.asarray(labels).reshape(-1)
    rgb = np.tile(np.asarray(GREY, dtype=np.float64), (len(labels), 1))
    valid = labels >= 0
    if valid.any():
        rgb[valid] = palette(int(labels[valid].max()) + 1)[labels[valid]]
    return rgb


def colorize_instances(pcd: Any, labels: Any) -> Any:
    """Paint each instance in its own colour (``-1`` grey), in place, like Open3D's DBSCAN tutorial.

    Overwrites the cloud's colours (legacy ``pcd.colors`` or tensor ``pcd.point["colors"]``, Float32 on
    the cloud's device) and returns the cloud.
    """
    kind = _kind(pcd)
    o3d = _open3d()
    n = len(pcd.points) if kind == "legacy" else len(pcd.point["positions"])
    rgb = instance_colors(_labels_numpy(labels, n))
    if kind == "legacy":
        pcd.colors = o3d.utility.Vector3dVector(rgb)
    else:
        pcd.point["colors"] = o3d.core.Tensor(rgb.astype(np.float32), device=pcd.device)
    return pcd
