"""The PDAL filters.python stage (against PDAL's documented array contract) and CloudCompare interop."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import laspy
import numpy as np
import pytest

from lrgseg import io as lio
from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.grow.models import bundled_model_path
from lrgseg.pipeline import Segmenter
from lrgseg.synth import generate_scene

ROOT = Path(__file__).resolve().parents[1]
PDAL_DIR = ROOT / "plugins" / "pdal"
CC_DIR = ROOT / "plugins" / "cloudcompare"
DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data"

# PDAL's names and types (Dimension.json) for the laspy dimensions of point formats 0-8.
PDAL_DIMS = {
    "intensity": ("Intensity", np.uint16),
    "return_number": ("ReturnNumber", np.uint8),
    "number_of_returns": ("NumberOfReturns", np.uint8),
    "scan_direction_flag": ("ScanDirectionFlag", np.uint8),
    "edge_of_flight_line": ("EdgeOfFlightLine", np.uint8),
    "classification": ("Classification", np.uint8),
    "synthetic": ("Synthetic", np.uint8),
    "key_point": ("KeyPoint", np.uint8),
    "withheld": ("Withheld", np.uint8),
    "overlap": ("Overlap", np.uint8),
    "scanner_channel": ("ScanChannel", np.uint8),
    "scan_angle_rank": ("ScanAngleRank", np.float32),
    "scan_angle": ("ScanAngleRank", np.float32),
    "user_data": ("UserData", np.uint8),
    "point_source_id": ("PointSourceId", np.uint16),
    "gps_time": ("GpsTime", np.float64),
    "red": ("Red", np.uint16),
    "green": ("Green", np.uint16),
    "blue": ("Blue", np.uint16),
    "nir": ("Infrared", np.uint16),
}


def load_stage():
    """Import plugins/pdal/lrgseg_pdal.py the way PDAL does: a script file under a module name."""
    spec = importlib.util.spec_from_file_location("lrgseg_pdal", PDAL_DIR / "lrgseg_pdal.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def pdal_ins(path: Path, added: dict[str, type] | None = None) -> dict[str, np.ndarray]:
    """The ``ins`` dict PDAL's readers.las + filters.python hand the function: one array per dimension."""
    las = laspy.read(path)
    ins = {
        "X": np.asarray(las.x, dtype=np.float64),
        "Y": np.asarray(las.y, dtype=np.float64),
        "Z": np.asarray(las.z, dtype=np.float64),
    }
    for name in las.point_format.standard_dimension_names:
        if name in PDAL_DIMS:
            pdal_name, dtype = PDAL_DIMS[name]
            ins[pdal_name] = np.asarray(las[name]).astype(dtype)
    n = len(las.points)
    for name, dtype in (added or {}).items():  # add_dimension registers the dimension, zero-filled
        ins[name] = np.zeros(n, dtype=dtype)
    return ins


def run_cli(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from lrgseg.cli import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600, check=False)


@pytest.fixture(scope="module")
def tile_las(tmp_path_factory):
    """A small coloured, intensity-bearing synthetic room scan (~8k points) as LAS, written by lrgseg."""
    scene = generate_scene("room", 5, color=True, intensity=True, points_scale=0.03)
    path = tmp_path_factory.mktemp("pdal") / "tile.las"
    lio.write(PointCloud.from_arrays(scene.xyz, colors=scene.colors, intensity=scene.intensity), path)
    return path


@pytest.mark.parametrize("method", ["smoothness", "lrgnet"])
def test_stage_follows_pdal_contract_and_matches_cli(tile_las, tmp_path, method):
    if method == "lrgnet" and not bundled_model_path("default").is_file():
        pytest.skip("the bundled network is not installed")
    stage = load_stage()
    stage.pdalargs = {"voxel_size": 0.5, "seed": 2, "field": "ClusterID", "method": method}
    ins = pdal_ins(tile_las, added={"ClusterID": np.int64})  # "add_dimension": "ClusterID=int64"
    assert ins["Red"].dtype == np.uint16 and ins["Intensity"].dtype == np.uint16
    outs: dict[str, np.ndarray] = {}
    assert stage.lrgseg_filter(ins, outs) is True
    assert list(outs) == ["ClusterID"]
    labels = outs["ClusterID"]
    assert labels.dtype == np.int64 and labels.shape == (len(ins["X"]),)

    out = tmp_path / "cli.las"
    proc = run_cli(
        "segment",
        str(tile_las),
        "-o",
        str(out),
        "--voxel-size",
        "0.5",
        "--seed",
        "2",
        "--field",
        "ClusterID",
        "--method",
        method,
        "--quiet",
    )
    assert proc.returncode == 0, proc.stderr
    np.testing.assert_array_equal(labels, laspy.read(out)["ClusterID"])


