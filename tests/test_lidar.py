"""LiDAR-native behaviour (issue 20): extra bytes kept as stored, no_data, classes, units, provenance,
preview, split and stats."""

from __future__ import annotations

import csv
import io as text_io
import json
import warnings
from pathlib import Path

import laspy
import numpy as np
import plyfile
import pytest
from conftest import make_las, make_ply, one_error_line, run, sha256

import lrgseg
from lrgseg import io
from lrgseg.classes import parse_classes, put_back, selection
from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.io import las_records as lr
from lrgseg.pipeline import Segmenter, SegmentOptions

DBL_MAX = np.finfo(np.float64).max


def tree_las(path: Path, n: int = 400) -> Path:
    """A LAS 1.2 file like lidR's MixedConifer: a float64 ``treeID`` extra dimension with a declared
    no_data (DBL_MAX) on the ground, a second extra dimension, ground (2), vegetation (5) and noise (7)."""
    header = laspy.LasHeader(point_format=1, version="1.2")
    header.scales, header.offsets = np.array([0.01] * 3), np.array([481000.0, 3812000.0, 0.0])
    header.add_extra_dims(
        [
            laspy.ExtraBytesParams("treeID", np.float64, description="An ID for each tree", no_data=[DBL_MAX]),
            laspy.ExtraBytesParams("height", np.float32, description="above ground"),
        ]
    )
    las = laspy.LasData(header)
    rng = np.random.default_rng(3)
    x, y = rng.uniform(0, 30, n), rng.uniform(0, 30, n)
    classes = np.where(np.arange(n) % 3 == 0, 2, 5).astype(np.uint8)
    classes[::37] = 7
    z = np.where(classes == 2, 0.0, rng.uniform(2, 20, n))
    las.x, las.y, las.z = 481000 + x, 3812000 + y, z
    las.classification = classes
    las.treeID = np.where(classes == 2, DBL_MAX, np.floor(x / 10) + 1)
    las.height = z.astype(np.float32)
    las.write(str(path))
    return path


def descriptor_bytes(path: Path) -> list[bytes]:
    vlrs, _ = lr.read_file_records(path)
    eb = next(r for r in vlrs if r.key == lr.EXTRA_BYTES)
    return lr.descriptors(eb.data)


@pytest.fixture
def fake_segment(monkeypatch: pytest.MonkeyPatch) -> list[PointCloud]:
    """The growing (below the class selection) replaced by a split at the mean x; returns the clouds
    it was given."""
    seen: list[PointCloud] = []

    def segment(self, cloud, truth_field, progress):
        seen.append(cloud)
        return (cloud.xyz[:, 0] > cloud.xyz[:, 0].mean()).astype(np.int32)

    monkeypatch.setattr(Segmenter, "_segment_points", segment)
    return seen


# --- 1, 2: extra bytes ------------------------------------------------------------------------------


def test_input_descriptors_are_kept_byte_for_byte_and_one_is_appended(tmp_path: Path) -> None:
    src = tree_las(tmp_path / "trees.las")
    before = descriptor_bytes(src)
    cloud = io.read(src)
    labels = np.arange(len(cloud), dtype=np.int32) % 5 - 1
    io.write(cloud, tmp_path / "out.laz", labels=labels)
    after = descriptor_bytes(tmp_path / "out.laz")
    assert after[:-1] == before  # options, no_data, min/max, description: as stored
    assert lr.descriptor_name(after[-1]) == "instance"


def test_records_added_or_changed_in_python_are_written(tmp_path: Path) -> None:
    """Stored bytes are used only for records the cloud still has unchanged."""
    src = make_las(tmp_path / "tile.las")
    cloud = io.read(src)
    vlrs = cloud.source.header.vlrs
    vlrs[[v.user_id for v in vlrs].index("lrgseg_test")].record_data = b"changed"
    vlrs.append(laspy.VLR("mine", 3, "added in python", b"new"))
    io.write(cloud, tmp_path / "out.las", labels=np.zeros(len(cloud), np.int32))
    written = {r.key: r.data for r in lr.read_file_records(tmp_path / "out.las")[0]}
    assert written[("lrgseg_test", 7)] == b"changed" and written[("mine", 3)] == b"new"
    stored = {r.key: r for r in lr.read_file_records(src)[0]}
    assert lr.read_file_records(tmp_path / "out.las")[0][0] == stored[("LASF_Projection", 2112)]  # the WKT as stored


def test_the_label_descriptor_has_true_statistics(tmp_path: Path) -> None:
    src = make_las(tmp_path / "tile.las")
    io.write(io.read(src), tmp_path / "out.las", labels=np.arange(600, dtype=np.int32) % 199 - 1)
    label = laspy.read(tmp_path / "out.las").header.vlrs.get("ExtraBytesVlr")[0].extra_bytes_structs[-1]
    assert (label.min[0], label.max[0], label.no_data[0]) == (0, 197, -1)
    assert label.options == 0b111
    assert label.description.rstrip(b"\0").decode() == f"lrgseg instance id {lrgseg.__version__}"


