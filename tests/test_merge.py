"""Region-level clean-up after growing: coplanar same-coloured pieces are joined across a gap (surfaces
at an angle, in another colour or off the plane are not), and a plane takes back the points the
segments beside it took (not those of a segment lying on it, nor of a surface at an angle)."""

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.core.features import prepare_scan
from lrgseg.grow.merge import merge_coplanar, reclaim_plane_points


def _patch(rng, x0, x1, z=0.0, n=3000):
    return np.column_stack([rng.uniform(x0, x1, n), rng.uniform(0, 2, n), np.full(n, z) + rng.normal(0, 0.003, n)])


def _scene():
    """A floor in two pieces 0.4 m apart (an occluder's gap), a wall standing on the first piece,
    a coplanar rug in another colour beside the second, and a step 15 cm above the floor."""
    rng = np.random.default_rng(0)
    floor_a, floor_b = _patch(rng, 0, 2), _patch(rng, 2.4, 4)
    wall = np.column_stack([rng.uniform(0, 2, 3000), np.full(3000, 2.0), rng.uniform(0.05, 2, 3000)])
    rug, step = _patch(rng, 4.1, 5), _patch(rng, -1.5, -0.1, z=0.15)
    parts = [floor_a, floor_b, wall, rug, step]
    grey, red = [0.5, 0.5, 0.5], [0.8, 0.2, 0.2]
    colours = [grey, grey, grey, red, grey]
    xyz = np.concatenate(parts)
    rgb = np.concatenate([np.tile(c, (len(p), 1)) for p, c in zip(parts, colours)]).astype(np.float32)
    truth = np.concatenate([np.full(len(p), k) for k, p in enumerate(parts)])
    scan = prepare_scan(PointCloud.from_arrays(xyz, colors=rgb), 0.1)
    return scan, truth[scan.grid.kept]


def test_pieces_of_one_plane_are_joined_across_a_gap_and_nothing_else():
    scan, pieces = _scene()
    out = merge_coplanar(scan, pieces)
    assert out[pieces == 0][0] == out[pieces == 1][0]  # the two floor pieces
    groups = {int(out[pieces == k][0]) for k in range(5)}
    assert len(groups) == 4  # wall (at an angle), rug (colour) and step (off the plane) stay apart
    assert all(len(np.unique(out[pieces == k])) == 1 for k in range(5))


def test_a_small_gap_setting_keeps_separated_pieces_apart_and_unlabelled_points_stay():
    scan, pieces = _scene()
    assert len(np.unique(merge_coplanar(scan, pieces, max_gap=1.8))) == 5
    pieces = pieces.copy()
    pieces[:10] = -1
    out = merge_coplanar(scan, pieces)
    assert np.all(out[:10] == -1)
    assert np.array_equal(merge_coplanar(scan, np.full(len(pieces), -1)), np.full(len(pieces), -1))


def test_a_plane_takes_back_the_points_a_box_took_and_leaves_a_rug_and_a_wall():
    rng = np.random.default_rng(1)
    floor = _patch(rng, 0, 4, n=12000)
    floor = floor[~((abs(floor[:, 0] - 1.75) < 0.25) & (abs(floor[:, 1] - 1.0) < 0.25))]  # under the box
    u, v = rng.uniform(-0.25, 0.25, (2, 4000))
    h = rng.uniform(0.02, 0.5, 4000)
    box = np.concatenate(
        [
            np.column_stack([1.75 + u, 1.0 + np.sign(v) * 0.25, h]),  # two sides
            np.column_stack([1.75 + np.sign(u) * 0.25, 1.0 + v, h]),  # the other two
            np.column_stack([1.75 + u, 1.0 + v, np.full(4000, 0.5)]),  # the top
        ]
    )
    wall = np.column_stack([rng.uniform(0, 4, 4000), np.full(4000, 2.0), rng.uniform(0.05, 1.5, 4000)])
    xyz = np.concatenate([floor, box, wall])
    scan = prepare_scan(PointCloud.from_arrays(xyz), 0.1)
    kind = np.concatenate([np.zeros(len(floor)), np.ones(len(box)), np.full(len(wall), 3)])[scan.grid.kept]
    at = xyz[scan.grid.kept]
    on_floor = kind == 0
    ring = on_floor & (abs(at[:, 0] - 1.75) < 0.45) & (abs(at[:, 1] - 1.0) < 0.45)  # floor the box grew into
    rug = on_floor & (at[:, 0] > 3.0) & (at[:, 1] < 1.0)
    labels = kind.astype(np.int64)
    labels[ring], labels[rug] = 1, 2
    out = reclaim_plane_points(scan, labels)
    assert ring.sum() > 50 and np.mean(out[ring] == 0) > 0.85  # back to the floor (the box's own edge voxels may stay)
    assert np.all(out[(kind == 1) & (at[:, 2] > 0.05)] == 1)  # the box above its bottom voxel layer stays
    assert np.all(out[kind == 3] == 3)  # a wall stands at an angle to the floor
    assert np.all(out[rug] == 2)  # a segment lying on the plane is the coplanar merge's to judge
    assert np.array_equal(reclaim_plane_points(scan, np.full(len(labels), -1)), np.full(len(labels), -1))
