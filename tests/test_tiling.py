"""Tiled segmentation: the same partition as the untiled path, one id per object across tile borders."""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
from conftest import one_error_line, run

from lrgseg import io
from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.evaluation.scores import scores
from lrgseg.grow.postprocess import renumber_by_first_point
from lrgseg.pipeline import Segmenter, SegmentOptions, segment
from lrgseg.scale.stitch import continuity_pairs
from lrgseg.tiling import segment_tiled

VOXEL = 0.2
TILE, BUFFER = 7.0, 1.5  # the scene spans 20 m: tile borders at x, y = 7 and 14 from the minimum
CROSSING = (0, 1, 2, 3)  # ground, two walls and a slab over the corner (7, 14)


def _surface(rng: np.random.Generator, corner, u, v, spacing: float) -> np.ndarray:
    u, v = np.asarray(u, float), np.asarray(v, float)
    nu, nv = max(int(np.linalg.norm(u) / spacing), 1), max(int(np.linalg.norm(v) / spacing), 1)
    s, t = np.meshgrid((np.arange(nu) + rng.uniform(0.2, 0.8, nu)) / nu, (np.arange(nv) + 0.5) / nv)
    return np.asarray(corner, float) + s.reshape(-1, 1) * u + t.reshape(-1, 1) * v


def _box(rng: np.random.Generator, lo, size, spacing: float) -> np.ndarray:
    lo = np.asarray(lo, float)
    x, y, z = np.diag(np.asarray(size, float))
    faces = [(lo, x, y), (lo + z, x, y), (lo, x, z), (lo + y, x, z), (lo, y, z), (lo + x, y, z)]
    return np.concatenate([_surface(rng, c, u, v, spacing) for c, u, v in faces])


@pytest.fixture(scope="module")
def scene() -> PointCloud:
    """A 20 m square of ground with, floating 1 m above it (so that DBSCAN keeps them apart), two
    walls and a slab that cross tile borders and eight small boxes; UTM-sized coordinates."""
    rng = np.random.default_rng(3)
    spacing = 0.15
    parts = [
        _surface(rng, (0, 0, 0), (20, 0, 0), (0, 20, 0), spacing),
        _box(rng, (1, 3, 1), (17, 0.3, 2), spacing),  # crosses x = 7 and 14
        _box(rng, (10, 5, 1), (0.3, 14, 1.5), spacing),  # crosses y = 7 and 14
        _box(rng, (4, 10, 1), (5, 6, 0.3), spacing),
    ]  # over the tile corner (7, 14)
    for k, (x, y) in enumerate([(2, 6), (5, 7.5), (15, 6), (16, 12), (2, 17), (13, 18), (17, 17), (7.5, 1)]):
        parts.append(_box(rng, (x, y, 1 + 2 * (k % 2)), (0.8, 0.8, 0.8), spacing))
    instance = np.concatenate([np.full(len(p), k, np.int32) for k, p in enumerate(parts)])
    xyz = np.concatenate(parts) + rng.normal(0, 0.005, (len(instance), 3)) + [500_000.0, 5_000_000.0, 30.0]
    order = rng.permutation(len(xyz))
    return PointCloud.from_arrays(xyz[order], intensity=rng.uniform(0, 1, len(xyz)), instance=instance[order])


@pytest.mark.parametrize("method", ["oracle", "dbscan", "smoothness"])
def test_tiled_partition_matches_untiled(scene: PointCloud, method: str) -> None:
    truth_field = "instance" if method == "oracle" else None
    whole = segment(scene, voxel_size=VOXEL, method=method, truth_field=truth_field)
    tiled = segment(scene, voxel_size=VOXEL, method=method, truth_field=truth_field, tile_size=TILE, tile_buffer=BUFFER)
    assert tiled.dtype == np.int32 and tiled.shape == whole.shape
    assert scores(whole, tiled)["ari"] > (0.999 if method == "oracle" else 0.99)
    assert np.array_equal(np.unique(tiled), np.arange(tiled.max() + 1))  # 0..K-1, every point labelled
    assert np.array_equal(tiled, renumber_by_first_point(tiled))  # numbered by first point, as untiled
    if method == "oracle":  # the growing reproduces the truth, so every object has exactly one id
        gt = scene.fields["instance"]
        assert tiled.max() + 1 == gt.max() + 1
        assert all(len(np.unique(tiled[gt == k])) == 1 for k in range(gt.max() + 1))


