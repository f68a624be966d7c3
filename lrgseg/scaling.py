"""Speed and memory benchmarks that print their figures: features against Open3D, and how the
growing engine scales with the number of points.

Both compare side by side within one run, so that the figures mean something on a shared machine.
``lrgseg bench features`` and ``lrgseg bench scaling`` call these.
"""

from __future__ import annotations

import multiprocessing as mp
import platform
import time

import numpy as np

from .benchmark import maxrss_mib
from .cloud import PointCloud


def machine() -> str:
    """One line naming the machine the figures come from."""
    import torch

    cpu = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        pass
    cores = len(__import__("os").sched_getaffinity(0))
    return f"{cpu}, {cores} cores, torch {torch.__version__} ({torch.get_num_threads()} threads)"


def tiled_scene(tiles: int, *, kind: str = "room", seed: int = 7, gap: float = 2.0) -> PointCloud:
    """``tiles`` copies of one synthetic scene on a square grid: every tile costs the same work, so
    the total time must grow linearly if no step of the engine depends on the size of the scan."""
    from .synth import generate_scene

    base = generate_scene(kind, seed)
    xyz = base.local_xyz()
    span = xyz.max(axis=0) - xyz.min(axis=0) + gap
    side = int(np.ceil(np.sqrt(tiles)))
    offsets = np.array([(i % side, i // side, 0) for i in range(tiles)], dtype=np.float64) * span * [1, 1, 0]
    all_xyz = (xyz[None] + offsets[:, None]).reshape(-1, 3)
    colors = None if base.colors is None else np.tile(base.colors, (tiles, 1))
    instance = (base.fields["instance"][None] + np.arange(tiles)[:, None] * (base.fields["instance"].max() + 1))
    return PointCloud.from_arrays(all_xyz, colors=colors, instance=instance.reshape(-1))


def _features_job(args) -> dict:
    n, seed = args
    from .features import knn_normals, prepare_scan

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
    from .api import make_policy, normal_reach
    from .engine import GrowContext
    from .features import prepare_scan
    from .search import segment_scan

    cloud = tiled_scene(tiles)
    reach = normal_reach(model=model, device=device)
    t = time.perf_counter()
    scan = prepare_scan(cloud, voxel, normal_reach=reach)
    prep = time.perf_counter() - t
    policy = make_policy(scan, device=device, model=model)
    t = time.perf_counter()
    _, regions = segment_scan(GrowContext(scan, reach=policy.reach), policy, strategy=search)
    grow = time.perf_counter() - t
    steps = [r.steps for r in regions]
    return {"tiles": tiles, "points": len(cloud), "voxel_points": len(scan), "regions": len(regions),
            "steps_per_region": float(np.mean(steps)), "prepare_s": prep, "grow_s": grow,
            "us_per_point": 1e6 * (prep + grow) / len(scan), "peak_mb": maxrss_mib()}


def bench_scaling(tiles: list[int], *, model=None, search: str = "greedy", device: str = "cpu",
                  voxel: float = 0.1) -> list[dict]:
    """Segment tiled scenes of growing size, each in a fresh process (so peak memory is its own)."""
    ctx = mp.get_context("spawn")
    rows = []
    for t in tiles:
        with ctx.Pool(1) as pool:
            rows.append(pool.apply(_scaling_job, ((t, model, search, device, voxel),)))
    return rows
