"""Segment an Open3D point cloud with lrgseg, colour it by instance and render a PNG, headless.

    python examples/open3d_segment_and_view.py examples/sample_tabletop.ply -o instances.png \
        --labels-out sample.instances.ply

The cloud is read with Open3D's tensor reader (any format Open3D reads: PLY, PCD, XYZ, PTS, ...),
segmented with :func:`lrgseg.open3d_filter.segment_point_cloud` (labels as an Int32 tensor, ``-1`` =
no instance, like ``cluster_dbscan``) and, with ``--labels-out``, written by Open3D itself with an
``instance`` attribute. The picture comes from Open3D's offscreen renderer when the machine has one
(EGL or Vulkan), else from matplotlib, so it also works on servers without any display or GPU.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

from lrgseg.errors import LrgsegError
from lrgseg.open3d_filter import add_instance_attribute, colorize_instances, segment_point_cloud

MAX_PLOTTED = 200_000  # matplotlib draws every point; more than this only slows it down


def render_open3d(pcd: o3d.t.geometry.PointCloud, path: Path, size: tuple[int, int]) -> None:
    """Render with Open3D's offscreen (Filament) renderer; RuntimeError where it has no backend."""
    from open3d.visualization import rendering

    renderer = rendering.OffscreenRenderer(*size)
    material = rendering.MaterialRecord()
    material.shader = "defaultUnlit"
    material.point_size = 2.0
    renderer.scene.set_background([1.0, 1.0, 1.0, 1.0])
    legacy = pcd.to_legacy()
    renderer.scene.add_geometry("cloud", legacy, material)
    bounds = legacy.get_axis_aligned_bounding_box()
    renderer.setup_camera(60.0, bounds, bounds.get_center())
    o3d.io.write_image(str(path), renderer.render_to_image())


def view_frame(xyz: np.ndarray) -> np.ndarray:
    """Rows: screen x, screen y, towards the viewer; the view looks down on the cloud's main plane.

    The main plane comes from PCA. The viewer sits on the side of the coordinate origin when the cloud is
    in a sensor frame (origin near the data, as in RGB-D and terrestrial scans), else above (+z).
    """
    centred = xyz - xyz.mean(axis=0)
    axes = np.linalg.svd(centred[:: max(1, len(xyz) // 50_000)], full_matrices=False)[2]
    extent = np.ptp(xyz, axis=0).max()
    towards = -xyz.mean(axis=0) if np.linalg.norm(xyz.mean(axis=0)) < 3 * extent else np.array([0.0, 0.0, 1.0])
    if axes[2] @ towards < 0:
        axes[2] = -axes[2]
    axes[1] = np.cross(axes[2], axes[0])
    return axes


def render_matplotlib(pcd: o3d.t.geometry.PointCloud, path: Path, size: tuple[int, int]) -> None:
    """A view onto the cloud's main plane with matplotlib's Agg backend (no display needed).

    Points are drawn far to near, so nearer surfaces cover farther ones as in a real view.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    xyz = pcd.point["positions"].cpu().numpy().astype(np.float64)
    rgb = pcd.point["colors"].cpu().numpy()
    if len(xyz) > MAX_PLOTTED:
        pick = np.random.default_rng(0).choice(len(xyz), MAX_PLOTTED, replace=False)
        xyz, rgb = xyz[pick], rgb[pick]
    uvw = (xyz - xyz.mean(axis=0)) @ view_frame(xyz).T
    order = np.argsort(uvw[:, 2])
    fig, ax = plt.subplots(figsize=(size[0] / 100, size[1] / 100), dpi=100)
    ax.set_aspect("equal")
    ax.set_axis_off()
    # marker diameter ~1.5x the mean point spacing on screen, in typographic points
    span = np.ptp(uvw[:, :2], axis=0).max() + 1e-12
    spacing = np.sqrt(np.prod(np.ptp(uvw[:, :2], axis=0) + 1e-12) / len(uvw))
    diameter = 1.5 * spacing / span * 0.72 * max(size)
    ax.scatter(uvw[order, 0], uvw[order, 1], c=rgb[order], s=max(diameter, 0.5) ** 2, marker="s", linewidths=0)
    fig.savefig(path, bbox_inches="tight", facecolor="white")
    plt.close(fig)


def main() -> int:
    parser = argparse.ArgumentParser(description="Segment with lrgseg through Open3D and render instances.")
    parser.add_argument("input", type=Path, help="point cloud file Open3D can read")
    parser.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    parser.add_argument("--labels-out", type=Path, help="also write the cloud with an 'instance' attribute (PLY)")
    parser.add_argument("--voxel-size", type=float, default=None)
    parser.add_argument("--search", default="greedy")
    parser.add_argument("--method", default="lrgnet")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--renderer", choices=("auto", "open3d", "matplotlib"), default="auto")
    parser.add_argument("--size", type=int, nargs=2, default=(1024, 768), metavar=("W", "H"))
    args = parser.parse_args()

    pcd = o3d.t.io.read_point_cloud(str(args.input))
    if pcd.is_empty():
        print(f"error: {args.input}: Open3D read no points", file=sys.stderr)
        return 2
    try:
        labels = segment_point_cloud(pcd, voxel_size=args.voxel_size, search=args.search, method=args.method,
                                     seed=args.seed)
    except LrgsegError as exc:
        print(f"error: {args.input}: {exc}", file=sys.stderr)
        return 2
    values = labels.numpy()
    print(f"{args.input}: {len(values)} points, {len(np.unique(values[values >= 0]))} instances, "
          f"{int((values < 0).sum())} unassigned")

    if args.labels_out:
        labelled = add_instance_attribute(pcd.clone(), labels)
        if not o3d.t.io.write_point_cloud(str(args.labels_out), labelled):
            print(f"error: {args.labels_out}: Open3D could not write it", file=sys.stderr)
            return 2

    painted = colorize_instances(pcd.clone(), labels)
    size = tuple(args.size)
    if args.renderer in ("auto", "open3d"):
        try:
            render_open3d(painted, args.output, size)
            return 0
        except RuntimeError as exc:
            if args.renderer == "open3d":
                print(f"error: Open3D offscreen rendering failed: {exc}", file=sys.stderr)
                return 1
            print(f"Open3D offscreen rendering unavailable ({exc}); using matplotlib", file=sys.stderr)
    render_matplotlib(painted, args.output, size)
    return 0


if __name__ == "__main__":
    sys.exit(main())
