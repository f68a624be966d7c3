"""Voxel thinning, normals and curvature against direct eigen decompositions and Open3D."""

import numpy as np
import pytest

from lrgseg.cloud import PointCloud
from lrgseg.core.features import (
    FEATURE_COLUMNS,
    MIN_BLOCK_OCCUPANCY,
    block_occupancy,
    knn_normals,
    prepare_scan,
    suggest_voxel_size,
    voxel_block_normals,
)
from lrgseg.core.voxel import voxel_thin


def _plane(rng, n=20000):
    uv = rng.uniform(-1, 1, (n, 2))
    normal = np.array([0.3, -0.2, 1.0]) / np.linalg.norm([0.3, -0.2, 1.0])
    u = np.cross(normal, [1, 0, 0])
    u /= np.linalg.norm(u)
    v = np.cross(normal, u)
    return uv[:, :1] * u + uv[:, 1:] * v, normal


def _sphere(rng, n=30000, r=1.0):
    p = rng.normal(size=(n, 3))
    return r * p / np.linalg.norm(p, axis=1, keepdims=True)


def _cylinder(rng, n=30000, r=0.5):
    a = rng.uniform(0, 2 * np.pi, n)
    return np.c_[r * np.cos(a), r * np.sin(a), rng.uniform(-1, 1, n)]


def test_voxel_thin_keeps_first_point_and_maps_every_point():
    xyz = np.array([[0.01, 0, 0], [0.02, 0, 0], [1.0, 0, 0], [0.03, 0.0, 0.0]])
    grid = voxel_thin(xyz, 0.1)
    assert len(grid) == 2
    assert sorted(grid.kept.tolist()) == [0, 2]
    assert grid.expand(np.array([7, 8]))[[0, 1, 3]].tolist() == [grid.expand(np.array([7, 8]))[0]] * 3


@pytest.mark.parametrize("reach", [1, 2])
def test_block_normals_equal_direct_eigen_decomposition(reach):
    rng = np.random.default_rng(0)
    xyz = rng.normal(size=(3000, 3)) * [1.0, 0.6, 0.1]
    grid = voxel_thin(xyz, 0.3)
    normals, curvature = voxel_block_normals(xyz, grid, reach)
    for i in rng.choice(len(grid), 20, replace=False):
        block = np.abs(grid.keys[grid.inverse] - grid.keys[i]).max(axis=1) <= reach
        w, v = np.linalg.eigh(np.cov(xyz[block].T, bias=True))
        assert abs(abs(v[:, 0] @ normals[i]) - 1) < 1e-5
        assert curvature[i] == pytest.approx(w[0] / w.sum(), rel=1e-4, abs=1e-7)


def test_block_normals_keep_precision_at_utm_coordinates():
    rng = np.random.default_rng(1)
    local, normal = _plane(rng)
    far = local + [500_000.0, 5_000_000.0, 100.0]
    grid_local = voxel_thin(local, 0.05)
    n_local, c_local = voxel_block_normals(local, grid_local)
    # The caller recentres (PointCloud.local_xyz); the statistics are per voxel, so the result agrees.
    cloud = PointCloud.from_arrays(far)
    scan = prepare_scan(cloud, 0.05)
    assert np.abs(np.abs(scan.normals @ normal) - 1).max() < 1e-4
    assert np.abs(np.abs(n_local @ normal) - 1).max() < 1e-4


@pytest.mark.parametrize("shape", ["plane", "sphere", "cylinder"])
def test_normals_match_analytic_surfaces(shape):
    rng = np.random.default_rng(2)
    if shape == "plane":
        xyz, normal = _plane(rng)
        truth = np.broadcast_to(normal, xyz.shape)
    elif shape == "sphere":
        xyz = _sphere(rng)
        truth = xyz
    else:
        xyz = _cylinder(rng)
        truth = np.c_[xyz[:, :2], np.zeros(len(xyz))] / 0.5
    grid = voxel_thin(xyz, 0.05)
    normals, curvature = voxel_block_normals(xyz, grid)
    dots = np.abs(np.sum(normals * truth[grid.kept], axis=1))
    assert np.median(dots) > 0.995
    knn, _ = knn_normals(xyz, 30)
    assert np.median(np.abs(np.sum(knn * truth, axis=1))) > 0.995
    if shape == "plane":
        assert curvature.max() < 1e-6


def test_normals_agree_with_open3d():
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(3)
    xyz = np.concatenate([_sphere(rng, 8000), _cylinder(rng, 8000) + [3, 0, 0]])
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(30))
    theirs = np.asarray(pcd.normals)
    ours, _ = knn_normals(xyz, 30)
    assert np.median(np.abs(np.sum(ours * theirs, axis=1))) > 0.9999
    grid = voxel_thin(xyz, 0.08)
    block, _ = voxel_block_normals(xyz, grid)
    assert np.median(np.abs(np.sum(block * theirs[grid.kept], axis=1))) > 0.99