def test_mixedconifer_treeid_descriptor_survives_segment(
    shared_data: Path, tmp_path: Path, capsys, fake_segment
) -> None:
    """The issue's case on the real file: treeID keeps options 7, no_data 1.8e308, min 1, max 205."""
    src = shared_data / "las" / "MixedConifer.laz"
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "out.laz", "-q")
    assert code == 0, err
    tree = laspy.read(tmp_path / "out.laz").header.vlrs.get("ExtraBytesVlr")[0].extra_bytes_structs[0]
    assert tree.options == 7 and tree.no_data[0] == DBL_MAX and (tree.min[0], tree.max[0]) == (1, 205)


def test_every_shared_las_file_comes_back_from_segment_with_its_records(shared_data: Path, tmp_path: Path) -> None:
    """Every VLR and EVLR byte identical (record headers included) except the Extra Bytes VLR, which
    gains exactly one descriptor; besides it only the lrgseg provenance VLR and LAZ's own laszip VLR
    are new, and COPC's index records go (the output is plain LAZ)."""
    import subprocess
    import sys

    files = sorted((shared_data / "las").glob("*.la[sz]"))
    copc = [f for f in files if f.name.endswith(".copc.laz")]
    for group, folder in ((([f for f in files if f not in copc]), tmp_path / "plain"), (copc, tmp_path / "copc")):
        code = "import sys; from lrgseg.cli import main; sys.exit(main())"
        proc = subprocess.run(
            [sys.executable, "-c", code, "segment", *map(str, group), "-o", str(folder), "--method", "normal", "-q"],
            capture_output=True,
            text=True,
            check=False,
        )
        assert proc.returncode == 0, proc.stderr
    for src in files:
        out = tmp_path / ("copc" if src in copc else "plain") / src.name.replace(".copc", "")
        a_vlrs, a_evlrs = lr.read_file_records(src)
        b_vlrs, b_evlrs = lr.read_file_records(out)
        dropped = {lr.LASZIP, *lr.COPC}
        a_vlrs = [r for r in a_vlrs if r.key not in dropped]
        b_vlrs = [r for r in b_vlrs if r.key not in (lr.LASZIP, lr.PROVENANCE)]
        assert [r for r in b_evlrs] == [r for r in a_evlrs if r.key not in dropped], src.name
        eb_a = next((r for r in a_vlrs if r.key == lr.EXTRA_BYTES), None)
        eb_b = next(r for r in b_vlrs if r.key == lr.EXTRA_BYTES)
        assert [r for r in b_vlrs if r is not eb_b] == [r for r in a_vlrs if r is not eb_a], src.name
        old = eb_a.data if eb_a is not None else b""
        assert eb_b.data[: len(old)] == old and len(eb_b.data) == len(old) + lr.DESCRIPTOR, src.name
        if eb_a is not None:
            assert (eb_b.header[:20], eb_b.header[22:]) == (eb_a.header[:20], eb_a.header[22:]), src.name
        assert sum(r.key == lr.PROVENANCE for r in lr.read_file_records(out)[0]) == 1, src.name


# --- 3: no_data -------------------------------------------------------------------------------------


def test_declared_no_data_and_nan_are_no_instance(tmp_path: Path, capsys) -> None:
    src = tree_las(tmp_path / "trees.las")
    cloud = io.read(src)
    assert cloud.no_data == {"treeID": DBL_MAX}
    with pytest.warns(UserWarning, match="taken as -1"):
        labels = cloud.labels("treeID")
    ground = cloud.fields["classification"] == 2
    assert (labels[ground] == -1).all() and (labels[~ground] >= 1).all()
    with pytest.warns(UserWarning, match="1 points with non-finite values"):
        scores = lrgseg.evaluate(np.array([0.0, 0.0, np.nan, 1.0]), np.array([0, 0, 1, 1]))
    assert 0 <= scores["nmi"] <= 1
    io.write(cloud, tmp_path / "pred.las", labels=(cloud.xyz[:, 0] > cloud.xyz[:, 0].mean()).astype(np.int32))
    code, out, err = run(capsys, "evaluate", tmp_path / "pred.las", "--gt-field", "treeID")
    assert code == 0, err
    assert "no_data 1.79769e+308" in err and "taken as -1" in err and "pred" in out


# --- 4: classes -------------------------------------------------------------------------------------