def test_stage_options_from_pipeline_strings(monkeypatch):
    """pdalargs from the command line (--filters.python.pdalargs=...) arrive as strings; a renamed field."""
    stage = load_stage()
    seen = {}

    def fake_segment(self, cloud, *args, **kwargs):
        seen.update(dataclasses.asdict(self.options), n=len(cloud), colors=cloud.colors, intensity=cloud.intensity)
        return np.arange(len(cloud)) - 1

    monkeypatch.setattr(Segmenter, "segment", fake_segment)
    stage.pdalargs = {"voxel_size": "0.25", "seed": "7", "search": "beam-np", "field": "Instance"}
    n = 6
    ins = {
        "X": np.arange(n, dtype=np.float64),
        "Y": np.zeros(n),
        "Z": np.ones(n),
        "Intensity": np.full(n, 300, dtype=np.uint16),
    }
    outs: dict[str, np.ndarray] = {}
    assert stage.lrgseg_filter(ins, outs)
    assert outs["Instance"].dtype == np.int64 and outs["Instance"].tolist() == [-1, 0, 1, 2, 3, 4]
    assert seen["voxel_size"] == 0.25 and seen["seed"] == 7 and seen["search"] == "beam-np"
    assert seen["colors"] is None  # no Red/Green/Blue dimension: intensity-only lidar
    np.testing.assert_allclose(seen["intensity"], 300 / 65535, rtol=1e-6)

    stage.pdalargs = {"voxelsize": 0.1}
    with pytest.raises(LrgsegError, match="unknown option.*'voxelsize'"):
        stage.lrgseg_filter(ins, {})
    for name in ("X", "Red", "GpsTime", "classification"):  # labels never overwrite a standard dimension
        stage.pdalargs = {"field": name}
        with pytest.raises(LrgsegError, match=f"field '{name}' is a standard dimension"):
            stage.lrgseg_filter(ins, {})


def test_stage_takes_pdalargs_as_a_json_string_and_fills_the_registered_type(monkeypatch):
    """PDAL documents pdalargs as a JSON string; the label takes the type add_dimension registered."""
    stage = load_stage()
    seen = {}

    def fake_points(self, cloud, truth_field, progress):  # below the class selection
        seen.update(dataclasses.asdict(self.options), n=len(cloud))
        return np.arange(len(cloud), dtype=np.int32)

    monkeypatch.setattr(Segmenter, "_segment_points", fake_points)
    n = 5
    ins = {
        "X": np.arange(n, dtype=np.float64),
        "Y": np.zeros(n),
        "Z": np.zeros(n),
        "Classification": np.array([1, 2, 7, 1, 18], np.uint8),
        "ClusterID": np.zeros(n, np.int32),
    }
    stage.pdalargs = '{"seed": 3, "ignore_classes": "2,7,18"}'
    outs: dict[str, np.ndarray] = {}
    assert stage.lrgseg_filter(ins, outs)
    assert seen["seed"] == 3 and seen["n"] == 2  # classes 2, 7 and 18 take no part
    assert outs["ClusterID"].dtype == np.int32 and outs["ClusterID"].tolist() == [0, -1, -1, 1, -1]
    stage.pdalargs = '{"ground_instance": true}'
    assert stage.lrgseg_filter(ins, outs := {})
    assert outs["ClusterID"].tolist() == [0, 2, -1, 1, -1]  # noise out by default, the ground one instance
    stage.pdalargs = "{not json"
    with pytest.raises(LrgsegError, match="pdalargs is not valid JSON"):
        stage.lrgseg_filter(ins, {})


def test_stage_treats_zero_colour_as_no_colour(monkeypatch):
    """Point formats with colour slots are often written with zero colour; the LAS reader ignores it too."""
    stage = load_stage()
    seen = {}
    monkeypatch.setattr(
        Segmenter, "segment", lambda self, cloud, *a, **kw: seen.update(c=cloud.colors) or np.zeros(3, int)
    )
    stage.pdalargs = {}
    zeros = np.zeros(3, dtype=np.uint16)
    ins = {
        "X": np.arange(3.0),
        "Y": np.zeros(3),
        "Z": np.zeros(3),
        "Red": zeros,
        "Green": zeros,
        "Blue": zeros,
    }
    stage.lrgseg_filter(ins, outs := {})
    assert seen["c"] is None and outs["ClusterID"].dtype == np.int64  # PDAL's ClusterID type


