"""Speed and memory benchmarks that print their figures: features against Open3D, and how the
segmentation pipeline scales with the number of points.

Both compare side by side within one run, so that the figures mean something on a shared machine::

    python benchmarks/scaling.py features --points 1000000
    python benchmarks/scaling.py scaling --tiles 1,10,100 [--model rgbd] [--search greedy] [--device cpu]

``scaling`` times :meth:`lrgseg.Segmenter.segment_scan`, the very pipeline ``lrgseg segment`` runs
(growing, join and fill-in), on tiled synthetic rooms.
"""

from __future__ import annotations

import argparse
import multiprocessing as mp
import os
import platform
import time

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.core.features import knn_normals, prepare_scan
from lrgseg.evaluation.benchmark import maxrss_mib
from lrgseg.pipeline import Segmenter
from lrgseg.synth import generate_scene


def machine() -> str:
    """One line naming the machine the figures come from."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cores = len(os.sched_getaffinity(0))
    return f"{cpu}, {cores} cores, torch {torch.__version__} ({torch.get_num_threads()} threads)"


def tiled_scene(tiles: int, *, kind: str = "room", seed: int = 7, gap: float = 2.0) -> PointCloud:
    """``tiles`` copies of one synthetic scene on a square grid: every tile costs the same work, so
    the total time must grow linearly if no step of the engine depends on the size of the scan."""
    base = generate_scene(kind, seed)
    xyz = base.local_xyz()
    span = xyz.max(axis=0) - xyz.min(axis=0) + gap
    side = int(np.ceil(np.sqrt(tiles)))
    offsets = np.array([(i % side, i // side, 0) for i in range(tiles)], dtype=np.float64) * span * [1, 1, 0]
    all_xyz = (xyz[None] + offsets[:, None]).reshape(-1, 3)
    colors = None if base.colors is None else np.tile(base.colors, (tiles, 1))
    instance = base.fields["instance"][None] + np.arange(tiles)[:, None] * (base.fields["instance"].max() + 1)
    return PointCloud.from_arrays(all_xyz, colors=colors, instance=instance.reshape(-1))


def _features_job(args) -> dict:
    n, seed = args
    rng = np.random.default_rng(seed)
    cloud = tiled_scene(max(1, int(np.ceil(n / 230_000))))
    idx = rng.choice(len(cloud), min(n, len(cloud)), replace=False)
    cloud = PointCloud.from_arrays(cloud.xyz[idx], colors=None if cloud.colors is None else cloud.colors[idx])
    xyz = cloud.local_xyz()
    out = {"points": len(cloud)}
    t = time.perf_counter()
    scan = prepare_scan(cloud, 0.05)
    _ = scan.neighbors  # built on first use; timed here so that the figure keeps its meaning
    out["lrgseg_prepare_s"] = time.perf_counter() - t  # thinning + 27-voxel normals + adjacency + features
    out["voxels"] = len(scan)
    t = time.perf_counter()
    knn_normals(xyz, 30)
    out["lrgseg_knn30_s"] = time.perf_counter() - t
    try:
        import open3d as o3d

        pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
        t = time.perf_counter()
        pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
        out["open3d_knn30_s"] = time.perf_counter() - t
    except ImportError:
        out["open3d_knn30_s"] = float("nan")
    return out


def bench_features(points: int = 1_000_000, seed: int = 0) -> dict:
    """Feature time for ``points`` points beside Open3D's normal estimation on the same points."""
    return _features_job((points, seed))


def _scaling_job(args) -> dict:
    tiles, model, search, device, voxel = args
    segmenter = Segmenter(model=model, search=search, device=device, voxel_size=voxel)
    segmenter.network  # noqa: B018 - load before timing
    cloud = tiled_scene(tiles)
    t, cpu = time.perf_counter(), time.process_time()
    scan = segmenter.prepare(cloud).scan
    prep = time.perf_counter() - t
    t = time.perf_counter()
    labels = segmenter.segment_scan(scan)
    grow = time.perf_counter() - t
    cpu = time.process_time() - cpu  # this worker's own CPU time: the machine may be shared
    return {
        "tiles": tiles,
        "points": len(cloud),
        "voxel_points": len(scan),
        "instances": int(labels.max()) + 1,
        "prepare_s": prep,
        "grow_s": grow,
        "us_per_point": 1e6 * (prep + grow) / len(scan),
        "cpu_us_per_point": 1e6 * cpu / len(scan),
        "peak_mb": maxrss_mib(),
    }


def bench_scaling(
    tiles: list[int], *, model=None, search: str = "greedy", device: str = "cpu", voxel: float = 0.13
) -> list[dict]:
    """Segment tiled scenes of growing size, each in a fresh process (so peak memory is its own)."""
    ctx = mp.get_context("spawn")
    rows = []
    for t in tiles:
        with ctx.Pool(1) as pool:
            rows.append(pool.apply(_scaling_job, ((t, model, search, device, voxel),)))
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="bench", required=True)
    feat = sub.add_parser("features", help="lrgseg's features beside Open3D's normal estimation")
    feat.add_argument("--points", type=int, default=1_000_000)
    scal = sub.add_parser("scaling", help="the segmentation pipeline on tiled synthetic rooms")
    scal.add_argument("--tiles", default="1,10,100", help="comma-separated tile counts (~10k voxel points each)")
    scal.add_argument("--model", default=None)
    scal.add_argument("--search", default="greedy")
    scal.add_argument("--device", default="cpu")
    scal.add_argument("--voxel-size", type=float, default=0.13)
    args = parser.parse_args()
    print(f"machine: {machine()}")
    if args.bench == "features":
        r = bench_features(args.points)
        print(f"{r['points']:,} points -> {r['voxels']:,} voxels of 5 cm")
        print(
            "  lrgseg prepare_scan (thinning, 27-voxel PCA normals, adjacency, features): "
            f"{r['lrgseg_prepare_s']:.2f} s"
        )
        print(f"  lrgseg knn_normals k=30 on all points:                                  {r['lrgseg_knn30_s']:.2f} s")
        print(f"  Open3D estimate_normals KNN(30) on all points:                           {r['open3d_knn30_s']:.2f} s")
        return
    print(f"search {args.search}; device {args.device}; model {args.model or 'default'}")
    print(
        f"{'tiles':>6} {'points':>11} {'voxel pts':>10} {'instances':>9} {'prepare s':>9} {'grow s':>8} "
        f"{'us/pt':>7} {'cpu us/pt':>9} {'peak MB':>8}"
    )
    rows = bench_scaling(
        [int(t) for t in args.tiles.split(",")],
        model=args.model,
        search=args.search,
        device=args.device,
        voxel=args.voxel_size,
    )
    for r in rows:
        print(
            f"{r['tiles']:>6} {r['points']:>11,} {r['voxel_points']:>10,} {r['instances']:>9} "
            f"{r['prepare_s']:>9.2f} {r['grow_s']:>8.2f} {r['us_per_point']:>7.0f} {r['cpu_us_per_point']:>9.0f} "
            f"{r['peak_mb']:>8.0f}",
            flush=True,
        )


if __name__ == "__main__":
    main()