def test_class_selection_and_putting_labels_back() -> None:
    cloud = PointCloud.from_arrays(
        np.zeros((6, 3)),
        classification=np.array([1, 2, 7, 2, 18, 5], np.uint8),
        withheld=np.array([0, 0, 0, 0, 0, 1], np.uint8),
    )
    keep, ground = selection(cloud)  # default: noise and withheld out, the ground one instance
    assert keep.tolist() == [True, False, False, False, False, False] and ground.tolist() == [0, 1, 0, 1, 0, 0]
    keep, ground = selection(cloud, ground_instance=False)  # the ground grown like any class
    assert keep.tolist() == [True, True, False, True, False, False] and ground is None
    keep, ground = selection(cloud, parse_classes("2,7"))  # an ignored ground is not given an instance
    assert keep.tolist() == [True, False, False, False, True, False] and ground is None
    keep, ground = selection(cloud, parse_classes("2"), ground_instance=True)
    assert keep.tolist() == [True, False, True, False, True, False] and ground.tolist() == [0, 1, 0, 1, 0, 0]
    assert put_back(np.array([0, 1, 1]), keep, ground, 6).tolist() == [0, 2, 1, 2, 1, -1]
    assert parse_classes("none") == () and parse_classes(" 18,2,7 ") == (2, 7, 18)
    for bad in ("ground", "2,300", [2.5]):
        with pytest.raises(LrgsegError, match="ignore_classes") as exc:
            parse_classes(bad)
        assert exc.value.param == "ignore_classes"


def test_class_settings_are_segment_options() -> None:
    """Every front end (CLI, PDAL, Open3D, tiling) takes them from SegmentOptions."""
    assert SegmentOptions(ignore_classes="7, 2").ignore_classes == "2,7"  # kept canonical
    assert SegmentOptions(ignore_classes=[18]).ignored_classes == (18,)
    assert SegmentOptions().ignored_classes == (7, 18) and SegmentOptions(ignore_classes="none").ignored_classes == ()
    parsed = SegmentOptions.from_mapping({"ground_instance": "true", "ignore_classes": "none"}, parse_strings=True)
    assert parsed.ground_instance is True and parsed.ignored_classes == ()  # "none" is no class, not the default
    with pytest.raises(LrgsegError, match="ground_instance"):
        SegmentOptions(ground_instance="yes")
    with pytest.raises(LrgsegError, match="contradict") as exc:  # checked before any file is read
        SegmentOptions(ignore_classes="2,7", ground_instance=True)
    assert exc.value.param == "ground_instance"


def test_segment_ignore_classes_and_ground_instance(tmp_path: Path, capsys, fake_segment) -> None:
    src = tree_las(tmp_path / "trees.las")
    classes = io.read(src).fields["classification"]
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "a.las", "-q")
    assert code == 0, err
    labels = np.asarray(laspy.read(tmp_path / "a.las")["instance"])
    assert (labels[classes == 7] == -1).all() and (labels[classes != 7] >= 0).all()  # noise out by default
    assert set(labels[classes == 2]) == {2} and set(labels[classes == 5]) == {0, 1}  # the ground: one instance
    assert len(fake_segment[-1]) == int((classes == 5).sum())  # and no part in growing
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "g.las", "--no-ground-instance", "-q")
    assert code == 0, err
    assert len(fake_segment[-1]) == int(np.isin(classes, (2, 5)).sum())  # the ground grown with the rest
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "b.las", "--ignore-classes", "2,7,18", "-q")
    assert code == 0, err
    labels = np.asarray(laspy.read(tmp_path / "b.las")["instance"])
    assert (labels[classes != 5] == -1).all() and set(labels[classes == 5]) == {0, 1}
    assert len(fake_segment[-1]) == int((classes == 5).sum())  # the ground took no part in growing
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "c.las", "--ground-instance", "-q")
    assert code == 0, err
    labels = np.asarray(laspy.read(tmp_path / "c.las")["instance"])
    assert set(labels[classes == 2]) == {2} and set(labels[classes == 5]) == {0, 1}
    ply = make_ply(tmp_path / "scan.ply")
    code, _, err = run(capsys, "segment", ply, "--ignore-classes", "2", "-q")
    assert code == 2 and "has no classification field" in one_error_line(err)
    code, _, err = run(capsys, "segment", ply, "--ignore-classes", "none", "--no-ground-instance", "-q")
    assert code == 0, err  # what a file without classes does anyway: a mixed batch may ask for it
    code, _, err = run(capsys, "segment", src, "--ignore-classes", "2,foo", "-q")
    assert code == 2 and "--ignore-classes '2,foo': give class numbers" in one_error_line(err)


@pytest.mark.parametrize("tiles", [[], ["--tile-size", "10"]])
def test_a_file_of_ground_alone_is_one_instance(tmp_path: Path, capsys, tiles: list[str]) -> None:
    """A ground-only tile of a survey is not "nothing to segment": its ground is one instance, in
    one pass and in tiles."""
    src = tree_las(tmp_path / "trees.las")
    las = laspy.read(src)
    las.classification[:] = 2
    las.write(str(tmp_path / "ground.las"))
    code, _, err = run(
        capsys, "segment", tmp_path / "ground.las", "-o", tmp_path / "out.las", "--method", "normal", "-q", *tiles
    )
    assert code == 0, err
    out = laspy.read(tmp_path / "out.las")
    assert set(np.asarray(out["instance"])) == {0}
    code, _, err = run(capsys, "segment", tmp_path / "ground.las", "--ignore-classes", "2", "-f", "-q", *tiles)
    assert code == 2 and "every point is of an ignored class" in one_error_line(err)
    las.classification[:] = 5
    las.write(str(tmp_path / "none.las"))
    args = ["--method", "normal", "--voxel-size", "0.5", "--ground-instance"]
    code, _, err = run(capsys, "segment", tmp_path / "none.las", *args, *tiles)
    assert code == 0 and "no point is of class 2 (ground), so --ground-instance does nothing" in err
    las.classification[:] = 1  # says nothing: the ground is estimated, in one pass and in tiles
    las.write(str(tmp_path / "raw.las"))
    code, _, err = run(capsys, "segment", tmp_path / "raw.las", *args, *tiles)
    assert code == 0 and "no point is of class 2" not in err


