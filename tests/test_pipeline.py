"""The pipeline object: one validated set of options, reaching every front end the same way."""

from __future__ import annotations

import dataclasses
import pickle

import numpy as np
import pytest
from test_engine import boxes_on_floor

import lrgseg
from lrgseg.errors import LrgsegError
from lrgseg.pipeline import OPTION_NAMES, Segmenter, SegmentOptions


def test_the_lazy_api_is_listed_for_tab_completion() -> None:
    assert set(lrgseg.__all__) <= set(dir(lrgseg))


def test_the_documented_submodules_are_attributes_of_a_fresh_import() -> None:
    import subprocess
    import sys

    code = "import lrgseg; print(lrgseg.open3d_filter.__name__, lrgseg.integrations.__name__)"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=False)
    assert done.stdout.split() == ["lrgseg.open3d_filter", "lrgseg.integrations"], done.stderr


def test_options_are_frozen_and_validated_by_parameter_name() -> None:
    options = SegmentOptions(voxel_size=0.1)
    with pytest.raises(dataclasses.FrozenInstanceError):
        options.voxel_size = 0.2  # type: ignore[misc]
    for bad, param in [
        ({"voxel_size": -1}, "voxel_size"),
        ({"search": "sideways"}, "search"),
        ({"method": "magic"}, "method"),
        ({"seed": -1}, "seed"),
        ({"min_points": 1.5}, "min_points"),
        ({"device": "tpu"}, "device"),
        ({"tile_buffer": 3}, "tile_buffer"),
        ({"model": "no-such.pt"}, "model"),
        ({"normals_k": -1}, "normals_k"),
        ({"merge_planes": "yes"}, "merge_planes"),
    ]:
        with pytest.raises(LrgsegError) as info:
            SegmentOptions(**bad)
        assert info.value.param == param and isinstance(info.value, ValueError)


def test_unknown_options_are_refused_by_name_everywhere() -> None:
    with pytest.raises(LrgsegError, match="unknown option.*'voxelsize'"):
        Segmenter(voxelsize=0.1)
    with pytest.raises(LrgsegError, match="unknown option.*'min_pts'"):
        lrgseg.segment(np.zeros((3, 3)), min_pts=3)
    with pytest.raises(LrgsegError, match="unknown option"):
        SegmentOptions().replace(tile=5)


def test_strings_from_pipeline_files_are_read_as_the_fields_types() -> None:
    options = SegmentOptions.from_mapping(
        {"voxel_size": "0.25", "seed": "7", "min_points": "none", "tile_size": "40"}, parse_strings=True
    )
    assert (options.voxel_size, options.seed, options.min_points, options.tile_buffer) == (0.25, 7, None, 8.0)
    with pytest.raises(LrgsegError, match="seed 'x': expected a int"):
        SegmentOptions.from_mapping({"seed": "x"}, parse_strings=True)
    flags = [
        SegmentOptions.from_mapping({"merge_planes": v}, parse_strings=True).merge_planes
        for v in ("true", "False", "1", "0")
    ]
    assert flags == [True, False, True, False]


def test_segment_takes_arrays_as_well_as_clouds() -> None:
    cloud = boxes_on_floor()
    from_cloud = lrgseg.segment(cloud, method="smoothness", voxel_size=0.05)
    from_array = lrgseg.segment(cloud.xyz, method="smoothness", voxel_size=0.05)
    assert from_array.dtype == np.int32 and np.array_equal(from_cloud, from_array)
    rgb = np.tile([0.5, 0.2, 0.1], (len(cloud), 1))
    assert len(lrgseg.segment(cloud.xyz, rgb, method="color", voxel_size=0.05)) == len(cloud)
    with pytest.raises(LrgsegError, match=r"\(N, 3\) array"):
        lrgseg.segment(np.zeros((4, 2)))


def test_room_settings_knn_normals_and_plane_merge_run_through_the_segmenter() -> None:
    cloud = boxes_on_floor()
    plain = Segmenter(model="default", voxel_size=0.05, device="cpu")
    tuned = plain.replace(normals_k=15, merge_planes=True)
    scan = tuned.prepare(cloud).scan
    assert not np.allclose(scan.normals, plain.prepare(cloud).scan.normals)
    labels = tuned.segment(cloud)
    assert labels.dtype == np.int32 and len(labels) == len(cloud) and labels.min() >= 0
    knn_only = plain.replace(normals_k=15).segment(cloud)
    assert len(np.unique(labels)) <= len(np.unique(knn_only))  # the merge only joins segments


def test_segmenter_pickles_as_its_options_and_reloads_its_network() -> None:
    segmenter = Segmenter(model="rgbd", voxel_size=0.005)
    if segmenter.network is None:
        pytest.skip("bundled network not installed")
    state = pickle.dumps(segmenter)
    assert len(state) < 2000  # the options only, not the network
    again = pickle.loads(state)
    assert again.options == segmenter.options and again.min_points == segmenter.min_points == 40


def test_per_network_settings_are_read_in_one_place() -> None:
    assert Segmenter(method="smoothness").min_points == 10 and Segmenter(method="smoothness").join_min_points == 0
    assert Segmenter(method="smoothness", min_points=3).min_points == 3
    assert Segmenter(min_points=0, join_min_points=500).join_min_points == 500


def test_every_front_end_accepts_every_option() -> None:
    """A new SegmentOptions field reaches the PDAL stage, Open3D and the CLI without touching them."""
    import importlib.util
    import inspect
    from pathlib import Path

    stage_path = Path(__file__).resolve().parents[1] / "plugins" / "pdal" / "lrgseg_pdal.py"
    spec = importlib.util.spec_from_file_location("lrgseg_pdal", stage_path)
    stage = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(stage)
    assert set(OPTION_NAMES) <= set(stage.OPTIONS)
    from lrgseg.cli.segment import segment as cli_segment

    cli_params = set(inspect.signature(cli_segment).parameters)
    assert set(OPTION_NAMES) <= cli_params
    from lrgseg.integrations.open3d import segment_point_cloud

    assert "options" in inspect.signature(segment_point_cloud).parameters  # forwarded to SegmentOptions


def test_optional_dependencies_name_their_extra(monkeypatch) -> None:
    import sys

    from lrgseg.optional import optional_import

    monkeypatch.setitem(sys.modules, "sklearn", None)
    monkeypatch.setitem(sys.modules, "sklearn.cluster", None)
    with pytest.raises(LrgsegError, match=r"method 'dbscan' needs sklearn.*pip install 'lrgseg\[baselines\]'"):
        lrgseg.segment(boxes_on_floor(), method="dbscan", voxel_size=0.05)
    assert optional_import("numpy", "none", "anything") is np
