"""Classical baselines on generated scenes whose answer is known, and the shared fill-in."""

from __future__ import annotations

import math
from collections import deque

import numpy as np
import pytest

from lrgseg import baselines as bl
from lrgseg.cloud import PointCloud
from lrgseg.core.features import neighborhood_normals, prepare_scan
from lrgseg.errors import LrgsegError
from lrgseg.evaluation.scores import scores

STEP = 0.02  # point spacing and voxel size


def plane(origin, u, v, size_u, size_v, rng, step=STEP):
    """Jittered grid points on the rectangle ``origin + a u + b v``."""
    a, b = np.meshgrid(np.arange(0, size_u, step), np.arange(0, size_v, step), indexing="ij")
    p = np.asarray(origin) + a.reshape(-1, 1) * np.asarray(u) + b.reshape(-1, 1) * np.asarray(v)
    return p + rng.normal(0, step * 0.02, p.shape)


def box(centre, side, rng, step=STEP):
    """Points on the six faces of an axis-aligned cube."""
    centre, h, faces = np.asarray(centre, float), side / 2, []
    for axis in range(3):
        for sign in (-1, 1):
            u, v = np.zeros(3), np.zeros(3)
            a1, a2 = [k for k in range(3) if k != axis]
            u[a1] = v[a2] = 1
            origin = centre.copy()
            origin[axis] += sign * h
            faces.append(plane(origin - h * u - h * v, u, v, side, side, rng, step))
    return np.concatenate(faces)


def make_scan(parts, colours=None):
    """A prepared scan of the concatenated parts and the ground truth per kept point."""
    xyz = np.concatenate(parts)
    gt = np.repeat(np.arange(len(parts)), [len(p) for p in parts])
    rgb = None if colours is None else np.asarray(colours, np.uint8)[gt]
    scan = prepare_scan(PointCloud.from_arrays(xyz, colors=rgb), STEP)
    return scan, gt[scan.grid.kept]


@pytest.fixture(scope="module")
def planes_and_box():
    rng = np.random.default_rng(0)
    parts = [
        plane([0, 0, 0], [1, 0, 0], [0, 1, 0], 0.6, 0.6, rng),
        plane([1.0, 0, 0], [1, 0, 0], [0, 1, 0], 0.6, 0.6, rng),
        box([0.5, 1.2, 0.3], 0.3, rng),
    ]
    return make_scan(parts, colours=[[200, 30, 30], [30, 200, 30], [30, 30, 200]])


@pytest.fixture(scope="module")
def corner():
    """A floor and a wall meeting at a right angle along x = 0.6 (they touch)."""
    rng = np.random.default_rng(1)
    return make_scan(
        [
            plane([0, 0, 0], [1, 0, 0], [0, 1, 0], 0.6, 0.6, rng),
            plane([0.6, 0, 0.01], [0, 0, 1], [0, 1, 0], 0.6, 0.6, rng),
        ]
    )


def majority(labels, mask):
    values, counts = np.unique(labels[mask], return_counts=True)
    return values[np.argmax(counts)], counts.max() / mask.sum()


@pytest.mark.parametrize("method", ["dbscan", "color"])
def test_separated_objects_are_found_exactly(planes_and_box, method):
    scan, gt = planes_and_box
    labels = bl.run_baseline(method, scan)
    assert labels.dtype == np.int32 and labels.shape == (len(scan),)
    assert scores(gt, labels)["ari"] == 1.0


def test_smoothness_keeps_planes_whole_and_splits_box_faces(planes_and_box):
    scan, gt = planes_and_box
    labels = bl.run_baseline("smoothness", scan)
    for k in (0, 1):  # each plane is one segment of its own
        assert len(np.unique(labels[gt == k])) == 1
    assert labels[gt == 0][0] != labels[gt == 1][0]
    assert not set(labels[gt == 2]) & set(labels[gt < 2])
    assert len(np.unique(labels[gt == 2])) >= 6  # a cube's faces meet at 90 degrees