def test_crossing_objects_are_split_without_stitching(scene: PointCloud) -> None:
    """The scene really crosses tile borders: with no pair allowed to merge, the crossing objects
    come out in pieces (one per tile they touch), and the others stay whole."""
    gt = scene.fields["instance"]
    oracle = Segmenter(tile_size=TILE, tile_buffer=BUFFER, voxel_size=VOXEL, method="oracle")
    labels = segment_tiled(oracle, scene, truth_field="instance", min_share=1.0)
    pieces = [len(np.unique(labels[gt == k])) for k in range(gt.max() + 1)]
    assert pieces[:4] == [9, 3, 3, 4]  # the ground over 3 x 3 tiles; the slab over the corner's 4
    assert set(pieces[4:]) == {1}


def test_non_finite_points_stay_unlabelled(scene: PointCloud) -> None:
    xyz = scene.xyz.copy()
    bad = np.zeros(len(xyz), bool)
    bad[::97] = True
    xyz[bad[:, None] & (np.arange(3) == 1)] = np.nan
    xyz[np.flatnonzero(bad)[::2], 2] = np.inf
    cloud = PointCloud.from_arrays(xyz, intensity=scene.intensity, instance=scene.fields["instance"])
    with pytest.warns(UserWarning, match="NaN/Inf"):
        labels = segment(cloud, voxel_size=VOXEL, method="oracle", truth_field="instance", tile_size=TILE)
    assert (labels[bad] == -1).all() and (labels[~bad] >= 0).all()
    assert np.array_equal(np.unique(labels[~bad]), np.arange(labels.max() + 1))
    assert scores(scene.fields["instance"][~bad], labels[~bad])["ari"] > 0.999


def test_workers_give_the_same_labels(scene: PointCloud) -> None:
    one = segment_tiled(Segmenter(tile_size=TILE, tile_buffer=BUFFER, voxel_size=VOXEL, method="dbscan"), scene)
    pool = segment_tiled(
        Segmenter(tile_size=TILE, tile_buffer=BUFFER, voxel_size=VOXEL, method="dbscan"), scene, workers=2
    )
    assert np.array_equal(one, pool)


def test_stray_points_in_their_own_tile() -> None:
    """A tile holding one lone point (fewer than two voxels) leaves it unlabelled; the rest is segmented."""
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 4, (3000, 2)), np.zeros(3000)]
    cloud = PointCloud.from_arrays(np.r_[plane, [[30.0, 30.0, 0.0]]])
    labels = segment(cloud, tile_size=5.0, voxel_size=0.2, method="dbscan", ground_instance=False)
    assert labels[-1] == -1 and (labels[:-1] == 0).all()


def test_continuity_pairs_join_each_segment_to_its_majority() -> None:
    a = np.array([0, 0, 0, 0, 1, 1, 1, 2, 2, -1, 3, 3])
    b = np.array([5, 5, 5, 6, 7, 7, -1, 8, 9, 9, 4, 4])
    # 0: 3 of 4 in 5; 1: 2 of 3 in 7 (-1 counts in the total); 2: 1 of 2 each, not above half; 3: all in 4
    assert continuity_pairs(a, b).tolist() == [[0, 5], [1, 7], [3, 4]]
    assert continuity_pairs(a, b, min_share=0.7).tolist() == [[0, 5], [3, 4]]
    assert continuity_pairs(np.array([1, 1]), np.array([9, 8]), min_share=0.4).tolist() == [[1, 8]]  # tie: smaller
    assert continuity_pairs(a[:0], b[:0]).shape == (0, 2)


def test_tiling_options_are_checked() -> None:
    assert not SegmentOptions().tiled and not SegmentOptions(tile_size=0).tiled
    assert SegmentOptions(tile_size=50).tile_buffer == 10.0
    assert SegmentOptions(tile_size=50, tile_buffer=0).tile_buffer == 0.0
    for size, buffer in [(-1, None), (float("nan"), None), (float("inf"), None), (50, 25), (50, -1), (0, 3)]:
        with pytest.raises(LrgsegError):
            SegmentOptions(tile_size=size, tile_buffer=buffer)