def test_an_unclassified_outdoor_scan_has_its_ground_estimated(tmp_path: Path, capsys) -> None:
    """Without a classification an outdoor scan's ground is estimated (lrgseg.ground) and is one
    instance, the last id; a room-sized scan, and ground_instance=False, grow it; feet or metres give
    the same ground."""
    from lrgseg.ground import estimate_ground
    from lrgseg.synth import generate_scene
    from lrgseg.synth.semantics import GROUND

    scene = generate_scene("outdoor", 3, points_scale=0.1)
    xyz = scene.local_xyz()
    truth = scene.fields["semantic"] == GROUND
    ground = estimate_ground(xyz)
    assert (truth & ~ground).sum() <= 0.01 * truth.sum() and (ground & ~truth).sum() <= 0.03 * ground.sum()
    assert np.array_equal(estimate_ground(xyz / 0.3048, "foot"), ground)
    cloud = PointCloud.from_arrays(xyz)
    labels = Segmenter(method="normal", voxel_size=0.5).segment(cloud)
    assert np.array_equal(labels == labels.max(), ground)
    grown = Segmenter(method="normal", voxel_size=0.5, ground_instance=False).segment(cloud)
    assert not np.array_equal(grown == grown.max(), ground)
    io.write(PointCloud.from_arrays(scene.xyz, classification=np.ones(len(xyz), np.uint8)), tmp_path / "raw.las")
    whole = Segmenter(method="normal", voxel_size=0.5).segment(io.read(tmp_path / "raw.las"))
    assert np.array_equal(whole == whole.max(), ground)  # a LAS whose classes say nothing: the same ground
    code, _, err = run(
        capsys,
        "segment",
        tmp_path / "raw.las",
        "--method",
        "normal",
        "--voxel-size",
        "0.5",
        "--tile-size",
        "25",
        "-o",
        tmp_path / "tiled.las",
    )
    assert code == 0 and "estimated (the scan has no classification), one instance" in err
    tiled = np.asarray(laspy.read(tmp_path / "tiled.las")["instance"])
    assert np.array_equal(tiled == tiled.max(), ground)  # streamed in tiles: the one-pass run's ground
    assert io.provenance_of(io.read(tmp_path / "tiled.las"))["ground"] == "estimated"
    room = xyz[(xyz[:, 0] < xyz[:, 0].min() + 10) & (xyz[:, 1] < xyz[:, 1].min() + 10)]
    small = PointCloud.from_arrays(room)
    options = {"method": "normal", "voxel_size": 0.5}
    assert np.array_equal(
        Segmenter(**options).segment(small), Segmenter(**options, ground_instance=False).segment(small)
    )


def test_estimated_ground_edge_cases() -> None:
    """All ground but a stray point: the ground instance and the stray unlabelled, no error; a stray
    point kilometres away: the raster would be mostly empty, so the ground is grown with a warning;
    noise classes do not count as a classification."""
    rng = np.random.default_rng(0)
    plane = np.c_[rng.uniform(0, 60, (4000, 2)), rng.normal(0, 0.01, 4000)]
    options = {"method": "normal", "voxel_size": 0.5}
    for extra in ([[30.0, 30.0, 5.0]], [[np.nan, 1.0, 1.0]]):
        labels = Segmenter(**options).segment(PointCloud.from_arrays(np.r_[plane, extra]))
        assert (labels[:-1] == 0).all() and labels[-1] == -1
    far = PointCloud.from_arrays(np.r_[plane, [[30_000.0, 30_000.0, 0.0]]])
    with pytest.warns(UserWarning, match="spread too thinly for the ground filter"):
        labels = Segmenter(**options).segment(far)
    assert len(np.unique(labels[:-1])) > 1  # grown
    noisy = PointCloud.from_arrays(
        np.r_[plane, [[30.0, 30.0, 9.0]]], classification=np.r_[np.ones(4000), 7].astype(np.uint8)
    )
    labels = Segmenter(**options).segment(noisy)
    assert (labels[:-1] == 0).all() and labels[-1] == -1  # noise left out, the ground estimated