@pytest.mark.parametrize("method", ["smoothness", "normal", "curvature", "fpfh", "feature"])
def test_touching_perpendicular_planes_are_split(corner, method):
    scan, gt = corner
    labels = bl.run_baseline(method, scan)
    (floor, share_f), (wall, share_w) = majority(labels, gt == 0), majority(labels, gt == 1)
    assert floor != wall
    assert min(share_f, share_w) > 0.9


def test_dbscan_merges_touching_planes(corner):
    scan, _gt = corner
    assert len(np.unique(bl.run_baseline("dbscan", scan))) == 1


def _pcl_region_growing(normals, curvature, pairs, angle, max_curvature):
    """pcl::RegionGrowing written as a plain queue over neighbour lists (the reference for the test)."""
    n = len(normals)
    neighbours = [[] for _ in range(n)]
    for i, j in pairs:
        neighbours[i].append(j)
        neighbours[j].append(i)
    cos = math.cos(math.radians(angle))
    labels = np.full(n, -1)
    region = 0
    for seed in np.argsort(curvature, kind="stable"):
        if labels[seed] >= 0:
            continue
        labels[seed] = region
        queue = deque([seed])
        while queue:
            p = queue.popleft()
            for q in neighbours[p]:
                if labels[q] >= 0 or abs(normals[p] @ normals[q]) < cos:
                    continue
                labels[q] = region
                if curvature[q] <= max_curvature:
                    queue.append(q)
        region += 1
    return labels


def _same_partition(a, b):
    pairs = np.unique(np.stack([a, b], axis=1), axis=0)
    return len(pairs) == len(np.unique(a)) == len(np.unique(b))


@pytest.mark.parametrize("angle, max_curv", [(10, 0.05), (5, 0.01), (30, 0.2), (15, 0.0)])
@pytest.mark.parametrize("knn", [False, True])
def test_smoothness_equals_sequential_region_growing(angle, max_curv, knn):
    rng = np.random.default_rng(angle)
    parts = [box(rng.random(3) * 0.4, 0.2 + 0.2 * rng.random(), rng) for _ in range(3)]
    scan, _ = make_scan(parts + [rng.random((300, 3)) * 0.6])  # clutter gives many high-curvature points
    if knn:
        idx = bl._knn(scan.points, 30)
        normals, curv = neighborhood_normals(scan.points, idx)
        pairs = [(i, j) for i in range(len(scan)) for j in idx[i, 1:]]
        params = {}
    else:
        normals, curv = scan.normals.astype(np.float64), scan.curvature.astype(np.float64)
        coo = scan.neighbors.tocoo()
        pairs = list(zip(coo.row, coo.col))
        params = {"normals_k": None, "neighbors_k": None}
    want = _pcl_region_growing(normals, curv, pairs, angle, max_curv)
    got = bl.smoothness_segments(scan, angle=angle, curvature=max_curv, **params)
    assert _same_partition(got, want)
    assert len(np.unique(want)) > 20  # the case exercises all three phases


def test_fill_unlabelled_takes_nearest_in_feature_space(planes_and_box):
    scan, gt = planes_and_box
    raw = gt.astype(np.int64) * 10  # the true segmentation, ids 0, 10, 20
    holes = np.zeros(len(scan), bool)
    holes[::7] = True
    raw[holes] = -1
    tiny = np.flatnonzero(gt == 2)[:5]
    raw[tiny] = 99  # a segment of 5 points: dropped, then filled like the holes
    filled = bl.fill_unlabelled(scan, raw)
    assert filled.dtype == np.int32
    assert scores(gt, filled)["ari"] == 1.0
    assert set(np.unique(filled)) == {0, 1, 2}  # renumbered in order of first point