def test_tile_smaller_than_ten_voxels_is_refused(scene: PointCloud) -> None:
    with pytest.raises(LrgsegError, match="10 voxels"):
        segment(scene, voxel_size=VOXEL, method="dbscan", tile_size=1.0)


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tile-size", "-5"], "--tile-size -5: must be a positive number"),
        (["--tile-size", "nan"], "--tile-size nan"),
        (["--tile-buffer", "2"], "--tile-buffer needs --tile-size"),
        (["--tile-size", "0", "--tile-buffer", "2"], "--tile-buffer needs --tile-size above 0 (--tile-size 0 is one"),
        (["--tile-size", "10", "--tile-buffer", "6"], "--tile-buffer 6: must be at least 0 and below half"),
    ],
)
def test_cli_checks_tiling_before_reading(tmp_path: Path, capsys, args: list[str], message: str) -> None:
    missing = tmp_path / "absent.ply"  # never read: the options are refused first
    code, _, err = run(capsys, "segment", missing, *args)
    assert code == 2 and message in one_error_line(err)


def test_cli_tiled_segment(tmp_path: Path, capsys, scene: PointCloud) -> None:
    src = tmp_path / "scene.npz"
    io.write(scene, src)
    code, _, err = run(
        capsys,
        "segment",
        src,
        "--method",
        "dbscan",
        "--voxel-size",
        str(VOXEL),
        "--tile-size",
        str(TILE),
        "--tile-buffer",
        str(BUFFER),
        "--field",
        "pred",
        "-q",
    )
    assert code == 0 and err == ""
    written = io.read(tmp_path / "scene.lrgseg.npz").fields["pred"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        expected = segment_tiled(
            Segmenter(tile_size=TILE, tile_buffer=BUFFER, voxel_size=VOXEL, method="dbscan"), scene
        )
    assert np.array_equal(written, expected)


def _two_tiles(tile0: list[tuple], tile1: list[tuple]) -> np.ndarray:
    """Stitch two hand-made tile results on a line of 20 points (x = 0.5 .. 19.5) in tiles [0, 10) and
    [10, 20) with 2 of buffer; each tile's segments as (first point, last point, seed x, curvature).
    Returns the final label of every point, stitched in both orders (which must agree)."""
    from lrgseg.scale.binning import TileGrid
    from lrgseg.scale.stitch import SEED, Stitcher, TileLabels

    grid = TileGrid((0.0, 0.0), 10.0, 2.0, 2, 1)
    x = np.arange(20) + 0.5

    def result(tile: int, segments: list[tuple]) -> TileLabels:
        extent = (x <= 12) if tile == 0 else (x >= 8)
        labels = np.full(20, -1, np.int32)
        seeds = np.zeros(len(segments), SEED)
        for k, (lo, hi, seed_x, curvature) in enumerate(segments):
            labels[lo : hi + 1] = k
            seeds[k] = (curvature, int(seed_x * 10), (seed_x, 0.0))
        core = (x < 10) if tile == 0 else (x >= 10)
        band = extent & (np.abs(x - 10) <= 2)
        edge = (x > 11.4) if tile == 0 else (x < 8.6)
        return TileLabels(
            np.flatnonzero(core), labels[core], np.flatnonzero(band), labels[band], core[band], edge[band], seeds
        )

    outs = []
    for order in ((0, 1), (1, 0)):
        nodes = np.full(20, -1, np.int32)
        stitcher = Stitcher(nodes, grid, lambda t: [1 - t])
        for tile in order:
            stitcher.add(tile, result(tile, tile0 if tile == 0 else tile1))
        outs.append(stitcher.table()[nodes])
    assert np.array_equal(outs[0], outs[1])
    return outs[0]


def test_stitch_gives_shared_points_to_the_earlier_seed_the_core_tile_could_not_see() -> None:
    # tile 1's segment (seed at 17.5, first in the order) runs into tile 0's core at point 9 and
    # stops there: it takes point 9; tile 0's segment grew later and stays apart
    labels = _two_tiles([(0, 11, 0.5, 0.5)], [(8, 8, 8.5, 0.9), (9, 19, 17.5, 0.0)])
    assert labels.tolist() == [0] * 9 + [1] * 11


def test_stitch_joins_an_earlier_segment_its_buffer_cut_off() -> None:
    # the same segment reaches the outer edge of tile 1's buffer: it would have grown on, one instance
    labels = _two_tiles([(0, 11, 0.5, 0.5)], [(8, 19, 17.5, 0.0)])
    assert labels.tolist() == [0] * 20


def test_stitch_never_joins_a_later_segment_that_ran_into_an_earlier_one() -> None:
    # tile 0's segment is first and takes point 10 from tile 1's; tile 1's, grown later, stopped there
    labels = _two_tiles([(0, 10, 0.5, 0.0), (11, 11, 11.5, 0.9)], [(8, 19, 17.5, 0.5)])
    assert labels.tolist() == [0] * 11 + [1] * 9