def test_pipeline_json_declares_the_dimension_everywhere():
    pipeline = json.loads((PDAL_DIR / "pipeline.json").read_text())["pipeline"]
    assert [stage["type"] for stage in pipeline] == ["readers.las", "filters.python", "writers.las"]
    _, python, writer = pipeline
    assert isinstance(python["pdalargs"], str)  # PDAL's documented form: a JSON string
    args = json.loads(python["pdalargs"])
    field = args["field"]
    assert python["add_dimension"] == f"{field}=int64"  # as filters.dbscan registers ClusterID
    assert writer["extra_dims"] == f"{field}=int64"
    assert writer["forward"] == "all" and int(writer["minor_version"]) == 4
    script = PDAL_DIR / python["script"]
    assert script.is_file() and python["module"] == script.stem
    stage = load_stage()
    assert callable(getattr(stage, python["function"]))
    assert set(args) <= set(stage.OPTIONS)


# ----------------------------------------------------------------------------- CloudCompare


def load_cc_check():
    spec = importlib.util.spec_from_file_location("cc_check", CC_DIR / "cc_check.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


@pytest.fixture(scope="module")
def cc():
    module = load_cc_check()
    if module.find_cloudcompare() is None:
        pytest.skip("CloudCompare is not installed (apt-get install cloudcompare)")
    return module


@pytest.fixture(scope="module")
def labelled_scan():
    scene = generate_scene("tabletop", 4, color=True, voxel=0.02, n_objects=4)
    cloud = PointCloud.from_arrays(scene.xyz, colors=scene.colors)
    labels = scene.fields["instance"].copy()
    labels[::17] = -1
    return cloud, labels


def test_cloudcompare_loads_the_label_as_scalar_field(cc, labelled_scan, tmp_path):
    """With --field scalar_instance CloudCompare's PLY loader makes a scalar field 'instance' by itself."""
    cloud, labels = labelled_scan
    path = tmp_path / "scan.lrgseg.ply"
    lio.write(cloud, path, labels=labels, field="scalar_instance")
    fields = cc.scalar_fields(path)
    assert list(fields) == ["instance"]
    np.testing.assert_array_equal(fields["instance"], labels)


def test_cloudcompare_writes_the_field_back(cc, labelled_scan, tmp_path):
    """A cloud saved by CloudCompare (PLY) gives lrgseg back the same labels (as a float field)."""
    cloud, labels = labelled_scan
    src = tmp_path / "scan.lrgseg.ply"
    lio.write(cloud, src, labels=labels, field="scalar_instance")
    back = lio.read(cc.export(src, tmp_path / "from_cc.ply", fmt="PLY"))
    np.testing.assert_array_equal(back.fields["scalar_instance"], labels)
    np.testing.assert_allclose(back.xyz, cloud.xyz, atol=1e-5)  # CloudCompare 2.11 stores float32 coordinates


def test_cc_check_command_line(cc, labelled_scan, tmp_path):
    cloud, labels = labelled_scan
    good, plain = tmp_path / "good.ply", tmp_path / "plain.ply"
    lio.write(cloud, good, labels=labels, field="scalar_instance")
    lio.write(cloud, plain, labels=labels)
    script = str(CC_DIR / "cc_check.py")
    ok = subprocess.run([sys.executable, script, str(good)], capture_output=True, text=True, timeout=300, check=False)
    assert ok.returncode == 0 and f"instance: {len(labels)} points" in ok.stdout
    # The default name 'instance' is not picked up by CloudCompare's command line: the tool says what to do.
    hint = subprocess.run(
        [sys.executable, script, str(plain)], capture_output=True, text=True, timeout=300, check=False
    )
    assert hint.returncode == 1 and "--field scalar_instance" in hint.stdout


def test_stage_takes_every_segmentation_setting(tile_las):
    """Fill-in and tiling through pdalargs give what the same Segmenter gives."""
    stage = load_stage()
    las = laspy.read(tile_las)
    ins = {
        "X": np.asarray(las.x),
        "Y": np.asarray(las.y),
        "Z": np.asarray(las.z),
        "Intensity": np.asarray(las.intensity),
    }
    stage.pdalargs = {"method": "smoothness", "voxel_size": "0.3", "min_points": "25", "tile_size": "6"}
    outs: dict[str, np.ndarray] = {}
    assert stage.lrgseg_filter(ins, outs)
    expected = Segmenter(method="smoothness", voxel_size=0.3, min_points=25, tile_size=6).segment(
        stage.cloud_from_dimensions(ins)
    )
    np.testing.assert_array_equal(outs["ClusterID"], expected)