def test_fill_false_leaves_small_segments_unlabelled():
    rng = np.random.default_rng(5)
    speck = np.array([[3.0, 3.0, 3.0]]) + np.arange(6)[:, None] * [STEP, 0, 0]  # 6 points far away
    scan, gt = make_scan([plane([0, 0, 0], [1, 0, 0], [0, 1, 0], 0.4, 0.4, rng), speck])
    raw = bl.run_baseline("dbscan", scan, fill=False, min_samples=2)
    assert (raw[gt == 1] == -1).all() and (raw[gt == 0] == 0).all()
    assert (bl.run_baseline("dbscan", scan, min_samples=2) == 0).all()  # filled from the plane


def test_min_points_dissolves_small_segments():
    from test_engine import boxes_on_floor

    from lrgseg.pipeline import segment

    cloud = boxes_on_floor()
    counts = {m: len(np.unique(segment(cloud, voxel_size=0.05, method="normal", min_points=m))) for m in (0, 10, 400)}
    assert counts[0] >= counts[10] > counts[400] >= 1
    sizes = np.unique(segment(cloud, voxel_size=0.05, method="normal", min_points=400), return_counts=True)[1]
    assert sizes.min() > 400  # voxel points per segment exceed 400, so points do too


def test_drop_small_segments_and_nothing_to_fill_from(planes_and_box):
    scan, _ = planes_and_box
    labels = np.arange(len(scan)) // 10  # every segment has exactly 10 points: all too small
    assert (bl.drop_small_segments(labels) == -1).all()
    kept = bl.fill_unlabelled(scan, labels)  # nothing to fill from: the small segments stay as they are
    assert kept.min() == 0 and len(np.unique(kept)) == len(np.unique(labels))
    assert np.array_equal(np.unique(kept, return_inverse=True)[1], np.unique(labels, return_inverse=True)[1])
    assert (bl.drop_small_segments(np.array([5, 5, 5, 2, 2, -1]), min_size=2) == [0, 0, 0, -1, -1, -1]).all()


def test_fpfh_ignores_normal_signs_and_is_flat_on_a_plane():
    rng = np.random.default_rng(3)
    pts = plane([0, 0, 0], [1, 0, 0], [0, 1, 0], 0.4, 0.4, rng) / STEP
    normals = np.tile([0.0, 0.0, 1.0], (len(pts), 1)) + rng.normal(0, 0.01, (len(pts), 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    flipped = normals * rng.choice([-1.0, 1.0], (len(pts), 1))
    a = bl.fpfh_features(pts, normals, 2.0)
    assert np.allclose(a, bl.fpfh_features(pts, flipped, 2.0))
    assert a.shape == (len(pts), 33)
    assert np.einsum("ij,ij->i", a, a[:1]).min() > 0.95


def test_registry_parameters_and_errors(planes_and_box):
    scan, _ = planes_and_box
    assert set(bl.METHODS) == {"normal", "curvature", "color", "smoothness", "dbscan", "fpfh", "feature"}
    assert bl.default_params("smoothness") == {
        "angle": 10.0,
        "curvature": 0.05,
        "normals_k": 30,
        "neighbors_k": 30,
    }
    with pytest.raises(LrgsegError, match="unknown baseline 'watershed'"):
        bl.run_baseline("watershed", scan)
    with pytest.raises(LrgsegError, match="no parameter radius"):
        bl.run_baseline("normal", scan, radius=3)
    grey = prepare_scan(PointCloud.from_arrays(scan.points), STEP)
    with pytest.raises(LrgsegError, match="needs colour or intensity"):
        bl.run_baseline("color", grey)
    assert len(np.unique(bl.run_baseline("feature", grey))) > 1  # colour test skipped without colour


def test_segment_runs_a_baseline():
    from lrgseg.pipeline import segment

    rng = np.random.default_rng(4)
    xyz = np.concatenate(
        [
            plane([0, 0, 0], [1, 0, 0], [0, 1, 0], 0.4, 0.4, rng),
            plane([1.0, 0, 0], [1, 0, 0], [0, 1, 0], 0.4, 0.4, rng),
        ]
    )
    labels = segment(PointCloud.from_arrays(xyz), voxel_size=STEP, method="dbscan")
    assert labels.dtype == np.int32 and sorted(np.unique(labels)) == [0, 1]