# --- 5: units ---------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("wkt", "unit"),
    [
        (
            'PROJCS["NAD83 / NM Central (ftUS)",GEOGCS["NAD83",UNIT["degree",0.0174]],UNIT["US survey foot",0.3048]]',
            "US survey foot",
        ),
        (
            'COMPD_CS["x",PROJCS["y",GEOGCS["z",UNIT["degree",1]],UNIT["Foot_US",0.3048]],VERT_CS["v",UNIT["metre",1]]]',
            "US survey foot",
        ),
        (
            'PROJCRS["WGS 84 / UTM 23S",BASEGEOGCRS["WGS 84",ANGLEUNIT["degree",0.017]],CONVERSION["u",'
            'PARAMETER["k",0.9996,SCALEUNIT["unity",1]],PARAMETER["E",500000,LENGTHUNIT["foot",0.3]]],CS[Cartesian,2],'
            'AXIS["(E)",east,LENGTHUNIT["metre",1]],AXIS["(N)",north,LENGTHUNIT["metre",1]]]',
            "metre",
        ),
        ('GEOGCS["WGS 84",DATUM["WGS_1984"],UNIT["degree",0.0174]]', "degree"),
    ],
)
def test_linear_unit_from_wkt(tmp_path: Path, wkt: str, unit: str) -> None:
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(wkt))
    assert io.las.linear_unit(header) == unit


def test_degrees_are_warned_of(tmp_path: Path, capsys) -> None:
    """A CRS in degrees (longitude, latitude, height in metres) has no one voxel length: a warning,
    not a refusal (such a CRS is often a wrong label on local coordinates, as laspy's simple1_4.las)."""
    src = make_las(tmp_path / "tile.las")
    las = laspy.read(src)
    las.header.vlrs = [v for v in las.header.vlrs if not isinstance(v, laspy.vlrs.known.WktCoordinateSystemVlr)]
    geographic = 'GEOGCS["WGS 84",DATUM["WGS_1984"],UNIT["degree",0.0174]]'
    las.header.vlrs.append(laspy.vlrs.known.WktCoordinateSystemVlr(geographic))
    las.write(str(tmp_path / "geo.las"))
    for tiles in ([], ["--tile-size", "10"]):
        code, _, err = run(capsys, "segment", tmp_path / "geo.las", "--method", "normal", "-f", "-q", *tiles)
        assert code == 0 and err.count("its CRS gives longitude and latitude in degrees") == 1, (tiles, err)


def test_linear_unit_from_geotiff_keys() -> None:
    header = laspy.LasHeader(point_format=3, version="1.2")
    keys = laspy.vlrs.known.GeoKeyDirectoryVlr()
    keys.geo_keys_header.number_of_keys = 2
    keys.geo_keys = [
        laspy.vlrs.geotiff.GeoKeyEntryStruct(3072, 0, 1, 2992),
        laspy.vlrs.geotiff.GeoKeyEntryStruct(3076, 0, 1, 9002),
    ]
    header.vlrs.append(keys)
    assert io.las.linear_unit(header) == "foot"


def test_voxel_size_is_printed_in_the_file_unit_and_info_shows_it(tmp_path: Path, capsys) -> None:
    src = make_las(tmp_path / "tile.las")  # WGS 84 / UTM 32N: metres
    code, _, err = run(capsys, "segment", src, "--method", "normal", "--voxel-size", "0.2")
    assert code == 0, err
    assert "lrgseg: voxel size 0.2 m, as given" in err
    code, out, _ = run(capsys, "info", tmp_path / "tile.lrgseg.las")
    assert code == 0 and "  unit       metre" in out
    assert "seed 0, voxel_size 0.2 m" in out  # a zero is shown, not dropped
    for target in ("tile.ply", "tile.npz"):  # converted, the file keeps the WKT and so its unit
        code, _, err = run(capsys, "convert", src, tmp_path / target, "-q")
        assert code == 0, err
        assert io.linear_unit(io.read(tmp_path / target)) == "metre"


def _help(command: str) -> dict[str, str]:
    import typer

    from lrgseg.cli import app

    params = typer.main.get_command(app).commands[command].params
    return {p.name: p.help or "" for p in params}


def test_lengths_in_help_and_hints_are_in_file_units() -> None:
    helps = _help("segment")
    assert "file units" in helps["tile_size"] and "file units" in helps["voxel_size"]
    assert not any(" m " in h or " m)" in h or " m," in h for h in helps.values())  # "0.3 m voxels", "50 m"
    source = (Path(lrgseg.__file__).parent / "cli" / "segment.py").read_text()
    assert " m)" not in source and " m " not in source


# --- 6: provenance ----------------------------------------------------------------------------------


