"""The Open3D filter: cluster_dbscan-shaped results, the CLI's labels, attributes Open3D's own I/O keeps."""

from __future__ import annotations

import subprocess
import sys

import numpy as np
import pytest

from lrgseg import io as lio
from lrgseg.cloud import PointCloud
from lrgseg.errors import LrgsegError
from lrgseg.evaluation.preview import GREY
from lrgseg.grow.models import bundled_model_path
from lrgseg.integrations.open3d import (
    add_instance_attribute,
    colorize_instances,
    from_open3d,
    segment_point_cloud,
    to_open3d,
)
from lrgseg.pipeline import Segmenter
from lrgseg.synth import generate_scene

o3d = pytest.importorskip("open3d")


@pytest.fixture(scope="module")
def scan_ply(tmp_path_factory):
    """A small coloured table-top scan written by lrgseg as binary PLY (colour as uchar, xyz float64)."""
    scene = generate_scene("tabletop", 11, color=True, voxel=0.012, n_objects=5)
    path = tmp_path_factory.mktemp("o3d") / "scan.ply"
    lio.write(PointCloud.from_arrays(scene.xyz, colors=scene.colors), path)
    return path


def run_cli(*args: str) -> subprocess.CompletedProcess:
    code = "import sys; from lrgseg.cli import main; sys.exit(main())"
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=600, check=False)


def test_conversion_matches_lrgseg_reader(scan_ply):
    """Open3D's legacy and tensor readers give the points and colours lrgseg's own reader gives."""
    ref = lio.read(scan_ply)
    for pcd in (o3d.io.read_point_cloud(str(scan_ply)), o3d.t.io.read_point_cloud(str(scan_ply))):
        cloud = from_open3d(pcd)
        assert cloud.xyz.dtype == np.float64
        np.testing.assert_array_equal(cloud.xyz, ref.xyz)
        np.testing.assert_array_equal(cloud.colors, ref.colors)


@pytest.mark.parametrize("method", ["smoothness", "lrgnet"])
def test_labels_equal_cli(scan_ply, tmp_path, method):
    if method == "lrgnet" and not bundled_model_path("default").is_file():
        pytest.skip("the bundled network is not installed")
    out = tmp_path / "cli.ply"
    proc = run_cli(
        "segment",
        str(scan_ply),
        "-o",
        str(out),
        "--voxel-size",
        "0.02",
        "--seed",
        "3",
        "--method",
        method,
        "--quiet",
    )
    assert proc.returncode == 0, proc.stderr
    cli = lio.read(out).fields["instance"]
    assert cli.dtype == np.int32 and len(np.unique(cli[cli >= 0])) > 1

    legacy = segment_point_cloud(o3d.io.read_point_cloud(str(scan_ply)), voxel_size=0.02, seed=3, method=method)
    assert isinstance(legacy, np.ndarray) and legacy.dtype == np.int32
    np.testing.assert_array_equal(legacy, cli)

    tpcd = o3d.t.io.read_point_cloud(str(scan_ply))
    tensor = segment_point_cloud(tpcd, voxel_size=0.02, seed=3, method=method)
    assert isinstance(tensor, o3d.core.Tensor)
    assert tensor.dtype == o3d.core.int32 and tuple(tensor.shape) == (len(cli),)
    assert tensor.device == tpcd.device
    np.testing.assert_array_equal(tensor.numpy(), cli)


def test_instance_attribute_survives_open3d_ply_round_trip(tmp_path):
    rng = np.random.default_rng(0)
    labels = rng.integers(-1, 40, 500).astype(np.int32)
    tpcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(rng.random((500, 3)) * 10))
    add_instance_attribute(tpcd, labels)
    assert tpcd.point["instance"].dtype == o3d.core.int32 and tuple(tpcd.point["instance"].shape) == (500, 1)

    path = tmp_path / "labelled.ply"
    assert o3d.t.io.write_point_cloud(str(path), tpcd)
    back = o3d.t.io.read_point_cloud(str(path))
    np.testing.assert_array_equal(back.point["instance"].numpy().ravel(), labels)
    # lrgseg's reader sees the same int32 field, so `lrgseg evaluate` can score Open3D's output.
    np.testing.assert_array_equal(lio.read(path).fields["instance"], labels)


def test_add_instance_attribute_accepts_filter_output_and_checks_length():
    tpcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(np.zeros((4, 3))))
    add_instance_attribute(tpcd, o3d.core.Tensor(np.array([0, 1, -1, 1], dtype=np.int32)), key="labels")
    np.testing.assert_array_equal(tpcd.point["labels"].numpy().ravel(), [0, 1, -1, 1])
    with pytest.raises(LrgsegError, match="3 labels for a cloud of 4 points"):
        add_instance_attribute(tpcd, np.zeros(3, dtype=np.int32))
    with pytest.raises(LrgsegError, match="legacy"):
        add_instance_attribute(o3d.geometry.PointCloud(), np.zeros(0, dtype=np.int32))
    with pytest.raises(LrgsegError, match="already has an attribute 'labels'.*replace=True"):
        add_instance_attribute(tpcd, np.ones(4, dtype=np.int32), key="labels")  # a ground truth, say
    add_instance_attribute(tpcd, np.ones(4, dtype=np.int32), key="labels", replace=True)
    np.testing.assert_array_equal(tpcd.point["labels"].numpy().ravel(), [1, 1, 1, 1])
    with pytest.raises(LrgsegError, match="'positions'; name another key$"):
        add_instance_attribute(tpcd, np.ones(4, dtype=np.int32), key="positions", replace=True)


