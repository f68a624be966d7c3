"""Regenerate ``examples/sample_tabletop.ply``, the small labelled scan of the README quickstart.

The scan is synthetic (lrgseg's own procedural generator, so it carries no third-party licence): a
Kinect-like RGB-D view of a table with eight objects, thinned to 7 mm, in the camera frame like the
mOSD scans. It has colour and the ground-truth instance of every point in the field ``gt_instance``
(named so that ``lrgseg segment`` can add its own ``instance`` field beside it).

    python examples/make_sample.py                    # rewrites examples/sample_tabletop.ply
    python examples/make_sample.py -o /tmp/s.ply --seed 3

The same seed and generator version give the same file.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from lrgseg import io
from lrgseg.cloud import PointCloud
from lrgseg.synth import generate_scene

HERE = Path(__file__).resolve().parent
SEED, N_OBJECTS, VOXEL = 14, 8, 0.007


def make_sample(seed: int = SEED, n_objects: int = N_OBJECTS, voxel: float = VOXEL) -> PointCloud:
    """The sample cloud: float64 xyz, 8-bit colour, int32 ``gt_instance`` (0..K-1, every point labelled)."""
    scene = generate_scene("tabletop", seed, color=True, n_objects=n_objects, voxel=voxel)
    return PointCloud.from_arrays(scene.xyz, colors=scene.colors, gt_instance=scene.fields["instance"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("-o", "--output", type=Path, default=HERE / "sample_tabletop.ply")
    parser.add_argument("--seed", type=int, default=SEED)
    parser.add_argument("--objects", type=int, default=N_OBJECTS, help="objects on the table")
    parser.add_argument("--voxel", type=float, default=VOXEL, help="thinning voxel in metres")
    args = parser.parse_args()
    cloud = make_sample(args.seed, args.objects, args.voxel)
    io.write(cloud, args.output)
    objects = len(set(cloud.fields["gt_instance"].tolist()))
    print(f"{args.output}: {len(cloud)} points, {objects} instances, {args.output.stat().st_size / 1e6:.2f} MB")


if __name__ == "__main__":
    main()