def test_provenance_in_las_ply_and_a_sidecar(tmp_path: Path, capsys) -> None:
    las, ply = make_las(tmp_path / "a.las"), make_ply(tmp_path / "b.ply")
    (tmp_path / "c.txt").write_text("0 0 0\n1 0 0\n5 0 0\n6 0 0\n")
    code, _, err = run(
        capsys,
        "segment",
        las,
        ply,
        tmp_path / "c.txt",
        "-o",
        tmp_path / "out",
        "--method",
        "normal",
        "--seed",
        "3",
        "-q",
    )
    assert code == 0, err
    made = io.las.provenance(laspy.read(tmp_path / "out" / "a.las").header)
    assert made["version"] == lrgseg.__version__ and made["method"] == "normal" and made["seed"] == 3
    assert made["voxel_size"] > 0 and made["unit"] == "metre" and made["network"] is None
    comments = plyfile.PlyData.read(str(tmp_path / "out" / "b.ply")).comments
    assert comments[:-1] == plyfile.PlyData.read(str(ply)).comments and comments[-1].startswith("lrgseg {")
    side = json.loads((tmp_path / "out" / "c.txt.json").read_text())
    assert side["seed"] == 3 and side["voxel_size"] > 0
    (tmp_path / "d.txt").write_text("0 0 0\n1 0 0\n5 0 0\n6 0 0\n")
    (tmp_path / "d.lrgseg.txt.json").write_text("{}")  # someone's file where the sidecar would go
    code, _, err = run(capsys, "segment", tmp_path / "d.txt", "--method", "normal", "-q")
    assert code == 2 and "d.lrgseg.txt.json: already exists" in one_error_line(err)
    (tmp_path / "d.lrgseg.txt.json").unlink()
    (tmp_path / "d.lrgseg.txt.json").symlink_to(tmp_path / "missing.json")  # a dangling link is refused too
    code, _, err = run(capsys, "segment", tmp_path / "d.txt", "--method", "normal", "-q")
    assert code == 2 and "d.lrgseg.txt.json: a link to a missing file" in one_error_line(err)
    assert not (tmp_path / "d.lrgseg.txt").exists()
    for name in ("a.las", "b.ply", "c.txt"):
        code, out, _ = run(capsys, "info", tmp_path / "out" / name)
        assert code == 0 and "made by    software lrgseg" in out and "seed 3" in out, name
        assert "ground_instance auto" in out, name  # the default is shown, not left out as "None"
    code, _, err = run(capsys, "split", tmp_path / "out" / "a.las", "-o", tmp_path / "parts")
    assert code == 0, err
    assert io.las.provenance(laspy.read(next((tmp_path / "parts").iterdir())).header)["seed"] == 3  # kept
    code, _, err = run(
        capsys,
        "segment",
        tmp_path / "out" / "a.las",
        "-o",
        tmp_path / "again.las",
        "--method",
        "normal",
        "--seed",
        "4",
        "--force",
        "-q",
    )
    assert code == 0, err
    again = [r for r in lr.read_file_records(tmp_path / "again.las")[0] if r.key == lr.PROVENANCE]
    assert len(again) == 1 and json.loads(again[0].data)["seed"] == 4  # replaced, not added


def test_provenance_names_a_users_checkpoint_by_checksum_and_keeps_every_setting(tmp_path: Path, capsys) -> None:
    """Two checkpoints may share a file name; the settings that decide the labels must all be there."""
    import shutil

    mine = tmp_path / "model.pt"
    shutil.copyfile(Path(lrgseg.__file__).parent / "models" / "lrgnet-default.pt", mine)
    src = make_ply(tmp_path / "scan.ply")
    code, _, err = run(
        capsys, "segment", src, "--model", mine, "--min-points", "5", "--merge-planes", "--no-align-walls", "-q"
    )
    assert code == 0, err
    made = io.provenance_of(io.read(tmp_path / "scan.lrgseg.ply"))
    assert made["network"] == "model.pt" and made["network_sha256"] == sha256(mine)
    assert made["min_points"] == 5 and made["merge_planes"] is True and made["align_walls"] is False
    assert made["restarts"] is None and made["beam_width"] is None  # greedy: no search sizes
    code, out, _ = run(capsys, "info", tmp_path / "scan.lrgseg.ply")
    assert code == 0 and f"network_sha256 {sha256(mine)}" in out and "min_points 5" in out
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "run.ply", "--model", tmp_path, "-q")  # a run folder
    assert code == 0, err
    made = io.provenance_of(io.read(tmp_path / "run.ply"))
    assert made["network"] == tmp_path.name and made["network_sha256"] == sha256(mine)


# --- 7: preview -------------------------------------------------------------------------------------


def test_preview_command_and_segment_preview(tmp_path: Path, capsys, fake_segment) -> None:
    import matplotlib.image

    src = make_las(tmp_path / "tile.las")
    code, _, err = run(capsys, "segment", src, "--preview", tmp_path / "seg.png", "-q")
    assert code == 0, err
    code, _, err = run(capsys, "preview", tmp_path / "tile.lrgseg.las", "-q")
    assert code == 0 and err == ""
    for png in (tmp_path / "seg.png", tmp_path / "tile.lrgseg.png"):
        image = matplotlib.image.imread(png)
        assert image.ndim == 3 and image.shape[0] > 400
    code, _, err = run(capsys, "preview", tmp_path / "tile.lrgseg.las")
    assert code == 2 and "already exists" in one_error_line(err)
    code, _, err = run(capsys, "preview", src)
    assert code == 2 and "no field 'instance'" in one_error_line(err)


