"""Streaming tiled segmentation of LAS/LAZ: chunks in and out, every byte kept, the same labels
whatever the number of workers, Dask, or the files a merge is split into."""

from __future__ import annotations

from pathlib import Path

import laspy
import numpy as np
import pytest
from conftest import UTM32N_WKT, one_error_line, run, sha256
from laspy.vlrs.vlrlist import VLRList
from test_tiling import scene  # noqa: F401  (the fixture)

from lrgseg import io
from lrgseg.evaluation.scores import scores
from lrgseg.pipeline import Segmenter, segment
from lrgseg.scale import tiled
from lrgseg.scale.merge import tile_copies
from lrgseg.tiling import segment_tiled

TILE = ["--tile-size", "7", "--tile-buffer", "1.5", "--voxel-size", "0.2", "--method", "dbscan", "-q"]


@pytest.fixture(scope="module")
def scene_las(tmp_path_factory, scene) -> Path:  # noqa: F811 (the imported fixture)
    """The tiling tests' 20 m scene (ground, walls, a slab and boxes across tile borders) as LAS 1.4
    point format 7 with a CRS, a VLR, an EVLR, colour and GPS time, points in random order."""
    header = laspy.LasHeader(point_format=7, version="1.4")
    header.scales, header.offsets = np.array([0.001] * 3), np.array([500000.0, 5_000_000.0, 0.0])
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(UTM32N_WKT))
    header.global_encoding.wkt = True
    header.vlrs.append(laspy.VLR("lrgseg_test", 7, "a custom vlr", b"hello vlr"))
    las = laspy.LasData(header)
    las.x, las.y, las.z = scene.xyz.T
    rng = np.random.default_rng(5)
    n = len(scene)
    las.intensity = rng.integers(0, 65535, n)
    las.red, las.green, las.blue = rng.integers(0, 65535, (3, n))
    las.gps_time = rng.uniform(0, 1e6, n)
    las.classification = rng.choice([0, 1, 3, 4, 5, 6], n)  # neither ground nor noise: every point is grown
    las.evlrs = VLRList([laspy.VLR("lrgseg_test", 9, "a custom evlr", b"hello evlr" * 10)])
    path = tmp_path_factory.mktemp("scale") / "scene.laz"
    las.write(str(path))
    return path


def _labels(path: Path) -> np.ndarray:
    return np.asarray(laspy.read(path).points.array["instance"])


def test_streamed_output_is_the_exact_writer_s_with_in_memory_labels(
    tmp_path: Path, capsys, scene_las: Path, monkeypatch
) -> None:
    """Read, binned and written in chunks of 997 points: the labels are the in-memory tiled run's, and
    the file is byte for byte what the in-memory writer makes of the input and those labels (every
    dimension, header, VLRs, EVLRs, CRS)."""
    monkeypatch.setattr(tiled, "CHUNK_POINTS", 997)
    before = sha256(scene_las)
    code, _, err = run(capsys, "segment", scene_las, "-o", tmp_path / "out.laz", "--workers", "1", *TILE)
    assert code == 0 and err == "" and sha256(scene_las) == before
    cloud = io.read(scene_las)
    expected = segment_tiled(Segmenter(tile_size=7.0, tile_buffer=1.5, voxel_size=0.2, method="dbscan"), cloud)
    assert np.array_equal(_labels(tmp_path / "out.laz"), expected)
    made = io.provenance_of(io.read(tmp_path / "out.laz"))
    assert made["method"] == "dbscan" and made["voxel_size"] == 0.2
    io.write(cloud, tmp_path / "ref.laz", labels=expected, provenance=made)
    assert sha256(tmp_path / "out.laz") == sha256(tmp_path / "ref.laz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.laz", "ref.laz"]  # the tile store is gone


def test_workers_and_dask_give_identical_labels(tmp_path: Path, capsys, scene_las: Path) -> None:
    pytest.importorskip("dask.distributed")
    runs = {"one": ["--workers", "1"], "two": ["--workers", "2"], "dask": ["--workers", "2", "--scheduler", "local"]}
    for name, args in runs.items():
        code, _, err = run(capsys, "segment", scene_las, "-o", tmp_path / f"{name}.laz", *args, *TILE)
        assert code == 0, err
    one = _labels(tmp_path / "one.laz")
    assert one.max() > 5
    assert np.array_equal(one, _labels(tmp_path / "two.laz"))
    assert np.array_equal(one, _labels(tmp_path / "dask.laz"))


def test_catalog_of_adjacent_files_is_their_merge(tmp_path: Path, capsys, scene_las: Path) -> None:
    """The merge cut into four files by quadrant: as a catalog they get the merge's labels, ids unique
    across files; one by one, every file is numbered from 0 and objects are cut at file borders."""
    las = laspy.read(scene_las)
    x, y = las.x - las.x.min(), las.y - las.y.min()
    quadrant = (x > 10).astype(int) * 2 + (y > 10)
    order = np.argsort(quadrant, kind="stable")
    merged = laspy.LasData(las.header.copy(), points=las.points[order])
    merged.evlrs = las.evlrs
    merged.write(str(tmp_path / "merge.laz"))
    parts = []
    for q in range(4):
        part = laspy.LasData(las.header.copy(), points=las.points[quadrant == q])
        part.evlrs = las.evlrs
        parts.append(tmp_path / "tiles" / f"q{q}.laz")
        parts[-1].parent.mkdir(exist_ok=True)
        part.write(str(parts[-1]))
    one = ["--workers", "1", *TILE]
    code, _, err = run(capsys, "segment", tmp_path / "merge.laz", "-o", tmp_path / "merge.out.laz", *one)
    assert code == 0, err
    code, _, err = run(capsys, "segment", *parts, "-o", tmp_path / "catalog", "--catalog", *one)
    assert code == 0, err
    catalog = np.concatenate([_labels(tmp_path / "catalog" / p.name) for p in parts])
    assert np.array_equal(catalog, _labels(tmp_path / "merge.out.laz"))
    code, _, err = run(capsys, "segment", *parts, "-o", tmp_path / "apart", *one)
    apart = [_labels(tmp_path / "apart" / p.name) for p in parts]
    assert code == 0 and all(a.min() == 0 for a in apart)


