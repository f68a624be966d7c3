"""Segment an Open3D point cloud with lrgseg, colour it by instance and render a PNG, headless.

    python examples/open3d_segment_and_view.py examples/sample_tabletop.ply -o instances.png \
        --labels-out sample.instances.ply

The cloud is read with Open3D's tensor reader (any format Open3D reads: PLY, PCD, XYZ, PTS, ...),
segmented with :func:`lrgseg.integrations.open3d.segment_point_cloud` (labels as an Int32 tensor, ``-1`` =
no instance, like ``cluster_dbscan``) and, with ``--labels-out``, written by Open3D itself with an
``instance`` attribute. The picture comes from Open3D's offscreen renderer when the machine has one
(EGL or Vulkan), else from ``lrgseg.evaluation.preview`` (matplotlib: a top and an oblique view, the ground
truth beside them with ``--gt-field``), so it also works on servers without any display or GPU.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import open3d as o3d

from lrgseg.errors import LrgsegError
from lrgseg.evaluation.preview import render_preview, up_rotation
from lrgseg.integrations.open3d import add_instance_attribute, colorize_instances, segment_point_cloud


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
    center = bounds.get_center()
    extent = float(np.linalg.norm(bounds.get_extent()))
    up = up_rotation(np.asarray(legacy.points)).T @ [0.0, 0.0, 1.0]  # the scene's up, camera frames too
    front = -center - (-center @ up) * up  # towards the sensor (the origin), along the ground
    if np.linalg.norm(front) < 1e-6 * extent:
        front = np.cross(up, [1.0, 0.0, 0.0] if abs(up[0]) < 0.9 else [0.0, 1.0, 0.0])
    eye = center + extent * (0.8 * up + front / np.linalg.norm(front))  # an oblique view from above
    renderer.setup_camera(60.0, center.astype(np.float32), eye.astype(np.float32), up.astype(np.float32))
    o3d.io.write_image(str(path), renderer.render_to_image())


def main() -> int:
    parser = argparse.ArgumentParser(description="Segment with lrgseg through Open3D and render instances.")
    parser.add_argument("input", type=Path, help="point cloud file Open3D can read")
    parser.add_argument("-o", "--output", type=Path, required=True, help="PNG to write")
    parser.add_argument("--labels-out", type=Path, help="also write the cloud with an 'instance' attribute (PLY)")
    parser.add_argument("--voxel-size", type=float, default=None)
    parser.add_argument("--search", default="greedy")
    parser.add_argument("--method", default="lrgnet")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--gt-field", help="attribute with ground-truth instances to draw beside (matplotlib)")
    parser.add_argument("--renderer", choices=("auto", "open3d", "matplotlib"), default="auto")
    parser.add_argument(
        "--size",
        type=int,
        nargs=2,
        default=(1024, 768),
        metavar=("W", "H"),
        help="image size of the Open3D renderer",
    )
    args = parser.parse_args()

    pcd = o3d.t.io.read_point_cloud(str(args.input))
    if pcd.is_empty():
        print(f"error: {args.input}: Open3D read no points", file=sys.stderr)
        return 2
    if args.gt_field and args.gt_field not in pcd.point:
        print(
            f"error: {args.input}: no attribute {args.gt_field!r} (has: {', '.join(pcd.point)})",
            file=sys.stderr,
        )
        return 2
    try:
        labels = segment_point_cloud(pcd, args.voxel_size, search=args.search, method=args.method, seed=args.seed)
    except LrgsegError as exc:
        print(f"error: {args.input}: {exc}", file=sys.stderr)
        return 2
    values = labels.numpy()
    print(
        f"{args.input}: {len(values)} points, {len(np.unique(values[values >= 0]))} instances, "
        f"{int((values < 0).sum())} unassigned"
    )

    if args.labels_out:
        labelled = add_instance_attribute(pcd.clone(), labels)
        if not o3d.t.io.write_point_cloud(str(args.labels_out), labelled):
            print(f"error: {args.labels_out}: Open3D could not write it", file=sys.stderr)
            return 2

    if args.renderer in ("auto", "open3d"):
        try:
            render_open3d(colorize_instances(pcd.clone(), labels), args.output, tuple(args.size))
            return 0
        except RuntimeError as exc:
            if args.renderer == "open3d":
                print(f"error: Open3D offscreen rendering failed: {exc}", file=sys.stderr)
                return 1
            print(f"Open3D offscreen rendering unavailable ({exc}); using matplotlib", file=sys.stderr)
    gt = pcd.point[args.gt_field].numpy().ravel() if args.gt_field else None
    render_preview(pcd.point["positions"].cpu().numpy(), values, args.output, gt=gt, title=args.input.name)
    return 0


if __name__ == "__main__":
    sys.exit(main())