def test_a_preview_that_cannot_be_written_leaves_no_output(tmp_path: Path, capsys, fake_segment, monkeypatch) -> None:
    """A file is done with both of its outputs or with neither; a preview folder the system refuses
    is one line, and the -o folder made for the same run goes again."""
    from lrgseg.errors import OutputError
    from lrgseg.evaluation import preview

    src, second = make_las(tmp_path / "tile.las"), make_las(tmp_path / "other.las")

    def refused(*args, **kwargs):
        raise OutputError(f"{tmp_path / 'seg.png'}: cannot write in {tmp_path} (No space left on device)")

    monkeypatch.setattr(preview, "render_preview", refused)
    code, _, err = run(capsys, "segment", src, "--preview", tmp_path / "seg.png", "-q")
    assert code == 2 and "No space left" in one_error_line(err)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["other.las", "tile.las"]

    mkdir = Path.mkdir

    def read_only_views(folder: Path, *args, **kwargs):
        if folder.name == "views":
            raise OSError(30, "Read-only file system")
        return mkdir(folder, *args, **kwargs)

    monkeypatch.setattr(Path, "mkdir", read_only_views)
    argv = ["segment", src, second, "-o", tmp_path / "out", "--preview", f"{tmp_path / 'views'}/", "-q"]
    code, _, err = run(capsys, *argv)
    assert code == 2 and "views: cannot make the output folder (Read-only file system)" in one_error_line(err)
    assert not (tmp_path / "out").exists()


def test_preview_views_have_file_unit_axes_and_a_scale_bar() -> None:
    from matplotlib.figure import Figure

    from lrgseg.evaluation.preview import _nice_length, _view

    ax = Figure().subplots()
    xyz = np.random.default_rng(0).uniform(0, 40, (500, 3))
    _view(ax, xyz, np.zeros((500, 3)), 0.0, 90.0, "foot")
    assert ax.get_xlabel() == "ft" and ax.axison
    bars = [a for a in ax.artists if hasattr(a, "txt_label")]
    assert [b.txt_label.get_text() for b in bars] == ["10 ft"]
    assert ax.get_xlim()[1] == pytest.approx(40, rel=0.1)  # axes span the data in file units
    assert (_nice_length(47), _nice_length(0.9)) == (10, 0.2)


# --- 8: split and stats -----------------------------------------------------------------------------


