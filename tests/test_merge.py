"""Region-level merge: coplanar same-coloured pieces are joined across a gap; surfaces at an angle,
in another colour or off the plane are not."""

import numpy as np

from lrgseg.cloud import PointCloud
from lrgseg.core.features import prepare_scan
from lrgseg.grow.merge import merge_coplanar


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