def test_features_are_scale_free():
    """The same scene at 5 mm and at 30 cm gives the same features (coordinates in voxel units)."""
    rng = np.random.default_rng(4)
    xyz = _sphere(rng, 20000)
    small = prepare_scan(PointCloud.from_arrays(xyz * 0.05), 0.05 * 0.05)
    large = prepare_scan(PointCloud.from_arrays(xyz * 3.0), 3.0 * 0.05)
    assert small.features.shape[1] == len(FEATURE_COLUMNS)

    def canonical(scan):  # recentred and in a fixed row order (the voxel order depends on the origin)
        f = scan.features.astype(np.float64)
        f[:, :3] -= f[:, :3].mean(0)
        return f[np.lexsort((scan.grid.keys - scan.grid.keys.min(0)).T)]

    assert np.allclose(canonical(small), canonical(large), atol=1e-3)


def test_suggest_voxel_size_follows_spacing():
    rng = np.random.default_rng(5)
    grid = np.stack(np.meshgrid(np.arange(100), np.arange(100), [0]), -1).reshape(-1, 3) * 0.01
    assert suggest_voxel_size(grid + rng.normal(0, 1e-4, grid.shape)) == pytest.approx(0.02)


def test_suggest_voxel_size_grows_until_a_random_sample_fills_the_grid():
    rng = np.random.default_rng(6)
    # a random sample of a 4 m x 4 m floor, 400 points per m^2: nearest neighbours at ~2.3 cm, yet a
    # 5 cm voxel is empty in a third of the cells; at 10 cm nearly every cell is occupied
    floor = np.column_stack([rng.uniform(0, 4, 6400), rng.uniform(0, 4, 6400), np.zeros(6400)])
    assert block_occupancy(floor, 0.02) < MIN_BLOCK_OCCUPANCY <= block_occupancy(floor, 0.1)
    assert suggest_voxel_size(floor, max_steps=0) < suggest_voxel_size(floor) == pytest.approx(0.1)
    # a handful of scattered points has no surface to fill: the first size stays
    few = np.array([[0.0, 0, 0], [1, 0, 0], [5, 0, 0], [6, 0, 0]])
    assert suggest_voxel_size(few) == suggest_voxel_size(few, max_steps=0) == pytest.approx(2.0)


def test_knn_normals_option_takes_the_normals_from_the_raw_points():
    rng = np.random.default_rng(7)
    cloud = PointCloud.from_arrays(_sphere(rng) + rng.normal(0, 0.005, (30000, 3)))
    block, knn = prepare_scan(cloud, 0.05), prepare_scan(cloud, 0.05, normals_k=15)
    assert np.array_equal(block.grid.kept, knn.grid.kept)
    direct, _ = knn_normals(cloud.local_xyz(), 15, query=knn.points)
    assert np.allclose(knn.normals, direct)
    assert not np.allclose(knn.normals, block.normals)
    assert np.allclose(knn.features[:, 6:9], np.abs(direct))


@pytest.mark.parametrize("reach", [1, 2, None])
def test_adjacency_is_every_pair_of_keys_one_offset_apart(reach):
    """Reading runs of sorted packed keys finds exactly the key pairs that differ by an offset (the
    cubes, and an irregular set whose z offsets have gaps), in any key order, and keys whose
    neighbours would leave the packed range are refused as before."""
    from lrgseg.core.voxel import _HALF, adjacency, cube_offsets

    rng = np.random.default_rng(3)
    keys = np.unique(rng.integers(-6, 6, (400, 3)), axis=0)
    keys = keys[rng.permutation(len(keys))]
    offsets = cube_offsets(reach) if reach else np.array([[0, 0, 2], [0, 0, -1], [1, -1, 0], [1, -1, -3], [-2, 0, 1]])
    graph = adjacency(keys, offsets)
    index = {tuple(k): i for i, k in enumerate(keys)}
    expected = {(i, index[tuple(k + off)]) for i, k in enumerate(keys) for off in offsets if tuple(k + off) in index}
    assert set(zip(*graph.nonzero())) == expected
    edge = np.array([[0, 0, 0], [0, 0, _HALF - 1]])  # the last key in range: its neighbour is not
    with pytest.raises(ValueError, match="out of range"):
        adjacency(edge)


def test_isolated_share_counts_voxels_without_a_neighbour():
    from lrgseg.core.voxel import isolated_share, voxel_thin

    rng = np.random.default_rng(4)
    keys = voxel_thin(rng.integers(-40, 40, (600, 3)).astype(float), 1.0).keys  # sparse: many alone
    occupied = {tuple(k) for k in keys}
    steps = [(a, b, c) for a in (-1, 0, 1) for b in (-1, 0, 1) for c in (-1, 0, 1) if (a, b, c) != (0, 0, 0)]
    alone = [all((k[0] + a, k[1] + b, k[2] + c) not in occupied for a, b, c in steps) for k in keys]
    assert 0 < np.mean(alone) < 1
    assert isolated_share(keys, sample=len(keys)) == pytest.approx(np.mean(alone))
