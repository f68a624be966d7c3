"""--model auto: which network and settings a scan's own signature picks, and that every front end honours it."""

from __future__ import annotations

import numpy as np
import plyfile
import pytest
from conftest import run
from test_engine import boxes_on_floor

from lrgseg import io
from lrgseg.cloud import PointCloud
from lrgseg.pipeline import Segmenter
from lrgseg.profiles import cloud_profile, density_variation, scan_profile


def _box(metres: float) -> tuple[np.ndarray, np.ndarray]:
    return np.zeros(3), np.array([metres, metres / 2, 1.0])


def test_the_extent_in_metres_and_the_density_decide() -> None:
    close = scan_profile(*_box(1.2), unit=None)
    assert close.kind == "close-range" and dict(close.settings) == {"model": "rgbd"} and "1.2 m across" in close.reason
    feet = scan_profile(
        np.zeros(3), np.array([1200.0, 600.0, 1.0]), unit="foot"
    )  # the rule reads metres; the message gives both
    assert feet.kind == "outdoor" and "1,200 ft = 366 m across" in feet.reason
    reconstructed = scan_profile(*_box(7.0), unit=None, density_cv=0.5)
    assert dict(reconstructed.settings) == {"model": "rooms", "merge_planes": True}
    assert reconstructed.min_voxel == pytest.approx(0.1)
    laser = scan_profile(*_box(7.0), unit=None, density_cv=1.8)
    assert dict(laser.settings) == {"merge_planes": True} and laser.min_voxel == pytest.approx(0.1)
    assert scan_profile(*_box(7.0), unit=None).settings == laser.settings  # density unknown: taken as uneven
    outdoor = scan_profile(*_box(300.0), unit=None)
    assert outdoor.kind == "outdoor" and outdoor.settings == () and outdoor.min_voxel is None
    # a 30 ft room is 9.1 m: a room, and its voxel is 0.1 m in feet
    feet = scan_profile(*_box(30.0), unit="foot")
    assert feet.kind == "room" and feet.min_voxel == pytest.approx(0.1 / 0.3048) and "9.14 m" in feet.reason
    assert scan_profile(*_box(30.0), unit=None).kind == "outdoor"  # 30 m


def test_density_variation_tells_an_even_sample_from_a_laser_scan() -> None:
    rng = np.random.default_rng(0)
    even = np.c_[rng.random((40_000, 2)) * 4, np.zeros(40_000)]  # a 4 m floor sampled evenly
    station = np.c_[rng.normal(0, 0.6, (40_000, 2)), np.zeros(40_000)]  # dense near the scanner, sparse far off
    assert density_variation(even, 0.05) < 1.0 < density_variation(station, 0.05)
    assert dict(cloud_profile(even * [2, 2, 1], unit=None).settings)["model"] == "rooms"


def test_auto_fills_only_what_the_user_left_automatic() -> None:
    cloud = boxes_on_floor()  # 2 m across
    auto = Segmenter(voxel_size=0.05)
    assert auto.options.model == "auto" and auto.options.automatic
    picked = auto.for_cloud(cloud)
    assert picked.options.model == "rgbd" and picked.profile.kind == "close-range"
    room = PointCloud.from_arrays(cloud.xyz * 4)  # 8 m across: a room of uneven density
    chosen = Segmenter(merge_planes=False).for_cloud(room)
    assert chosen.options.merge_planes is False and chosen.profile.kind == "room"  # the user's word stands
    named = Segmenter(model="default", voxel_size=0.05)
    assert named.for_cloud(room) is named and named.normals_k == 0 and not named.options.merge_planes
    assert np.array_equal(auto.segment(cloud), picked.segment(cloud))
    with pytest.raises(Exception, match="picks a network per scan"):
        auto.prepare(cloud)


def test_room_scans_grow_at_the_room_voxel_unless_one_is_given() -> None:
    room = PointCloud.from_arrays(boxes_on_floor().xyz * 4)
    picked = Segmenter().for_cloud(room)
    assert picked.voxel_size_for("room", lambda: room.xyz) == pytest.approx(0.1)
    assert Segmenter(voxel_size=0.05).for_cloud(room).voxel_size_for("room", lambda: room.xyz) == 0.05


def test_segment_says_what_auto_picked_and_records_the_network(tmp_path, capsys) -> None:
    cloud = boxes_on_floor()
    colours = np.random.default_rng(1).random((len(cloud), 3))
    io.write(PointCloud.from_arrays(cloud.xyz, colors=colours), tmp_path / "scan.ply")
    code, _, err = run(capsys, "segment", tmp_path / "scan.ply", "-o", tmp_path / "out.ply", "--voxel-size", "0.05")
    assert code == 0 and "model auto: a close-range scan (2 m across): rgbd" in err
    assert '"network":"rgbd"' in plyfile.PlyData.read(tmp_path / "out.ply").comments[-1]


def test_the_automatic_switches_can_be_turned_off_on_the_command_line(tmp_path, capsys, monkeypatch) -> None:
    seen = []
    monkeypatch.setattr(
        Segmenter, "segment", lambda self, cloud, **_: seen.append(self.options) or np.zeros(len(cloud), np.int32)
    )
    io.write(boxes_on_floor(), tmp_path / "scan.ply")
    for flags, expected in [([], None), (["--merge-planes"], True), (["--no-merge-planes"], False)]:
        code, _, _ = run(capsys, "segment", tmp_path / "scan.ply", "-o", tmp_path / "out.ply", "-f", "-q", *flags)
        assert code == 0 and seen[-1].merge_planes is expected