def test_split_writes_one_las_per_instance(tmp_path: Path, capsys) -> None:
    src = make_las(tmp_path / "tile.las")
    cloud = io.read(src)
    labels = np.asarray(cloud.xyz[:, 0] // 1.2, np.int32)
    labels[::50] = -1
    io.write(cloud, tmp_path / "lab.las", labels=labels)
    code, _, err = run(capsys, "split", tmp_path / "lab.las", "-o", tmp_path / "parts")
    assert code == 0, err
    ids = sorted(set(labels[labels >= 0].tolist()))
    names = sorted(p.name for p in (tmp_path / "parts").iterdir())
    assert names == [f"lab_instance_{i}.las" for i in ids]
    for i in ids:
        part = laspy.read(tmp_path / "parts" / f"lab_instance_{i}.las")
        assert np.array_equal(part.points.array, laspy.read(tmp_path / "lab.las").points.array[labels == i])
        assert part.header.point_format.id == 7 and part.header.vlrs.get("WktCoordinateSystemVlr")
        assert np.allclose(part.header.mins, part.xyz.min(axis=0)) and part.header.point_count == (labels == i).sum()
    code, _, err = run(capsys, "split", tmp_path / "lab.las", "-o", tmp_path / "two", "--largest", "2", "-q")
    assert code == 0 and err == ""
    sizes = np.bincount(labels[labels >= 0])
    biggest = sorted(np.argsort(-sizes, kind="stable")[:2].tolist())
    assert sorted(p.name for p in (tmp_path / "two").iterdir()) == [f"lab_instance_{i}.las" for i in biggest]
    code, _, err = run(capsys, "split", tmp_path / "lab.las", "-o", tmp_path / "two", "--largest", "2")
    assert code == 2 and "already exists" in one_error_line(err)


def test_split_names_an_instance_alike_whichever_it_picks_and_says_a_ply_loses_its_faces(
    tmp_path: Path, capsys
) -> None:
    src = make_ply(tmp_path / "scan.ply")  # with a face element
    cloud = io.read(src)
    labels = np.asarray(np.arange(len(cloud)) % 12, np.int32)  # ids 0..11: two digits
    labels[labels == 11] = 3  # ids 0..10; the largest is 3
    io.write(cloud, tmp_path / "lab.ply", labels=labels)
    code, _, err = run(capsys, "split", tmp_path / "lab.ply", "-o", tmp_path / "all")
    assert code == 0 and "not its face elements" in err, err
    code, _, err = run(capsys, "split", tmp_path / "lab.ply", "-o", tmp_path / "one", "--largest", "1", "-q")
    assert code == 0
    assert [p.name for p in (tmp_path / "one").iterdir()] == ["lab_instance_03.ply"]
    whole, part = (
        plyfile.PlyData.read(str(tmp_path / "lab.ply")),
        plyfile.PlyData.read(str(tmp_path / "all" / "lab_instance_03.ply")),
    )
    assert (part.text, part.byte_order, part.comments, part.obj_info) == (
        whole.text,
        whole.byte_order,
        whole.comments,
        whole.obj_info,
    )  # the same kind of file: encoding, comments (provenance included), obj_info
    assert np.array_equal(part["vertex"].data, whole["vertex"].data[labels == 3])
    make_ply(tmp_path / "text.ply", encoding="ascii", faces=False)
    code, _, err = run(
        capsys, "split", tmp_path / "text.ply", "--field", "quality", "-o", tmp_path / "t", "--largest", "1"
    )
    first = next((tmp_path / "t").iterdir()).read_text()
    assert code == 0 and "format ascii 1.0" in first, err


def test_stats_table_csv_and_json(tmp_path: Path, capsys) -> None:
    xyz = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0], [5, 5, 1], [5, 5, 3], [6, 5, 2]], float)
    cloud = PointCloud.from_arrays(xyz, classification=np.array([2, 2, 2, 1, 5, 5, 5], np.uint8))
    io.write(cloud, tmp_path / "c.npz", labels=np.array([0, 0, 0, 0, 1, 1, -1], np.int32))
    code, out, err = run(capsys, "stats", tmp_path / "c.npz")
    assert code == 0, err
    rows = list(csv.DictReader(text_io.StringIO(out)))
    assert [r["instance"] for r in rows] == ["0", "1"] and [r["points"] for r in rows] == ["4", "2"]
    assert float(rows[0]["normal_z"]) == pytest.approx(1.0) and rows[0]["class_majority"] == "2"
    assert float(rows[1]["height"]) == 2 and float(rows[1]["centroid_z"]) == 2 and rows[1]["normal_x"] == ""
    code, _, err = run(capsys, "stats", tmp_path / "c.npz", "-o", tmp_path / "t.json")
    assert code == 0 and "t.json: 2 instances" in err
    code, _, err = run(capsys, "stats", tmp_path / "c.npz", "-o", tmp_path / "t.json", "--force", "-q")
    assert code == 0 and err == ""
    table = json.loads((tmp_path / "t.json").read_text())
    assert table["instances"][0]["max_x"] == 1 and table["instances"][1]["normal_x"] is None
    code, _, err = run(capsys, "stats", tmp_path / "c.npz", "-o", tmp_path / "t.txt")
    assert code == 2 and ".csv or .json" in one_error_line(err)


def test_reports_read_the_field_segment_wrote(tmp_path: Path, capsys) -> None:
    """A segmented copy of a labelled scan holds its ground truth too: stats, split and preview read
    the field the file's lrgseg record names unless --field says otherwise."""
    src = tmp_path / "scan.ply"  # its ground truth is named 'instance': one object
    io.write(io.read(make_ply(tmp_path / "raw.ply")), src, labels=np.zeros(500, np.int32))
    code, _, err = run(capsys, "segment", src, "-o", tmp_path / "seg.ply", "--field", "seg", "--method", "normal", "-q")
    assert code == 0, err
    labels = io.read(tmp_path / "seg.ply").fields["seg"]
    code, out, _ = run(capsys, "stats", tmp_path / "seg.ply")
    assert code == 0 and len(out.splitlines()) - 1 == len(np.unique(labels[labels >= 0]))
    code, out, _ = run(capsys, "stats", tmp_path / "seg.ply", "--field", "instance")
    assert code == 0 and len(out.splitlines()) - 1 == 1


# --- 9: small things --------------------------------------------------------------------------------


def test_method_help_lists_the_choices() -> None:
    from lrgseg.baselines import METHODS

    assert all(name in _help("segment")["method"] for name in ("lrgnet", *METHODS))


def test_copc_input_into_a_folder_gets_a_laz_name(shared_data: Path, tmp_path: Path, capsys, fake_segment) -> None:
    src = shared_data / "las" / "simple.copc.laz"
    before = sha256(src)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        code, _, err = run(capsys, "segment", src, "-o", tmp_path / "out", "-q")
    assert code == 0, err
    assert [p.name for p in (tmp_path / "out").iterdir()] == ["simple.laz"] and sha256(src) == before


def test_info_describes_an_empty_tile_and_segment_refuses_it(tmp_path: Path, capsys) -> None:
    laspy.LasData(laspy.LasHeader(point_format=3, version="1.2")).write(tmp_path / "empty.las")
    code, out, err = run(capsys, "info", tmp_path / "empty.las")
    assert code == 0 and "LAS, 0 points" in out, err
    code, _, err = run(capsys, "segment", tmp_path / "empty.las", "-q")
    assert code == 2 and "LAS file has 0 points" in one_error_line(err)