def test_colorize_instances_legacy_and_tensor():
    labels = np.array([0, 0, 1, 2, -1, 1, 7], dtype=np.int32)
    xyz = np.arange(21, dtype=np.float64).reshape(7, 3)
    legacy = colorize_instances(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(xyz)), labels)
    tensor = colorize_instances(o3d.t.geometry.PointCloud(o3d.core.Tensor(xyz)), labels)
    assert tensor.point["colors"].dtype == o3d.core.float32
    for rgb in (np.asarray(legacy.colors), tensor.point["colors"].numpy()):
        np.testing.assert_allclose(rgb[4], GREY)
        np.testing.assert_allclose(rgb[0], rgb[1])
        np.testing.assert_allclose(rgb[2], rgb[5])
        distinct = rgb[[0, 2, 3, 6]]
        gaps = np.abs(distinct[:, None] - distinct[None]).max(axis=2) + np.eye(4)
        assert gaps.min() > 0.15
        assert ((rgb >= 0) & (rgb <= 1)).all()


def test_to_open3d_keeps_float64_positions_and_labels():
    xyz = np.array([[431000.123, 4582000.456, 12.789], [431001.5, 4582001.25, 13.0]])
    cloud = PointCloud.from_arrays(
        xyz, colors=np.array([[255, 0, 0], [0, 0, 255]], dtype=np.uint8), intensity=np.array([0.25, 1.0])
    )
    tpcd = to_open3d(cloud, labels=np.array([3, -1]))
    assert tpcd.point["positions"].dtype == o3d.core.float64
    np.testing.assert_array_equal(tpcd.point["positions"].numpy(), xyz)
    np.testing.assert_array_equal(tpcd.point["instance"].numpy().ravel(), [3, -1])
    back = from_open3d(tpcd)
    np.testing.assert_array_equal(back.xyz, xyz)
    np.testing.assert_array_equal(back.colors, cloud.colors)
    np.testing.assert_array_equal(back.intensity, cloud.intensity)

    legacy = to_open3d(cloud, tensor=False)
    np.testing.assert_array_equal(np.asarray(legacy.points), xyz)
    with pytest.raises(LrgsegError, match="cannot carry labels"):
        to_open3d(cloud, labels=np.array([0, 1]), tensor=False)


def test_tensor_intensity_is_used():
    xyz = np.random.default_rng(1).random((5, 3))
    tpcd = o3d.t.geometry.PointCloud(o3d.core.Tensor(xyz))
    tpcd.point["intensity"] = o3d.core.Tensor(np.array([[0], [255], [128], [64], [1]], dtype=np.uint8))
    np.testing.assert_allclose(from_open3d(tpcd).intensity, np.array([0, 255, 128, 64, 1]) / 255.0, rtol=1e-6)


def test_rejects_non_open3d_input():
    with pytest.raises(LrgsegError, match="expected an open3d"):
        segment_point_cloud(np.zeros((10, 3)))


def test_an_empty_cloud_is_one_clear_error_in_both_apis():
    for empty in (o3d.geometry.PointCloud(), o3d.t.geometry.PointCloud()):
        with pytest.raises(LrgsegError, match="the cloud has no points"):
            segment_point_cloud(empty, 0.005)


def test_clear_message_without_open3d(monkeypatch):
    monkeypatch.setitem(sys.modules, "open3d", None)
    with pytest.raises(LrgsegError, match=r"lrgseg\[open3d\]"):
        colorize_instances(object(), [0])


def test_every_segmentation_setting_reaches_open3d(scan_ply):
    """voxel_size by position, as cluster_dbscan takes eps; fill-in, join and tiling as keywords."""
    pcd = o3d.t.io.read_point_cloud(str(scan_ply))
    settings = {"method": "smoothness", "min_points": 30, "join_min_points": 0, "tile_size": 0.4, "tile_buffer": 0.1}
    labels = segment_point_cloud(pcd, 0.02, **settings).numpy()
    expected = Segmenter(voxel_size=0.02, **settings).segment(from_open3d(pcd))
    np.testing.assert_array_equal(labels, expected)
    assert not np.array_equal(labels, segment_point_cloud(pcd, 0.02, method="smoothness").numpy())
    with pytest.raises(LrgsegError, match="unknown option.*'tilesize'"):
        segment_point_cloud(pcd, 0.02, tilesize=3)


def test_lrgseg_segment_takes_an_open3d_cloud_as_it_is(scan_ply):
    """``lrgseg.segment(pcd)`` reads a legacy or tensor cloud as the filter does: the same labels."""
    import lrgseg

    legacy = o3d.io.read_point_cloud(str(scan_ply))
    tensor = o3d.t.io.read_point_cloud(str(scan_ply))
    expected = segment_point_cloud(legacy, 0.02, method="normal")
    assert np.array_equal(lrgseg.segment(legacy, voxel_size=0.02, method="normal"), expected)
    assert np.array_equal(lrgseg.segment(tensor, voxel_size=0.02, method="normal"), expected)
    with pytest.raises(LrgsegError, match="colors are given twice"):
        lrgseg.segment(legacy, np.zeros((len(legacy.points), 3)), voxel_size=0.02, method="normal")