def test_catalog_takes_las_only(tmp_path: Path, capsys) -> None:
    code, _, err = run(capsys, "segment", tmp_path / "a.ply", "--catalog")
    assert code == 2 and "--catalog takes LAS/LAZ files only" in err


def test_auto_tile_size_from_memory_and_density() -> None:
    gib = 1 << 30
    few = 4 * tiled.TILE_POINTS - 1
    assert tiled.auto_tile_size(few, 1e6, workers=2, budget=4 * gib) is None  # fits, too few for 2 cores
    assert tiled.auto_tile_size(10_000_000, 1e6, workers=1, budget=64 * gib) is None  # fits, one core
    edge = tiled.auto_tile_size(10_000_000, 1e6, workers=2, budget=4 * gib)  # 10 points per unit^2
    assert edge == pytest.approx(np.sqrt(tiled.TILE_POINTS / 10), rel=0.05)  # two significant figures
    small = tiled.auto_tile_size(10_000_000, 1e6, workers=2, budget=gib // 4)  # memory caps the tile
    assert small < edge


def test_autzen_merge_tiled_agrees_with_one_pass(tmp_path: Path, shared_data: Path) -> None:
    """Real airborne LiDAR, two copies side by side, in 500 ft tiles: the continuity stitch keeps the
    untiled run's big ground segments whole (the ground grown, as segment_tiled grows every point)."""
    src = tmp_path / "autzen2.laz"
    tile_copies(shared_data / "las" / "autzen_trim.laz", src, 2, 1)
    cloud = io.read(src)
    whole = segment(cloud, method="smoothness", ground_instance=False)
    tiles = segment_tiled(Segmenter(tile_size=500.0, method="smoothness"), cloud)
    assert scores(whole, tiles)["ari"] > 0.99


def test_truncated_laz_is_one_error_and_leaves_nothing(tmp_path: Path, capsys, scene_las: Path) -> None:
    data = scene_las.read_bytes()
    cut = tmp_path / "cut.laz"
    cut.write_bytes(data[: len(data) * 2 // 3])
    code, _, err = run(capsys, "segment", cut, "-o", tmp_path / "out.laz", "--workers", "1", *TILE)
    assert code == 2 and "cut.laz" in one_error_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.laz"]  # no output, no tile store


def test_too_big_for_one_pass_is_tiled_without_flags(tmp_path: Path, capsys, scene_las: Path, monkeypatch) -> None:
    """With a memory budget a one-pass run would exceed, the file is tiled by itself, with the tile size
    chosen from the budget and the header's density; --tile-size 0 still forces one pass."""
    monkeypatch.setattr(tiled, "memory_budget", lambda: 20 << 20)
    args = ["--voxel-size", "0.2", "--method", "dbscan", "--workers", "1"]
    code, _, err = run(capsys, "segment", scene_las, "-o", tmp_path / "auto.laz", *args)
    assert code == 0 and "tiles of" in err
    header = laspy.open(scene_las).header
    size = tiled.auto_tile_size(header.point_count, float(np.prod(header.maxs[:2] - header.mins[:2])), 1)
    assert size is not None and f"tiles of {size:g}" in err
    expected = segment_tiled(Segmenter(tile_size=size, voxel_size=0.2, method="dbscan"), io.read(scene_las))
    assert np.array_equal(_labels(tmp_path / "auto.laz"), expected)
    code, _, err = run(capsys, "segment", scene_las, "-o", tmp_path / "one.laz", "--tile-size", "0", *args)
    assert code == 0 and "tiles of" not in err
    assert np.array_equal(_labels(tmp_path / "one.laz"), segment(io.read(scene_las), voxel_size=0.2, method="dbscan"))


def test_streamed_noise_takes_no_part(tmp_path: Path, capsys, scene_las: Path) -> None:
    """Points of an ignored class (noise, 7) and withheld points are labelled -1, as in one pass."""
    las = laspy.read(scene_las)
    noise = np.zeros(len(las.points), bool)
    noise[::50] = True
    las.classification[noise] = 7
    las.withheld[1::97] = 1
    src = tmp_path / "noisy.laz"
    las.write(str(src))
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "out.laz", "--workers", "1", *TILE)
    assert code == 0, err
    labels = _labels(tmp_path / "out.laz")
    out = noise | (np.asarray(las.withheld) > 0)
    assert (labels[out] == -1).all() and (labels[~out] >= 0).all()


def test_streamed_output_never_replaces_a_file_that_appeared_meanwhile(tmp_path: Path, scene_las: Path) -> None:
    """The streamed writer publishes without clobbering, as the one-pass writer does without --force."""
    from lrgseg.errors import OutputError

    dst = tmp_path / "out.laz"
    segmenter = Segmenter(tile_size=7.0, tile_buffer=1.5, voxel_size=0.2, method="dbscan")
    headers = tiled.las_headers([scene_las], "instance", False)
    dst.write_bytes(b"someone else's file")  # appears after the command's own checks
    with pytest.raises(OutputError, match="already exists"):
        tiled.segment_las(
            [scene_las],
            [dst],
            headers,
            segmenter,
            field="instance",
            workers=1,
            scheduler=None,
            progress=False,
            replace=False,
        )
    assert dst.read_bytes() == b"someone else's file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.laz"]  # no tile store, no temporary file left
